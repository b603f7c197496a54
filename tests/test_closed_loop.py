"""Closed loop: tracking, robustness runs, failure reporting, gradients."""

from importlib import resources

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax.controllers import ControlSettings, attitude_from_virtual_input, make_controller
from rise_jax.controllers.gains import default_gains, load_gains
from rise_jax.scenarios.references import paper_scenario, sinusoids
from rise_jax.loop.rollout import OK, STATUS_NAMES, SimSettings, initial_state, make_rollout
from rise_jax.batch.uncertainty import scale_params
from rollout_helpers import recorded_errors, rms, row_stepper


@pytest.fixture(scope="module")
def paper():
    return rise_jax.paper_model()


@pytest.fixture(scope="module")
def full_run(paper):
    """``full_run(controller, scale, gains, scenario)``: the 15-s recorded rollout (default
    settings) of the paper's plant with masses and inertias ``scale`` x nominal, jitted once
    per controller and shared by the module's full-length tests.

    It is the program experiments/paper_figures.py compiles for the paper's figures (same
    settings, same argument types), so test_paper_figures.py finds it in the persistent
    compilation cache; the tests here read its metrics, a scenario per call.
    """
    model, nominal = paper
    # Strongly typed float64 arrays (paper_model()'s are weakly typed), as paper_figures
    # passes them: a weak type is another program.
    nominal = nominal.astype("float64")
    compiled = {}

    def run(controller, scale, gains, scenario):
        if controller not in compiled:
            compiled[controller] = jax.jit(make_rollout(model, controller, SimSettings()))
        true = nominal if scale == 1.0 else scale_params(nominal, scale)
        return compiled[controller](true, nominal, gains, scenario)

    return run


@pytest.fixture(scope="module")
def short_run(paper):
    """The jitted 50-ms recorded RISE rollout (dt = 1 ms), shared by the tests that use it."""
    model, _ = paper
    return jax.jit(make_rollout(model, "rise", SimSettings(duration=0.05, dt=1e-3)))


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

    # One jitted program: run op by op, these few lines compile ~190 small programs (8 s).
    @jax.jit
    def start(true, scenario):
        q, qd = initial_state(model, true, scenario)
        com = rise_jax.system_com(model, true, q)
        _, com_dot = jax.jvp(lambda x: rise_jax.system_com(model, true, x), (q,), (qd,))
        return q, com, com_dot, scenario.reference.derivatives(0.0, order=1)

    q, com, com_dot, (ref, ref_dot) = start(true, scenario)
    np.testing.assert_allclose(com, ref[:3], atol=1e-12)
    np.testing.assert_allclose(com_dot, ref_dot[:3], atol=1e-12)
    np.testing.assert_allclose(q[6:], ref[4:], atol=1e-12)


def test_nominal_rise_tracks_both_scenarios_below_1mm(full_run):
    """No uncertainty, no disturbance: final-5-s RMS CoM error < 1 mm on every axis."""
    for number in (1, 2):
        metrics = full_run("rise", 1.0, default_gains("rise"), paper_scenario(number, disturbance=False)).metrics
        assert int(metrics.status) == OK, number
        final = np.asarray(metrics.final_rms_position_error)
        assert np.all(final < 1e-3), (number, final)


def _first_window_rms(traj, window=5.0):
    t = np.asarray(traj.t)
    first = t < window
    e_z = np.asarray(traj.com)[first, 2] - np.asarray(traj.com_desired)[first, 2]
    e_att = np.asarray(traj.q)[first, 3:6] - np.asarray(traj.q_f_desired)[first, 1:4]
    e_joint = np.asarray(traj.q)[first, 6:] - np.asarray(traj.q_f_desired)[first, 4:]
    rms = lambda e: np.sqrt(np.mean(e**2, axis=0))  # noqa: E731
    return rms(e_z), rms(e_att), rms(e_joint)


@pytest.mark.parametrize("controller", ["rise", "dob", "asmc"])
def test_paper_uncertainty_and_disturbance_every_rollout_ok(full_run, controller):
    """30 % uncertainty + disturbance, shipped gains: status ok and T > 0 in both scenarios."""
    for number in (1, 2):
        metrics = full_run(controller, 1.3, default_gains(controller), paper_scenario(number)).metrics
        assert int(metrics.status) == OK, number
        assert float(metrics.min_thrust) > 0, number
        assert np.all(np.isfinite(np.asarray(metrics.final_rms_position_error))), number


def test_rise_converges_on_z_attitude_and_joints(paper, full_run):
    """With the hand-tuned RISE gains (README: Table I does not converge on the joints).

    "Converges": the final-5-s RMS is below half the first-5-s RMS, or -- on channels whose
    error never grew (yaw starts on its reference) -- below the 30 urad chattering floor
    that the exact sign leaves.
    """
    model, _ = paper
    path = resources.files("rise_jax.data") / "gains" / "rise_hand_tuned.json"
    _, gains = load_gains(path, model.n_joints, controller="rise")
    result = full_run("rise", 1.3, gains, paper_scenario(2))
    m = result.metrics
    assert int(m.status) == OK
    first_z, first_att, first_joint = _first_window_rms(result.trajectory)
    assert float(m.final_rms_position_error[2]) < 0.2 * first_z
    floor = 3e-5
    final_att, final_joint = np.asarray(m.final_rms_attitude_error), np.asarray(m.final_rms_joint_error)
    assert np.all((final_att < 0.5 * first_att) | (final_att < floor)), (first_att, final_att)
    assert np.all((final_joint < 0.5 * first_joint) | (final_joint < floor)), (first_joint, final_joint)
    assert final_att[1] < 0.1 * first_att[1] and final_joint[0] < 0.1 * first_joint[0]


