"""Closed loop (issue #3): tracking, robustness runs, failure reporting, gradients."""

import dataclasses
from importlib import resources

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax.controllers import ControlSettings, attitude_from_virtual_input
from rise_jax.gains import default_gains, load_gains
from rise_jax.references import Sinusoids, paper_scenario, sinusoids
from rise_jax.rollout import OK, SimSettings, initial_state, make_rollout
from rise_jax.uncertainty import scale_params


def _stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


@pytest.fixture(scope="module")
def paper():
    return rise_jax.paper_model()


def test_attitude_map_inverts_the_virtual_input():
    """Eq. (9) is the inverse of u_u = T_bar Psi Phi_d (eq. (5a), (8))."""
    rng = np.random.default_rng(1)
    for _ in range(20):
        u_u = rng.normal(size=2) * 5
        thrust_bar, yaw = 20 + 10 * rng.random(), rng.uniform(-3, 3)
        roll, pitch = np.asarray(attitude_from_virtual_input(jnp.asarray(u_u), thrust_bar, yaw))
        psi = np.array([[np.cos(yaw), np.sin(yaw)], [np.sin(yaw), -np.cos(yaw)]])
        phi_vec = np.array([np.tan(pitch), np.tan(roll) / np.cos(pitch)])
        np.testing.assert_allclose(thrust_bar * psi @ phi_vec, u_u, rtol=1e-12, atol=1e-12)


def test_initial_state_puts_the_true_com_on_the_reference(paper):
    model, nominal = paper
    true = scale_params(nominal, 1.3)
    scenario = paper_scenario(2)
    q, qd = initial_state(model, true, scenario)
    com = rise_jax.system_com(model, true, q)
    ref, ref_dot = scenario.reference.derivatives(0.0, order=1)
    np.testing.assert_allclose(com, ref[:3], atol=1e-12)
    _, com_dot = jax.jvp(lambda x: rise_jax.system_com(model, true, x), (q,), (qd,))
    np.testing.assert_allclose(com_dot, ref_dot[:3], atol=1e-12)
    np.testing.assert_allclose(q[6:], ref[4:], atol=1e-12)


def test_nominal_rise_tracks_both_scenarios_below_1mm(paper):
    """No uncertainty, no disturbance: final-5-s RMS CoM error < 1 mm on every axis."""
    model, nominal = paper
    run = jax.jit(jax.vmap(make_rollout(model, "rise", SimSettings(record=False)), in_axes=(None, None, None, 0)))
    scenarios = _stack([paper_scenario(1, disturbance=False), paper_scenario(2, disturbance=False)])
    metrics = run(nominal, nominal, default_gains("rise"), scenarios).metrics
    assert np.all(np.asarray(metrics.status) == OK)
    final = np.asarray(metrics.final_rms_position_error)
    assert np.all(final < 1e-3), final


def _first_window_rms(traj, window=5.0):
    t = np.asarray(traj.t)
    first = t < window
    e_z = np.asarray(traj.com)[first, 2] - np.asarray(traj.com_desired)[first, 2]
    e_att = np.asarray(traj.q)[first, 3:6] - np.asarray(traj.q_f_desired)[first, 1:4]
    e_joint = np.asarray(traj.q)[first, 6:] - np.asarray(traj.q_f_desired)[first, 4:]
    rms = lambda e: np.sqrt(np.mean(e**2, axis=0))  # noqa: E731
    return rms(e_z), rms(e_att), rms(e_joint)


@pytest.mark.parametrize("controller", ["rise", "dob", "asmc"])
def test_paper_uncertainty_and_disturbance_every_rollout_ok(paper, controller):
    """30 % uncertainty + disturbance, shipped gains: status ok and T > 0 in both scenarios."""
    model, nominal = paper
    run = jax.jit(jax.vmap(make_rollout(model, controller, SimSettings(record=False)), in_axes=(None, None, None, 0)))
    scenarios = _stack([paper_scenario(1), paper_scenario(2)])
    metrics = run(scale_params(nominal, 1.3), nominal, default_gains(controller), scenarios).metrics
    assert np.all(np.asarray(metrics.status) == OK)
    assert np.all(np.asarray(metrics.min_thrust) > 0)
    assert np.all(np.isfinite(np.asarray(metrics.final_rms_position_error)))


def test_rise_converges_on_z_attitude_and_joints(paper):
    """With the hand-tuned RISE gains (README: Table I does not converge on the joints).

    "Converges": the final-5-s RMS is below half the first-5-s RMS, or -- on channels whose
    error never grew (yaw starts on its reference) -- below the 30 urad chattering floor
    that the exact sign leaves.
    """
    model, nominal = paper
    path = resources.files("rise_jax.data") / "gains" / "rise_hand_tuned.json"
    _, gains = load_gains(path, model.n_joints, controller="rise")
    run = jax.jit(make_rollout(model, "rise", SimSettings()))
    result = run(scale_params(nominal, 1.3), nominal, gains, paper_scenario(2))
    m = result.metrics
    assert int(m.status) == OK
    first_z, first_att, first_joint = _first_window_rms(result.trajectory)
    assert float(m.final_rms_position_error[2]) < 0.2 * first_z
    floor = 3e-5
    final_att, final_joint = np.asarray(m.final_rms_attitude_error), np.asarray(m.final_rms_joint_error)
    assert np.all((final_att < 0.5 * first_att) | (final_att < floor)), (first_att, final_att)
    assert np.all((final_joint < 0.5 * first_joint) | (final_joint < floor)), (first_joint, final_joint)
    assert final_att[1] < 0.1 * first_att[1] and final_joint[0] < 0.1 * first_joint[0]


