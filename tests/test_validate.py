"""The tuner's stated success rate: one-sided Clopper-Pearson bounds and the back-off along the log-gain line.

The back-off is tested on a tuner whose flights are scripted (status per draw from the
point's position on the line), so every branch runs in milliseconds; the tune CLI's own
validation runs in tests/test_tuning.py.
"""

from types import SimpleNamespace

import numpy as np
import pytest

from rise_jax.batch.statistics import clopper_pearson, failures_allowed, success_lower_bound
from rise_jax.loop.rollout import OK, STATUS_NAMES
from tuning.validate import VALIDATION_STREAM, validate_and_back_off

ATTITUDE = STATUS_NAMES.index("attitude-limit")
quiet = lambda *_: None  # noqa: E731


def test_one_sided_bound_of_clean_draws_is_alpha_to_the_one_over_n():
    assert success_lower_bound(3000, 3000) == pytest.approx(0.05 ** (1 / 3000), rel=1e-12)
    assert success_lower_bound(3000, 3000) > 0.999
    assert success_lower_bound(0, 10) == 0.0
    # one-sided at 95 % is the lower end of the two-sided 90 % interval
    assert success_lower_bound(97, 100) == pytest.approx(clopper_pearson(97, 100, 0.90)[0], rel=1e-12)
    assert failures_allowed(3000, 0.999) == 0 and failures_allowed(2000, 0.999) == -1
    assert failures_allowed(500, 0.98) >= 3
    for k in range(failures_allowed(500, 0.98) + 1):
        assert success_lower_bound(500 - k, 500) >= 0.98
    assert success_lower_bound(500 - failures_allowed(500, 0.98) - 1, 500) < 0.98


class ScriptedTuner:
    """Gains are {"g": [log-gain]}; a draw fails when its threshold is below the point's log-gain."""

    def __init__(self, thresholds, chunk=8):
        self.thresholds = np.asarray(thresholds, float)
        self.config = SimpleNamespace(heldout_draws=chunk)
        self.param = SimpleNamespace(to_z=lambda g: np.asarray(g["g"], float), to_gains=lambda z: {"g": np.asarray(z)})
        self.streams = []

    def validation_status(self, gains, stream):
        self.streams.append(stream)
        c = stream - VALIDATION_STREAM
        chunk = self.thresholds[c * self.config.heldout_draws : (c + 1) * self.config.heldout_draws]
        chunk = np.pad(chunk, (0, self.config.heldout_draws - len(chunk)), constant_values=np.inf)
        return np.where(chunk < float(gains["g"][0]), ATTITUDE, OK)

    @staticmethod
    def status_counts(status):
        return {name: int(np.sum(status == code)) for code, name in enumerate(STATUS_NAMES)}


def test_back_off_keeps_the_largest_fraction_that_reaches_the_target():
    # 60 draws; the tuned point (log-gain 1.0) fails the 5 draws with thresholds in (0.7, 1.0);
    # at a = 0.7 (log-gain 0.7) every draw flies: 0 failures in 60 bound the rate by 95.1 %.
    rng = np.random.default_rng(0)
    thresholds = np.concatenate([[0.75, 0.8, 0.85, 0.9, 0.95], rng.uniform(1.5, 3.0, 55)])
    rng.shuffle(thresholds)
    tuner = ScriptedTuner(thresholds)
    result = validate_and_back_off(tuner, {"g": [0.0]}, {"g": [1.0]}, 60, 0.95, log=quiet)
    assert result["reached"] and result["fraction"] == pytest.approx(0.7)
    assert float(result["gains"]["g"][0]) == pytest.approx(0.7)
    fractions = [p["fraction"] for p in result["points"]]
    assert fractions == pytest.approx([1.0, 0.9, 0.8, 0.7])
    last = result["points"][-1]
    assert last["successes"] == last["trials"] == 60 and last["lower_bound"] == pytest.approx(0.05 ** (1 / 60))
    # the failing points stopped early: once 1 failure was seen (none allowed)
    assert all(not p["complete"] and p["trials"] < 60 for p in result["points"][:-1])
    assert result["rollouts"] == sum(p["trials"] for p in result["points"])
    # every point flew the same draws (paired): the chunks restart at the first stream
    assert tuner.streams.count(VALIDATION_STREAM) == 4


def test_unreachable_target_says_so_and_keeps_the_tuned_gains():
    tuner = ScriptedTuner(np.full(60, -1.0))  # every draw fails anywhere on [0, 1]
    result = validate_and_back_off(tuner, {"g": [0.0]}, {"g": [1.0]}, 60, 0.95, steps=4, log=quiet)
    assert not result["reached"] and result["fraction"] is None
    assert float(result["gains"]["g"][0]) == 1.0
    assert [p["fraction"] for p in result["points"]] == pytest.approx([1.0, 0.75, 0.5, 0.25, 0.0])


def test_too_few_draws_for_the_target_is_a_clear_error():
    with pytest.raises(ValueError, match=r"cannot show a success rate of 0.999.*at least 2995 draws"):
        validate_and_back_off(ScriptedTuner(np.ones(8)), {"g": [0.0]}, {"g": [1.0]}, 1000, 0.999, log=quiet)
