"""The sampled-loop restoration (tuning.optimize.restore_stability) on growth rates whose
form is known: two analysis windows whose gradients pull apart, and a flight that fails
past a bound. A stand-in tuner gives the rates and gradients, so nothing compiles."""

import numpy as np
import pytest

from tuning.loss import LossConfig
from tuning.optimize import STABILITY_MARGIN, Restorations, Restored, least_norm_step, restoration_line, restore_stability


class _Windows:
    """A tuner whose draws' window growth rates are ``rates(z) -> (B, T)``, linear or not,
    with the gradient of each draw's largest window by central differences; nan past a failure."""

    def __init__(self, rates, limit=0.0):
        self.rates = rates
        self.problem = type("P", (), {"loss": LossConfig(stability_weight=0.1, stability_limit=limit)})()
        self.evaluations = 0

    def place(self, z):
        return np.asarray(z, dtype=np.float64)

    def stability_windows(self, z, iteration):
        self.evaluations += 1
        z = np.asarray(z, dtype=np.float64)
        rates = self.rates(z)
        sigma = np.nanmax(np.where(np.isnan(rates), -np.inf, rates), axis=1)
        failed = np.all(np.isnan(rates), axis=1)
        grad = np.zeros((rates.shape[0], z.size))
        for b in range(rates.shape[0]):
            if failed[b]:
                continue
            w = int(np.nanargmax(rates[b]))
            for i in range(z.size):
                h = np.zeros_like(z)
                h[i] = 1e-6
                grad[b, i] = (self.rates(z + h)[b, w] - self.rates(z - h)[b, w]) / 2e-6
        return np.where(failed, np.nan, sigma), grad, rates


def _opposed(z):
    """Two windows whose gradients point nearly against each other in z[1]: a step that lowers
    one raises the other. Draw 1 is draw 0 a little faster."""
    one = np.array([1.0 - z[0] + 3.0 * z[1], 0.9 - z[0] - 3.0 * z[1]])
    return np.stack([one, one - 0.2])


def test_restoration_meets_every_window_at_once():
    """Linear rates, so once both windows' gradients are seen one step meets them both: the
    restoration ends in at most three evaluations of the rates with every window below the
    limit by the margin. (A step on the largest window alone raises the other window by
    more than it lowers the first, so the steps walk between the two.)"""
    tuner = _Windows(_opposed)
    z, steps, met = restore_stability(tuner, np.zeros(2), 0)
    assert met and steps <= 2, (steps, z)
    assert tuner.evaluations <= 3
    assert np.all(_opposed(z) <= -STABILITY_MARGIN + 1e-6), _opposed(z)
    # Least-norm: z[1] is where the two windows disagree, so the step leaves it near 0.
    assert abs(z[1]) < 0.05 * abs(z[0]), z


def test_restoration_halves_a_step_after_which_a_flight_fails():
    """The growth rate falls as z[0] grows, but every flight fails past z[0] = 0.6, before
    the limit is reached (at z[0] = 1): the restoration halves the steps that cross the failure, never
    returns a point where a draw fails, and says that it did not meet the limit."""

    def failing(z):
        rates = np.array([[1.0 - z[0], 0.5 - z[0]]] * 2)
        return np.where(z[0] > 0.6, np.nan, rates)

    tuner = _Windows(failing)
    z, steps, met = restore_stability(tuner, np.zeros(1), 0)
    assert not met and steps > 0
    assert np.all(np.isfinite(failing(z))) and 0 < z[0] <= 0.6, z


def test_a_flight_that_fails_after_the_first_window_is_a_failed_step():
    """As the sampled loop reports it: the first window is always flown, and a flight that
    fails later leaves only its later windows nan (the growth rate over the flown windows
    stays finite). Past z[0] = 0.3 the second window's flight fails on every draw, before
    the first window's limit (z[0] = 1) is reached: the restoration must not call the
    limit met at a point where the flights fail, nor return such a point."""

    def later_failure(z):
        rates = np.array([[1.0 - z[0], 0.5 - z[0]]] * 2)
        rates[:, 1] = np.where(z[0] > 0.3, np.nan, rates[:, 1])
        return rates

    tuner = _Windows(later_failure)
    z, steps, met = restore_stability(tuner, np.zeros(1), 0)
    assert not met and steps > 0
    assert np.all(np.isfinite(later_failure(z))) and 0 < z[0] <= 0.3, z


def test_a_mode_no_gain_moves_does_not_stop_the_others():
    """Draw 0's mode does not depend on z (a frozen gain's channel); draw 1's does. The step
    restores draw 1 and reports the limit as missed, since draw 0 stays above it."""
    tuner = _Windows(lambda z: np.array([[0.5 + 0 * z[0]], [1.0 - z[0]]]))
    z, steps, met = restore_stability(tuner, np.zeros(1), 0)
    assert not met and tuner.evaluations <= 3
    np.testing.assert_allclose(1.0 - z[0], -STABILITY_MARGIN, atol=1e-6)


def test_restoration_leaves_a_decaying_loop_alone():
    tuner = _Windows(lambda z: np.array([[-1.0 + 0 * z[0], -2.0]]))
    z, steps, met = restore_stability(tuner, np.array([0.3]), 0)
    assert met and steps == 0 and z[0] == 0.3 and tuner.evaluations == 1


def test_least_norm_step_solves_the_inequalities_and_says_when_none_can():
    rows = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    bounds = np.array([-1.0, 4.0, 0.5])  # the second and third are slack at the solution
    dz = least_norm_step(rows, bounds)
    np.testing.assert_allclose(dz, [-1.0, 0.0], atol=1e-6)
    # x <= -1 and -x <= -1 together have no solution.
    assert least_norm_step(np.array([[1.0], [-1.0]]), np.array([-1.0, -1.0])) is None


@pytest.mark.parametrize("limit", [0.0, 0.5])
def test_restoration_targets_the_margin_below_the_limit(limit):
    tuner = _Windows(lambda z: np.array([[limit + 0.8 - z[0]]]), limit=limit)
    z, steps, met = restore_stability(tuner, np.zeros(1), 0)
    assert met and steps == 1
    np.testing.assert_allclose(limit + 0.8 - z[0], limit - STABILITY_MARGIN, atol=1e-6)


def test_the_log_line_says_which_limit_was_missed():
    """A restoration that ran out of steps is reported as missed, not as restored."""
    loss = LossConfig(stability_weight=0.1, stability_limit=0.0)
    moved = lambda: ["K_s[0] 1 -> 2"]  # noqa: E731
    both = Restorations(None, Restored(None, 3, True), Restored(None, 20, False))
    line = restoration_line(both, loss, moved)
    assert line.startswith("restored the control-rate limit 1 in 3 steps; did not reach a sampled-loop growth rate "
                           "below 0 /s after 20 steps"), line  # fmt: skip
    assert line.endswith(": K_s[0] 1 -> 2")
    assert "restored" not in restoration_line(Restorations(None, Restored(None, 0, True), Restored(None, 4, False)),
                                              loss, moved)  # fmt: skip
    assert restoration_line(Restorations(None, Restored(None, 0, True), Restored(None, 0, True)), loss, moved) is None
