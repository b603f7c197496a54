"""Summary statistics of Monte Carlo results: binomial rates with exact intervals, quantiles.

Plain numpy/scipy on host arrays (no JAX): these run once on the gathered results.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import betaincinv
from scipy.stats import binom


def _check_confidence(confidence) -> float:
    if isinstance(confidence, bool) or not isinstance(confidence, (int, float)) or not 0 < confidence < 1:
        raise ValueError(f"confidence must be a number strictly between 0 and 1, got {confidence!r}")
    return float(confidence)


def clopper_pearson(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) two-sided interval for a binomial proportion.

    With alpha = 1 - confidence and k successes in n trials,

        low  = Beta^{-1}(alpha/2;     k,     n - k + 1)   (0 when k = 0)
        high = Beta^{-1}(1 - alpha/2; k + 1, n - k)       (1 when k = n)

    i.e. the p at which P(X >= k | p) = alpha/2, resp. P(X <= k | p) = alpha/2. The
    coverage is at least ``confidence`` for every true p (conservative).

    Args:
        successes: k, an integer in [0, n]. trials: n >= 1. confidence: in (0, 1).
    Returns:
        (low, high), floats in [0, 1].
    """
    k, n = int(successes), int(trials)
    if k != successes or n != trials or n < 1 or not 0 <= k <= n:
        raise ValueError(f"need integers 0 <= successes <= trials, trials >= 1; got {successes!r} of {trials!r}")
    alpha = 1.0 - _check_confidence(confidence)
    low = 0.0 if k == 0 else float(betaincinv(k, n - k + 1, alpha / 2))
    high = 1.0 if k == n else float(betaincinv(k + 1, n - k, 1 - alpha / 2))
    return low, high


def success_lower_bound(successes: int, trials: int, confidence: float = 0.95) -> float:
    """One-sided exact (Clopper-Pearson) lower confidence bound of a success rate.

    low = Beta^{-1}(alpha; k, n - k + 1) with alpha = 1 - confidence (0 when k = 0): the
    rate p at which P(X >= k | p) = alpha. With no failure it is alpha^(1/n): 3000 clean
    draws bound the success rate below by 99.90 % at 95 % confidence.
    """
    k, n = int(successes), int(trials)
    if k != successes or n != trials or n < 1 or not 0 <= k <= n:
        raise ValueError(f"need integers 0 <= successes <= trials, trials >= 1; got {successes!r} of {trials!r}")
    alpha = 1.0 - _check_confidence(confidence)
    return 0.0 if k == 0 else float(betaincinv(k, n - k + 1, alpha))


def failures_allowed(trials: int, target: float, confidence: float = 0.95) -> int:
    """The most failures in ``trials`` draws whose one-sided lower bound still reaches ``target`` (-1: none does)."""
    allowed = -1
    for failures in range(trials + 1):
        if success_lower_bound(trials - failures, trials, confidence) < target:
            break
        allowed = failures
    return allowed


def proportion(successes: int, trials: int, confidence: float = 0.95) -> dict:
    """``{"successes", "trials", "rate", "ci": [low, high], "confidence"}`` (Clopper-Pearson)."""
    low, high = clopper_pearson(successes, trials, confidence)
    return {
        "successes": int(successes),
        "trials": int(trials),
        "rate": successes / trials,
        "ci": [low, high],
        "confidence": float(confidence),
    }


def describe(values) -> dict:
    """``{"count", "mean", "median", "p95", "max"}`` of the finite entries of ``values``.

    p95 is numpy's default (linear-interpolation) 95th percentile. With no finite value
    every statistic is None (JSON null), never NaN.
    """
    x = np.asarray(values, dtype=np.float64).ravel()
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"count": 0, "mean": None, "median": None, "p95": None, "max": None}
    return {
        "count": int(x.size),
        "mean": float(np.mean(x)),
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
        "max": float(np.max(x)),
    }


