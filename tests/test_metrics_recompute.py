"""Every rollout metric recomputed from the recorded trajectory (rise_jax.loop.rollout.Metrics).

The rollout accumulates its metrics inside the scan; here they are recomputed with numpy
from the rows it records (t, q, u, com, com_desired, q_f_desired, com_estimate). A
control period of 2 ms (control_every = 2) keeps the period apart from the plant step,
and a per-body plant (masses off in different directions, link CoMs moved) keeps the
true CoM apart from the controller's estimate.
"""

import jax
import numpy as np
import pytest

import rise_jax
from rise_jax.controllers.gains import default_gains
from rise_jax.scenarios.references import paper_scenario
from rise_jax.loop.rollout import OK, SimSettings, make_rollout
from rollout_helpers import recorded_errors, rms

SETTINGS = SimSettings(duration=0.1, dt=1e-3, control_every=2, final_window=0.03)


@pytest.fixture(scope="module")
def run():
    model, nominal = rise_jax.paper_model()
    true = nominal._replace(
        base_mass=nominal.base_mass * 1.2,
        base_inertia=nominal.base_inertia * 1.1,
        link_mass=nominal.link_mass * np.array([0.8, 1.3]),
        link_com=nominal.link_com + np.array([[0.005, -0.003, 0.002], [-0.004, 0.0, 0.003]]),
    )
    result = jax.jit(make_rollout(model, "rise", SETTINGS))(true, nominal, default_gains("rise"), paper_scenario(2))
    metrics = jax.tree.map(np.asarray, result.metrics)
    traj = jax.tree.map(np.asarray, result.trajectory)
    return model, nominal, metrics, traj


def _close(actual, expected, name):
    np.testing.assert_allclose(actual, expected, rtol=1e-10, atol=1e-300, err_msg=name)


def test_record_layout(run):
    _, _, m, traj = run
    assert int(m.status) == OK and int(m.failure_step) == -1
    period = SETTINGS.control_period
    np.testing.assert_allclose(traj.t, period * np.arange(SETTINGS.n_steps), rtol=0, atol=1e-15)
    assert traj.q.shape == (SETTINGS.n_steps, 8) and traj.u.shape == (SETTINGS.n_steps, 6)
    assert float(m.completed_fraction) == 1.0
    # The plant is not the nominal one, so the estimate is off the true CoM.
    assert np.max(np.abs(traj.com - traj.com_estimate)) > 1e-3


def test_rms_errors(run):
    """RMS over every step: CoM, base, attitude (vs the eq. (9) desired attitude), joints."""
    _, _, m, traj = run
    e = recorded_errors(traj)
    _close(m.rms_position_error, rms(e[:, :3]), "rms_position_error")
    _close(m.rms_base_position_error, rms(e[:, 3:6]), "rms_base_position_error")
    _close(m.rms_attitude_error, rms(e[:, 6:9]), "rms_attitude_error")
    _close(m.rms_joint_error, rms(e[:, 9:]), "rms_joint_error")
    _close(m.max_abs_position_error, np.max(np.abs(e[:, :3]), axis=0), "max_abs_position_error")
    _close(m.rms_com_estimate_error, rms(traj.com_estimate - traj.com_desired), "rms_com_estimate_error")


def test_final_window_rms(run):
    """The final window is the steps with t >= duration - final_window (15 of the 50 here)."""
    _, _, m, traj = run
    final = traj.t >= SETTINGS.duration - SETTINGS.final_window - 1e-9
    assert final.sum() == 15
    e = recorded_errors(traj)[final]
    _close(m.final_rms_position_error, rms(e[:, :3]), "final_rms_position_error")
    _close(m.final_rms_base_position_error, rms(e[:, 3:6]), "final_rms_base_position_error")
    _close(m.final_rms_attitude_error, rms(e[:, 6:9]), "final_rms_attitude_error")
    _close(m.final_rms_joint_error, rms(e[:, 9:]), "final_rms_joint_error")
    estimate, com, desired = traj.com_estimate[final], traj.com[final], traj.com_desired[final]
    _close(m.final_rms_com_estimate_error, rms(estimate - desired), "final_rms_com_estimate_error")
    _close(m.final_rms_com_offset, rms(com - estimate), "final_rms_com_offset")
    # The window really is a part of the run: its RMS differs from the whole run's.
    assert not np.allclose(m.final_rms_position_error, m.rms_position_error, rtol=1e-3)


def test_tracking_cost_and_integrals(run):
    """tracking_cost = sum over steps of (|e_CoM|^2 + |e_phi|^2 + |e_theta|^2) x control period
    (the base error is not in it); the integrals are per channel, also x the period."""
    model, nominal, m, traj = run
    period = SETTINGS.control_period
    e = recorded_errors(traj)
    cost = period * (np.sum(e[:, :3] ** 2) + np.sum(e[:, 6:] ** 2))
    _close(m.tracking_cost, cost, "tracking_cost")
    _close(m.integrated_squared_error, period * np.sum(e**2, axis=0), "integrated_squared_error")
    hover = np.zeros(model.n_inputs)
    hover[0] = float(nominal.total_mass) * model.gravity
    _close(m.integrated_squared_effort, period * np.sum((traj.u - hover) ** 2, axis=0), "integrated_squared_effort")


def test_input_extremes(run):
    model, _, m, traj = run
    _close(m.min_thrust, np.min(traj.u[:, 0]), "min_thrust")
    _close(m.max_thrust, np.max(traj.u[:, 0]), "max_thrust")
    _close(m.peak_abs_input, np.max(np.abs(traj.u), axis=0), "peak_abs_input")
    outside = (traj.u < model.input_lower) | (traj.u > model.input_upper)
    _close(m.saturation_time, SETTINGS.control_period * outside.sum(axis=0), "saturation_time")
