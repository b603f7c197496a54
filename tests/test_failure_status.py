"""Each failure of a rollout triggered on purpose: its status label, its step, what is kept.

One compiled rollout (paper arm, RISE, 0.1 s, nominal plant) serves every test: the
failures come from the scenario's disturbance or from the gains, which are arguments.
The failing step is determined independently of the rollout's bookkeeping: from the
time at which the cause sets in, or by integrating the last recorded state one step
with a textbook RK4 (tests/rollout_helpers.py). The non-positive-thrust failure is in
test_closed_loop.py (a reference that falls faster than gravity).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax.controllers.gains import default_gains
from rise_jax.scenarios.references import paper_scenario, sinusoids
from rise_jax.loop.rollout import STATUS_NAMES, SimSettings, make_rollout
from rollout_helpers import recorded_errors, rms, row_stepper

SETTINGS = SimSettings(duration=0.1, dt=1e-3, final_window=0.04)
N = 2  # joints of the paper arm


@pytest.fixture(scope="module")
def problem():
    model, nominal = rise_jax.paper_model()
    return model, nominal, default_gains("rise"), jax.jit(make_rollout(model, "rise", SETTINGS))


def _disturbance(offsets=None, terms=None):
    """A disturbance of the paper arm: constant ``offsets`` (6 + n) plus ``terms`` {channel: [(a, w, phase)]}."""
    channels = [[] for _ in range(6 + N)]
    for channel, value in (terms or {}).items():
        channels[channel] = value
    return sinusoids(channels, offsets)


def _assert_frozen_from(q, step):
    """Rows step.. of a record all equal row ``step`` (the state freezes at the last good one)."""
    q = np.asarray(q)
    np.testing.assert_array_equal(q[step:], np.broadcast_to(q[step], q[step:].shape))
    assert np.any(q[step] != q[step - 1])


def _assert_metrics_cover_good_steps(metrics, traj, step):
    """RMS errors and the completed fraction count the steps 0 .. step-1 only."""
    e = recorded_errors(traj)[:step]
    np.testing.assert_allclose(metrics.rms_position_error, rms(e[:, :3]), rtol=1e-10, atol=1e-16)
    np.testing.assert_allclose(metrics.rms_attitude_error, rms(e[:, 6:9]), rtol=1e-10, atol=1e-16)
    np.testing.assert_allclose(metrics.rms_joint_error, rms(e[:, 9:]), rtol=1e-10, atol=1e-16)
    assert float(metrics.completed_fraction) == pytest.approx(step / SETTINGS.n_steps, rel=1e-12)
    for name in ("rms_position_error", "final_rms_position_error", "tracking_cost", "max_abs_position_error"):
        assert np.all(np.isfinite(np.asarray(getattr(metrics, name)))), name


def test_attitude_limit(problem):
    """A 300 N m roll torque on the base tips it past |roll| = pi/2 (Assumption 1) in ~30 ms.

    Independently: the last recorded good state, integrated one step with its recorded
    input, lands beyond pi/2; the step before it lands on the next recorded row.
    """
    model, nominal, gains, run = problem
    offsets = np.zeros(6 + N)
    offsets[3] = 300.0
    scenario = paper_scenario(2, disturbance=False)._replace(disturbance=_disturbance(offsets))
    result = run(nominal, nominal, gains, scenario)
    m, traj = result.metrics, result.trajectory
    assert STATUS_NAMES[int(m.status)] == "attitude-limit"
    step = int(m.failure_step)
    assert 5 < step < SETTINGS.n_steps - 5  # mid-run
    q = np.asarray(traj.q)
    assert np.all(np.isfinite(q)) and np.all(np.abs(q[:, 3:5]) < np.pi / 2)
    rows = slice(step - 1, step + 1)
    stepper = row_stepper(model, nominal, scenario.disturbance, SETTINGS.dt, 1)
    q_next, qd_next = stepper(traj.q[rows], traj.qd[rows], traj.u[rows], traj.t[rows])
    np.testing.assert_allclose(q_next[0], traj.q[step], rtol=1e-12, atol=1e-12)
    assert abs(float(q_next[1][3])) >= np.pi / 2 > abs(float(q[step, 3]))
    assert np.all(np.isfinite(np.asarray(q_next)))  # an attitude failure, not a NaN
    assert np.all(np.asarray(traj.u[: step + 1, 0]) > 0)  # nor a thrust failure
    _assert_frozen_from(traj.q, step)
    _assert_metrics_cover_good_steps(m, traj, step)
    # The tilt runs through the safety margin first: safety_violation recomputed over the
    # steps 0 .. step (the failing step counts), each excursion 1 at the failure boundary.
    a = SETTINGS.tilt_margin
    tilt = np.maximum(np.abs(q[: step + 1, 3:5]) - a, 0.0) / (np.pi / 2 - a)
    thrust_margin = SETTINGS.thrust_margin * float(nominal.total_mass) * model.gravity
    low = np.maximum(thrust_margin - np.asarray(traj.u[: step + 1, 0]), 0.0) / thrust_margin
    expected = SETTINGS.control_period * np.sum(np.concatenate([low[:, None], tilt], axis=1) ** 2, axis=0)
    assert expected[1] > 0.001
    np.testing.assert_allclose(m.safety_violation, expected, rtol=1e-10, atol=1e-300)


def test_nan_mid_run(problem):
    """A disturbance that turns NaN at t0 = 20.3 ms makes the state NaN at the first step
    whose RK4 stages reach t0: step 20 (stages at 20, 20.5, 21 ms; step 19 ends at 20 ms).

    The term is 1e-3 sin(w t + phi) with phi = the largest float and w t reaching half its
    spacing (2^970) at t0: w t + phi overflows to inf there, and sin(inf) is NaN. Before
    t0 the force is at most 1 mN, so nothing else fails first.
    """
    model, nominal, gains, run = problem
    t0 = 0.0203
    phase = float(np.finfo(np.float64).max)
    dist = _disturbance(terms={0: [(1e-3, 2.0**970 / t0, phase)]})
    assert np.isfinite(float(dist(jnp.asarray(0.0200))[0])) and np.isnan(float(dist(jnp.asarray(0.0205))[0]))
    scenario = paper_scenario(2, disturbance=False)._replace(disturbance=dist)
    result = run(nominal, nominal, gains, scenario)
    m, traj = result.metrics, result.trajectory
    assert STATUS_NAMES[int(m.status)] == "nan"
    expected = int(np.ceil(t0 / SETTINGS.dt - 1.0))  # first k with k dt + dt >= t0
    assert int(m.failure_step) == expected == 20
    for field in traj:
        assert np.all(np.isfinite(np.asarray(field)))  # the NaN state is never recorded
    _assert_frozen_from(traj.q, expected)
    _assert_metrics_cover_good_steps(m, traj, expected)


def _nan_gain_run(problem):
    _, nominal, gains, run = problem
    bad = dict(gains, K_fp=gains["K_fp"].at[0].set(jnp.nan))
    return run(nominal, nominal, bad, paper_scenario(2)).metrics


def test_nan_at_step_zero(problem):
    """A NaN gain makes the very first command NaN: status nan at step 0, nothing simulated.

    No step was live, so the position error sums are empty (0) and the thrust extremes NaN.
    """
    m = _nan_gain_run(problem)
    assert STATUS_NAMES[int(m.status)] == "nan" and int(m.failure_step) == 0
    assert float(m.completed_fraction) == 0.0
    np.testing.assert_array_equal(m.rms_position_error, np.zeros(3))
    np.testing.assert_array_equal(m.max_abs_position_error, np.zeros(3))
    assert np.isnan(float(m.min_thrust)) and np.isnan(float(m.max_thrust))


def test_nan_command_does_not_leak_into_error_metrics(problem):
    """The sums weight dead steps by 0; a NaN command (and the NaN desired attitude eq. (9)
    makes of it) must not turn them into NaN: no live step, so every sum is 0."""
    m = _nan_gain_run(problem)
    names = ("rms_attitude_error", "final_rms_attitude_error", "rms_joint_error", "tracking_cost",
             "integrated_squared_error", "integrated_squared_effort")  # fmt: skip
    for name in names:
        assert np.all(np.asarray(getattr(m, name)) == 0.0), (name, getattr(m, name))


def test_ok_run_reports_no_failure(problem):
    """The same program on the paper scenario: status ok, failure step -1, all steps live."""
    _, nominal, gains, run = problem
    m = run(nominal, nominal, gains, paper_scenario(2)).metrics
    assert STATUS_NAMES[int(m.status)] == "ok" and int(m.failure_step) == -1
    assert float(m.completed_fraction) == 1.0