def summarize(ok, values: dict, tolerances: dict | None = None, confidence: float = 0.95) -> dict:
    """Success rate, per-metric statistics over successful draws, fractions within tolerance.

    Args:
        ok: (N,) bool, the draws that succeeded.
        values: metric name -> (N,) per-draw values (e.g. from
            ``rise_jax.batch.montecarlo.scalar_metrics``).
        tolerances: metric name -> threshold; a draw meets it when it succeeded and its
            value is <= the threshold (failed draws never do). With several, ``"all"``
            counts the draws that meet every one.
        confidence: level of every Clopper-Pearson interval.
    Returns:
        ``{"draws", "successes", "success_rate", "success_ci", "confidence",
        "metrics": {name: describe(...)}, "tolerances": {name: {"threshold", ...proportion}}}``.
    """
    confidence = _check_confidence(confidence)
    ok = np.asarray(ok, dtype=bool).ravel()
    n = int(ok.size)
    if n == 0:
        raise ValueError("no draws to summarise")
    k = int(ok.sum())
    rate = proportion(k, n, confidence)
    out = {
        "draws": n,
        "successes": k,
        "success_rate": rate["rate"],
        "success_ci": rate["ci"],
        "confidence": confidence,
        "metrics": {},
        "tolerances": {},
    }
    for name, v in values.items():
        v = np.asarray(v, dtype=np.float64).ravel()
        if v.shape != ok.shape:
            raise ValueError(f"metric {name} has {v.size} values for {n} draws")
        out["metrics"][name] = describe(v[ok])
    tolerances = tolerances or {}
    meets_all = ok.copy()
    for name, threshold in tolerances.items():
        if name not in values:
            raise ValueError(f"tolerance on unknown metric {name!r}; metrics: {', '.join(values)}")
        if not (isinstance(threshold, (int, float)) and math.isfinite(threshold) and threshold >= 0):
            raise ValueError(f"tolerance on {name} must be a finite number >= 0, got {threshold!r}")
        v = np.asarray(values[name], dtype=np.float64).ravel()
        meets = ok & np.isfinite(v) & (v <= threshold)
        meets_all &= meets
        out["tolerances"][name] = {"threshold": float(threshold), **proportion(int(meets.sum()), n, confidence)}
    if len(tolerances) > 1:
        out["tolerances"]["all"] = {"threshold": None, **proportion(int(meets_all.sum()), n, confidence)}
    return out


def failure_upper_bound(failures: int, trials: int, confidence: float = 0.95) -> float:
    """One-sided exact (Clopper-Pearson) upper confidence bound of a failure rate.

    The complement of :func:`success_lower_bound`: with no failure in n draws it is
    1 - alpha^(1/n), e.g. 0.0998 % for 3000 clean draws at 95 % confidence.
    """
    return 1.0 - success_lower_bound(trials - failures, trials, confidence)


def clean_draws_needed(failure_rate: float, confidence: float = 0.95) -> int:
    """The fewest draws that, all clean, show a failure rate below ``failure_rate`` at ``confidence``.

    The smallest n with (1 - r)^n <= alpha, i.e. n = ceil(ln alpha / ln(1 - r)):
    2995 draws for r = 1e-3 at 95 %, 29956 for r = 1e-4.
    """
    if isinstance(failure_rate, bool) or not isinstance(failure_rate, (int, float)) or not 0 < failure_rate < 1:
        raise ValueError(f"failure rate must be a number strictly between 0 and 1, got {failure_rate!r}")
    alpha = 1.0 - _check_confidence(confidence)
    n = math.ceil(math.log(alpha) / math.log1p(-failure_rate))
    while n > 1 and (1 - failure_rate) ** (n - 1) <= alpha:  # guard the rounding of the logs
        n -= 1
    while (1 - failure_rate) ** n > alpha:
        n += 1
    return int(n)