def test_divergent_rollout_reports_status_and_step(paper, short_run):
    """A reference that falls faster than gravity asks for T <= 0 (Assumption 2) mid-run.

    z_d = 0.05 sin(20 t): z_d'' = -20 sin(20 t) m/s^2 passes -g at t* = asin(g / 20) / 20 =
    25.6 ms. Nominal plant, no disturbance, the rollout starts on the reference, so the
    command is T ~ m_hat (g + z_d'') and turns non-positive at the first step after t*.
    Expected: status "nonpositive-thrust" at exactly that step (read off the recorded
    commands), a state frozen from there on, and metrics over the good steps only.
    """
    model, nominal = paper
    amplitude, omega, dt = 0.05, 20.0, 1e-3
    wild = sinusoids([[], [], [(amplitude, omega, 0.0)], []] + [[]] * model.n_joints)
    scenario = paper_scenario(2, disturbance=False)._replace(reference=wild)
    settings = SimSettings(duration=0.05, dt=dt)  # short_run's
    result = short_run(nominal, nominal, default_gains("rise"), scenario)
    m, traj = result.metrics, result.trajectory
    assert STATUS_NAMES[int(m.status)] == "nonpositive-thrust"
    step = int(m.failure_step)
    thrust = np.asarray(traj.u[:, 0])
    assert step == int(np.argmax(thrust <= 0)) and np.all(thrust[:step] > 0)
    t_star = np.arcsin(model.gravity / (amplitude * omega**2)) / omega
    assert abs(step - t_star / dt) <= 1.5, (step, t_star / dt)
    # Attitude and values were fine up to the failure: it is the thrust, not another check.
    q = np.asarray(traj.q)
    assert np.all(np.isfinite(q)) and np.all(np.abs(q[: step + 1, 3:5]) < 0.1)
    # Frozen at the last good state: every row from the failing step on is that state.
    np.testing.assert_array_equal(q[step:], np.broadcast_to(q[step], q[step:].shape))
    assert np.any(q[step] != q[step - 1])
    # Metrics cover the good steps 0 .. step-1 only.
    assert float(m.completed_fraction) == pytest.approx(step / settings.n_steps, rel=1e-12)
    e = recorded_errors(traj)[:step]
    np.testing.assert_allclose(m.rms_position_error, rms(e[:, :3]), rtol=1e-10, atol=1e-15)
    assert np.all(np.isfinite(np.asarray(m.rms_position_error)))


def test_control_period_zero_order_hold(paper, short_run):
    """control_every = 5: one control step per 5 ms, its input held over 5 RK4 steps of 1 ms.

    Checked against independent references: every recorded row maps to the next one by 5
    textbook RK4 steps of 1 ms with the row's input held, and the
    recorded inputs are those of a hand loop of the controller with a 5 ms period (its
    integrals advance by 5 ms per step). The result differs from the 1 ms loop.
    """
    model, nominal = paper
    gains = default_gains("rise")
    true = scale_params(nominal, 1.3)
    scen = paper_scenario(2)
    dt, every, duration = 1e-3, 5, 0.05
    slow = jax.jit(make_rollout(model, "rise", SimSettings(duration=duration, dt=dt, control_every=every)))
    traj = slow(true, nominal, gains, scen).trajectory
    steps = int(round(duration / (dt * every)))
    assert traj.q.shape[0] == steps
    np.testing.assert_allclose(traj.t, dt * every * np.arange(steps), rtol=0, atol=1e-15)

    rows = (traj.q[:-1], traj.qd[:-1], traj.u[:-1], traj.t[:-1])
    q_next, qd_next = row_stepper(model, true, scen.disturbance, dt, every)(*rows)
    np.testing.assert_allclose(q_next, traj.q[1:], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(qd_next, traj.qd[1:], rtol=1e-12, atol=1e-11)

    ctrl = make_controller("rise", model, ControlSettings(dt=dt * every))
    ctrl_step = jax.jit(ctrl.step)
    state = jax.jit(ctrl.init)(gains, nominal, traj.t[0], traj.q[0], traj.qd[0], scen.reference)
    for k in range(steps):
        u, state, _ = ctrl_step(gains, nominal, state, traj.t[k], traj.q[k], traj.qd[k], scen.reference)
        np.testing.assert_allclose(u, traj.u[k], rtol=1e-12, atol=1e-12, err_msg=f"step {k}")

    traj1 = short_run(true, nominal, gains, scen).trajectory  # the 1 ms loop over the same 50 ms
    np.testing.assert_allclose(traj1.t[::every], traj.t, atol=1e-15)
    gap = np.abs(np.asarray(traj1.q[::every]) - np.asarray(traj.q))
    assert 1e-9 < np.max(gap) < 1e-3, np.max(gap)
    assert np.max(np.abs(np.asarray(traj1.u[::every]) - np.asarray(traj.u))) > 1e-6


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
    # The differences evaluate the cost with the same compiled program as the gradient
    # (its value output): one compile of the rollout instead of two.
    cost_jit = lambda g: value_and_grad(g)[0]  # noqa: E731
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
    gains = default_gains("rise", model, nominal)
    true = scale_params(nominal, 1.2)
    scenario = paper_scenario(2, model.n_joints)
    base = SimSettings(duration=0.12, record=False, control=ControlSettings(sign="smooth", sign_eps=0.05))

    def gradient(**changes):
        rollout = make_rollout(model, "rise", base.replace(**changes))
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