def test_divergent_rollout_reports_status_and_step(paper):
    """An impossible reference (50 m at 2 rad/s) fails inside jit: status + step, finite metrics."""
    model, nominal = paper
    scenario = paper_scenario(2)
    wild = sinusoids([[(50.0, 2.0, 0.0)], [], [], []] + [[]] * model.n_joints)
    scenario = scenario._replace(reference=Sinusoids(*[jnp.asarray(x) for x in wild]))
    run = jax.jit(make_rollout(model, "rise", SimSettings(duration=3.0)))
    result = run(nominal, nominal, default_gains("rise"), scenario)
    m = result.metrics
    assert int(m.status) != OK
    step = int(m.failure_step)
    assert 0 <= step < 3000
    # The recorded state freezes at the last good step: finite after the failure.
    assert np.all(np.isfinite(np.asarray(result.trajectory.q)))
    assert np.all(np.isfinite(np.asarray(m.rms_position_error)))


def test_control_period_zero_order_hold(paper):
    """control_every = 5 runs (5 ms control period) and stays close to the 1 ms loop."""
    model, nominal = paper
    gains = default_gains("rise")
    scen = paper_scenario(2, disturbance=False)
    fast = jax.jit(make_rollout(model, "rise", SimSettings(duration=1.0, record=False)))
    slow = jax.jit(make_rollout(model, "rise", SimSettings(duration=1.0, control_every=5, record=False)))
    m1, m5 = fast(nominal, nominal, gains, scen).metrics, slow(nominal, nominal, gains, scen).metrics
    assert int(m5.status) == OK
    np.testing.assert_allclose(m5.rms_position_error, m1.rms_position_error, rtol=0.2, atol=2e-4)


def test_gradient_of_cost_matches_finite_differences(paper):
    """d(cost)/d(gains), 1 s smooth-sign rollout, f64: central differences to 1e-4 relative."""
    model, nominal = paper
    settings = SimSettings(duration=1.0, record=False, control=ControlSettings(sign="smooth", sign_eps=0.05))
    rollout = make_rollout(model, "rise", settings)
    true = scale_params(nominal, 1.3)
    scenario = paper_scenario(2)

    def cost(gains):
        return rollout(true, nominal, gains, scenario).metrics.tracking_cost

    gains = default_gains("rise")
    value_and_grad = jax.jit(jax.value_and_grad(cost))
    cost_jit = jax.jit(cost)
    _, grad = value_and_grad(gains)
    checks = [("K_up", 0), ("Lambda_u1", 1), ("K_u", 0), ("rho_u", None), ("K_fp", 1), ("Lambda_f3", 4)]
    for name, index in checks:
        direction = jax.tree.map(jnp.zeros_like, gains)
        value = gains[name] if index is None else gains[name][index]
        unit = jnp.ones(()) if index is None else jnp.zeros_like(gains[name]).at[index].set(1.0)
        direction[name] = unit
        h = 1e-5 * float(value)
        plus = cost_jit(jax.tree.map(lambda g, d: g + h * d, gains, direction))
        minus = cost_jit(jax.tree.map(lambda g, d: g - h * d, gains, direction))
        fd = float(plus - minus) / (2 * h)
        analytic = float(grad[name] if index is None else grad[name][index])
        assert abs(analytic - fd) <= 1e-4 * max(abs(fd), 1e-12), (name, index, analytic, fd)
        assert analytic != 0.0


def test_checkpointing_changes_memory_not_the_gradient(no_arm):
    """jax.checkpoint over chunks of steps, and around every step as well: same gradient.

    A multirotor without an arm (0 joints) keeps the three compiles short; the rollout's
    checkpointing does not depend on the model.
    """
    model, nominal = no_arm
    gains = default_gains("rise", model.n_joints)
    true = scale_params(nominal, 1.2)
    scenario = paper_scenario(2, model.n_joints)
    base = SimSettings(duration=0.12, record=False, control=ControlSettings(sign="smooth", sign_eps=0.05))

    def gradient(**changes):
        rollout = make_rollout(model, "rise", dataclasses.replace(base, **changes))
        return jax.jit(jax.grad(lambda g: rollout(true, nominal, g, scenario).metrics.tracking_cost))(gains)

    plain = gradient()
    for changes in ({"checkpoint_every": 50}, {"checkpoint_every": 50, "remat_step": True}):
        other = gradient(**changes)  # 120 steps: chunks of 50, the last padded with no-op steps
        for name in gains:
            np.testing.assert_allclose(other[name], plain[name], rtol=1e-10, atol=1e-15, err_msg=f"{changes} {name}")
    assert any(float(np.max(np.abs(v))) > 0 for v in plain.values())


@pytest.mark.parametrize("controller", ["rise", "asmc"])
def test_float32_rollout_keeps_its_dtype(paper, controller):
    """A float32 rollout stays float32 even with x64 enabled (the filter constants are f64)."""
    model, nominal = paper
    f32 = nominal.astype(jnp.float32)
    gains = {k: v.astype(jnp.float32) for k, v in default_gains(controller).items()}
    scenario = jax.tree.map(lambda x: x.astype(jnp.float32), paper_scenario(2))
    result = jax.jit(make_rollout(model, controller, SimSettings(duration=0.05)))(f32, f32, gains, scenario)
    assert int(result.metrics.status) == OK
    assert result.trajectory.q.dtype == jnp.float32
    assert result.metrics.rms_position_error.dtype == jnp.float32