def quantile_interval(values, q: float, confidence: float = 0.95) -> dict:
    """The ``q`` quantile of ``values`` with a distribution-free (order-statistic) interval.

    ``values`` may hold +inf (a failed draw: worse than any error) but no NaN. With the n
    values sorted, the estimate is the order statistic x_(ceil(n q)) and the interval is
    [x_(l), x_(u)], the narrowest order statistics with

        P(B < l) <= alpha/2,  P(B >= u) <= alpha/2,  B ~ Binomial(n, q),

    so it covers the true quantile with probability >= ``confidence`` for any continuous
    distribution. An end that no order statistic reaches (too few draws for this tail,
    e.g. the upper end of p99.9 with fewer than about 3700 draws at 95 %) is None, and so
    is any end, or the estimate, that falls on a failed draw.
    Returns ``{"value", "ci": [low, high]}``.
    """
    x = np.sort(np.asarray(values, dtype=np.float64).ravel())
    if x.size == 0 or np.isnan(x).any():
        raise ValueError("quantile_interval needs at least one value and no NaN")
    if not 0 < q < 1:
        raise ValueError(f"q must be strictly between 0 and 1, got {q!r}")
    alpha = 1.0 - _check_confidence(confidence)
    n = x.size
    cdf = binom.cdf(np.arange(n + 1), n, q)  # cdf[j] = P(B <= j)
    # l: the largest j (1-based) with P(B <= j - 1) <= alpha/2; 0 when none (no lower end)
    lows = np.nonzero(cdf[:n] <= alpha / 2)[0]
    low = int(lows[-1]) + 1 if lows.size else 0
    # u: the smallest j with P(B <= j - 1) >= 1 - alpha/2; n + 1 when none (no upper end)
    highs = np.nonzero(cdf[:n] >= 1 - alpha / 2)[0]
    high = int(highs[0]) + 1 if highs.size else n + 1

    def order(j):
        return float(x[j - 1]) if 1 <= j <= n and np.isfinite(x[j - 1]) else None

    return {"value": order(max(1, math.ceil(n * q - 1e-12))), "ci": [order(low), order(high)]}


def rare_event_view(ok, values: dict, confidence: float = 0.95, target_failure_rate: float | None = None,
                    quantiles=(0.99, 0.999)) -> dict:  # fmt: skip
    """The failure rate with its exact upper bound, and the tail of the error metrics.

    Args:
        ok: (N,) bool, the draws that succeeded.
        values: metric name -> (N,) per-draw values; failed draws count as +inf (worse
            than any error), so "p99.9 <= x" reads "99.9 % of draws flew with an error <= x".
        target_failure_rate: when given, how many clean draws show it and whether this run does.
    Returns:
        ``{"failures", "draws", "failure_rate", "failure_upper_bound", "confidence",
        "tail": {name: {"p99": {"value", "ci"}, ...}}, "target": {...}}``.
    """
    confidence = _check_confidence(confidence)
    ok = np.asarray(ok, dtype=bool).ravel()
    n = int(ok.size)
    if n == 0:
        raise ValueError("no draws to summarise")
    failures = int(n - ok.sum())
    out = {
        "failures": failures,
        "draws": n,
        "failure_rate": failures / n,
        "failure_upper_bound": failure_upper_bound(failures, n, confidence),
        "confidence": confidence,
        "tail": {},
    }
    for name, v in values.items():
        v = np.asarray(v, dtype=np.float64).ravel()
        if v.shape != ok.shape:
            raise ValueError(f"metric {name} has {v.size} values for {n} draws")
        v = np.where(ok & np.isfinite(v), v, np.inf)
        out["tail"][name] = {_percentile_name(q): quantile_interval(v, q, confidence) for q in quantiles}
    if target_failure_rate is not None:
        needed = clean_draws_needed(target_failure_rate, confidence)
        out["target"] = {
            "failure_rate": float(target_failure_rate),
            "clean_draws_needed": needed,
            "shown": out["failure_upper_bound"] <= target_failure_rate,
        }
    return out


def _percentile_name(q: float) -> str:
    """0.99 -> "p99", 0.999 -> "p99.9"."""
    return "p" + f"{100 * q:.6f}".rstrip("0").rstrip(".")
