"""Clopper-Pearson intervals against reference values and the binomial tails; summaries."""

import math

import numpy as np
import pytest
from scipy import stats

from rise_jax.batch.statistics import (
    clean_draws_needed, clopper_pearson, describe, failure_upper_bound, proportion, quantile_interval, summarize,
)  # fmt: skip

# Reference values: R 4.x, binom.test(k, n)$conf.int (95 %), and the closed forms for
# k = 0 (high = 1 - (alpha/2)^(1/n)) and k = n (low = (alpha/2)^(1/n)).
REFERENCE = [
    (0, 10, 0.95, 0.0, 0.3084971),
    (10, 10, 0.95, 0.6915029, 1.0),
    (7, 20, 0.95, 0.1539092, 0.5921885),
    (1, 1, 0.95, 0.025, 1.0),
    (50, 100, 0.95, 0.3983211, 0.6016789),
]


@pytest.mark.parametrize("k, n, confidence, low, high", REFERENCE)
def test_clopper_pearson_reference_values(k, n, confidence, low, high):
    got = clopper_pearson(k, n, confidence)
    np.testing.assert_allclose(got, (low, high), atol=5e-7)


@pytest.mark.parametrize("n", [1, 10, 1000])
def test_closed_forms_at_zero_and_all_successes(n):
    half_alpha = 0.025
    assert clopper_pearson(0, n) == (0.0, pytest.approx(1 - half_alpha ** (1 / n), rel=1e-12))
    assert clopper_pearson(n, n) == (pytest.approx(half_alpha ** (1 / n), rel=1e-12), 1.0)


@pytest.mark.parametrize("k, n, confidence", [(3, 10, 0.95), (7, 20, 0.9), (988, 1000, 0.95), (1, 200, 0.99)])
def test_bounds_solve_the_binomial_tail_equations(k, n, confidence):
    """Independent of the beta quantile: P(X >= k | low) = alpha/2 and P(X <= k | high) = alpha/2."""
    alpha = 1 - confidence
    low, high = clopper_pearson(k, n, confidence)
    assert stats.binom.sf(k - 1, n, low) == pytest.approx(alpha / 2, rel=1e-8)
    assert stats.binom.cdf(k, n, high) == pytest.approx(alpha / 2, rel=1e-8)
    assert low < k / n < high


def test_exact_coverage_is_at_least_the_confidence():
    """Coverage(p) = sum_k pmf(k; n, p) [low_k <= p <= high_k] >= 95 % on a grid of p (n = 30)."""
    n = 30
    bounds = np.array([clopper_pearson(k, n) for k in range(n + 1)])
    for p in np.linspace(0.001, 0.999, 199):
        inside = (bounds[:, 0] <= p) & (p <= bounds[:, 1])
        assert np.sum(stats.binom.pmf(np.arange(n + 1), n, p)[inside]) >= 0.95 - 1e-12


def test_higher_confidence_gives_a_wider_interval():
    lo95, hi95 = clopper_pearson(7, 20, 0.95)
    lo99, hi99 = clopper_pearson(7, 20, 0.99)
    assert lo99 < lo95 and hi99 > hi95


@pytest.mark.parametrize("args", [(11, 10), (-1, 10), (0, 0), (2.5, 10), (3, 10, 1.0), (3, 10, 0.0), (3, 10, True)])
def test_invalid_input_raises(args):
    with pytest.raises(ValueError):
        clopper_pearson(*args)


def test_describe():
    d = describe([3.0, 1.0, 2.0, np.nan, 4.0])
    assert d == {"count": 4, "mean": 2.5, "median": 2.5, "p95": pytest.approx(3.85), "max": 4.0}
    assert describe([]) == {"count": 0, "mean": None, "median": None, "p95": None, "max": None}
    assert describe([np.inf])["count"] == 0


def test_summarize_counts_failures_and_tolerances():
    """Statistics over successful draws only; failed draws never meet a tolerance."""
    ok = np.array([True, True, True, False, True, False, True, True, True, True])
    error = np.array([0.01, 0.02, 0.03, 0.0, 0.2, 1e9, 0.04, 0.05, 0.06, 0.07])
    attitude = np.array([0.1, 0.5, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1])
    s = summarize(ok, {"pos": error, "att": attitude}, {"pos": 0.05, "att": 0.2}, confidence=0.9)
    assert s["draws"] == 10 and s["successes"] == 8 and s["success_rate"] == 0.8
    assert s["success_ci"] == list(clopper_pearson(8, 10, 0.9)) and s["confidence"] == 0.9
    assert s["metrics"]["pos"]["max"] == 0.2 and s["metrics"]["pos"]["count"] == 8
    assert s["metrics"]["pos"]["median"] == pytest.approx(np.median(error[ok]))
    pos = s["tolerances"]["pos"]
    assert pos["successes"] == 5 and pos["trials"] == 10 and pos["threshold"] == 0.05  # 0.0 of a failed draw: no
    assert pos["ci"] == list(clopper_pearson(5, 10, 0.9))
    assert s["tolerances"]["att"]["successes"] == 7
    assert s["tolerances"]["all"]["successes"] == 4  # draw 1 meets pos but not att
    assert proportion(5, 10)["rate"] == 0.5


def test_summarize_with_no_success_gives_nulls():
    s = summarize(np.zeros(5, bool), {"pos": np.arange(5.0)})
    assert s["success_rate"] == 0 and s["success_ci"][0] == 0.0
    assert s["metrics"]["pos"]["median"] is None
    assert math.isclose(s["success_ci"][1], 1 - 0.025 ** (1 / 5))


@pytest.mark.parametrize(
    "tolerances, needle", [({"nope": 1.0}, "unknown metric"), ({"pos": -1.0}, ">= 0"), ({"pos": math.nan}, ">= 0")]
)
def test_summarize_rejects_bad_tolerances(tolerances, needle):
    with pytest.raises(ValueError, match=needle):
        summarize(np.ones(3, bool), {"pos": np.ones(3)}, tolerances)


def test_clean_draws_needed_and_the_failure_upper_bound_agree():
    for rate in (1e-2, 1e-3, 1e-4):
        n = clean_draws_needed(rate)
        assert failure_upper_bound(0, n) <= rate < failure_upper_bound(0, n - 1)
    assert clean_draws_needed(1e-3) == 2995 and clean_draws_needed(1e-4) == 29956
    with pytest.raises(ValueError, match="strictly between"):
        clean_draws_needed(0.0)


def test_quantile_intervals_cover_the_true_quantile():
    """Order-statistic intervals of p99 over 600 exponential draws cover -ln(0.01) in >= 95 % of 400 runs."""
    rng = np.random.default_rng(3)
    truth, covered, closed = -np.log(0.01), 0, 0
    for _ in range(400):
        ci = quantile_interval(rng.exponential(size=600), 0.99)["ci"]
        closed += ci[1] is not None
        covered += ci[0] is not None and ci[1] is not None and ci[0] <= truth <= ci[1]
    assert closed == 400 and covered / 400 >= 0.93  # >= 95 % in expectation; 0.93 leaves room for the 400 samples
    # a failed draw (+inf) is the worst: p50 of [1, 2, inf] is 2, and an end on a failure is None
    q = quantile_interval([1.0, np.inf, 2.0], 0.5, 0.5)
    assert q["value"] == 2.0
    assert quantile_interval([1.0, np.inf], 0.9)["ci"][1] is None
    with pytest.raises(ValueError, match="NaN"):
        quantile_interval([1.0, np.nan], 0.5)
