"""End-effector references by inverse kinematics (rise_jax.scenarios.inverse_kinematics).

A 3-joint arm (a yaw joint above the paper's two pitch joints, tool 0.13 m past the last
joint) under a CoM reference that mixes sinusoids (x, y, yaw) and a spline through
waypoints (z): the solved joints put the tool on the reference to 1e-9 m at and between
grid times; the reference's derivatives agree with central finite differences of
independent IK solves; an unreachable point names the first time it fails; a 2-joint arm
(an over-determined task) round-trips; a short closed loop tracks an IK reference.
"""

import math
from importlib import resources

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rise_jax.controllers.gains import default_gains
from rise_jax.files.textfiles import read_toml
from rise_jax.loop.rollout import OK, SimSettings, _tool_points, make_rollout
from rise_jax.robot.model import PAPER_MODEL_FILE, parse_model
from rise_jax.scenarios.inverse_kinematics import (
    HERMITE_ORDER,
    end_effector_reference,
    end_effector_scenario,
    hover_tool_position,
    ik_grid,
    solve_ik,
)
from rise_jax.scenarios.references import Reference, Scenario, sinusoids
from rise_jax.scenarios.scenario_file import load_scenario
from rise_jax.scenarios.splines import interpolating_spline

W = math.pi / 5.0
COS = math.pi / 2.0
T_END = 0.4
STEP = 0.02
THETA0 = np.array([0.0, 0.6, 0.8])


def _arm3():
    doc = {
        "base": {"mass": 2.4, "inertia": [0.025, 0.025, 0.05]},
        "joints": [
            {"origin_xyz": [0, 0, -0.08], "axis": [0, 0, 1], "mass": 0.2, "com": [0, 0, -0.02], "inertia": [1e-4] * 3},
            {
                "origin_xyz": [0, 0, -0.03],
                "origin_rpy": [0, math.pi / 2, 0],
                "axis": [0, 1, 0],
                "mass": 0.41,
                "com": [0.125, 0, 0],
                "inertia": [0.005, 0.01, 0.01],
            },
            {
                "origin_xyz": [0.25, 0, 0],
                "axis": [0, 1, 0],
                "mass": 0.16,
                "com": [0.065, 0, 0],
                "inertia": [1e-4, 2.3e-4, 2.3e-4],
            },
        ],
        "tool": {"link": 3, "offset": [0.13, 0.0, 0.0]},
    }
    return parse_model(doc, "arm3")


def _com_reference(n_joints):
    """x, y: a circle of 0.3 m; z: a spline through waypoints; yaw: 0.5 sin; joints 0."""
    waves = sinusoids([[(0.3, W, COS)], [(0.3, W, 0.0)], [], [(0.5, W, 0.0)]] + [[]] * n_joints)
    samples = [None, None, ([-1.0, 0.1, 0.25, 1.0], [0.0, 0.02, 0.05, 0.05]), None] + [None] * n_joints
    return Reference(sinusoids=waves, spline=interpolating_spline(samples))


def _tool_reference(model, nominal, offset=(0.0, 0.0, 0.0), amplitude=0.05):
    """p_ee: the tool at THETA0 over the CoM at the origin, plus a small 3-D wobble."""
    p0 = np.asarray(hover_tool_position(model, nominal, jnp.asarray(THETA0), jnp.zeros(3), 0.0))
    terms = [[(0.3, W, COS), (amplitude, 2 * W, 0.0)], [(0.3, W, 0.0), (amplitude, W, 0.0)], [(amplitude, 2 * W, 0.0)]]
    return sinusoids(terms, offsets=p0 + np.asarray(offset))


@pytest.fixture(scope="module")
def arm3():
    model, nominal = _arm3()
    reference = _com_reference(3)
    tool = _tool_reference(model, nominal)
    joint_ref, solution = end_effector_reference(model, nominal, tool, reference, T_END, step=STEP, theta0=THETA0)
    return model, nominal, reference, tool, joint_ref, solution


def _fk(model, nominal, reference, theta, t):
    ref = reference(t)
    return hover_tool_position(model, nominal, theta, ref[:3], ref[3])


def test_hover_pose_is_the_rollouts_tool_on_the_reference(arm3):
    """The IK pose is the rollout metric's reference pose with roll_d = pitch_d = 0."""
    model, nominal = arm3[0], arm3[1]
    theta, com, yaw = jnp.array([0.2, 0.5, -0.4]), jnp.array([0.3, -0.1, 1.2]), 0.7
    q_f_desired = jnp.concatenate([com[2:], jnp.array([0.0, 0.0, yaw]), theta])
    _, expected = _tool_points(model, nominal, nominal, jnp.zeros(9), com, q_f_desired)
    np.testing.assert_allclose(hover_tool_position(model, nominal, theta, com, yaw), expected, rtol=0, atol=1e-15)


def test_round_trip_at_and_between_grid_times(arm3):
    model, nominal, reference, tool, joint_ref, solution = arm3
    assert solution.residual.max() <= 1e-12
    # Every spline breakpoint of the inputs inside the horizon is a grid time.
    assert np.all(np.isin([0.1, 0.25], solution.t))
    fk = jax.jit(jax.vmap(lambda t: _fk(model, nominal, reference, joint_ref(t)[4:], t) - tool(t)))
    between = np.linspace(0.0, T_END, 401)
    error = np.linalg.norm(np.asarray(fk(jnp.asarray(between))), axis=1)
    assert error.max() <= 1e-9, error.max()
    # x, y, yaw as given; z (a spline) re-expressed on the grid without change, up to
    # rounding (1e-13 of the value, divided by h^j in the j-th derivative, h the shortest interval).
    inside = jnp.asarray(between[:-1])  # from T_END on, the joint reference holds
    mine = jax.vmap(lambda t: jnp.stack(joint_ref.derivatives(t, 3))[:, :4])(inside)
    given = jax.vmap(lambda t: jnp.stack(reference.derivatives(t, 3))[:, :4])(inside)
    shortest = np.min(np.diff(solution.t))
    for order in range(4):
        np.testing.assert_allclose(mine[:, order], given[:, order], rtol=0, atol=1e-13 / shortest**order)


def test_derivatives_match_finite_differences_of_ik(arm3):
    """Orders 1..3 of the joint reference, between grid times, against 5-point central
    differences of independent IK solves at t + j delta (truncation delta^4 in orders 1
    and 2, delta^2 in order 3: about 5e-10, 5e-9 rad/s^j and 1e-4 of |theta'''| ~ 47 rad/s^3)."""
    model, nominal, reference, tool, joint_ref, _ = arm3
    centres, delta = np.array([0.033, 0.151, 0.287]), 1e-3
    offsets = np.arange(-2, 3) * delta
    times = (centres[:, None] + offsets[None, :]).ravel()
    theta = solve_ik(model, nominal, tool, reference, times, THETA0).theta.reshape(len(centres), 5, 3)
    fm2, fm1, f0, f1, f2 = (theta[:, j] for j in range(5))
    fd = [
        (fm2 - 8 * fm1 + 8 * f1 - f2) / (12 * delta),
        (-fm2 + 16 * fm1 - 30 * f0 + 16 * f1 - f2) / (12 * delta**2),
        (-fm2 + 2 * fm1 - 2 * f1 + f2) / (2 * delta**3),
    ]
    exact = np.stack([np.stack(joint_ref.derivatives(t, 3))[:, 4:] for t in centres], axis=1)  # (4, C, 3)
    np.testing.assert_allclose(exact[0], f0, rtol=0, atol=1e-12)  # the spline between grid times
    for order, (tol, value) in enumerate(zip([2e-9, 2e-8, 2e-4], fd), start=1):
        scale = np.max(np.abs(exact[order]))
        assert np.max(np.abs(exact[order] - value)) <= tol * max(scale, 1.0), (order, exact[order], value)
    assert HERMITE_ORDER == 3


def test_unreachable_point_names_the_first_failing_time(arm3):
    model, nominal, reference = arm3[0], arm3[1], arm3[2]
    far = _tool_reference(model, nominal, amplitude=2.0)  # leaves the reach within 0.4 s
    times = ik_grid(0.0, T_END, STEP, far, reference)
    with pytest.raises(ValueError, match=r"out of reach at t = ([0-9.]+) s") as info:
        solve_ik(model, nominal, far, reference, times, THETA0)
    named = float(info.value.args[0].split("t = ")[1].split(" s")[0])
    k = int(np.argmin(np.abs(times - named)))
    assert 0 < k and abs(times[k] - named) < 1e-5 and "m from p_ee" in str(info.value)
    # The times before it are within reach.
    before = solve_ik(model, nominal, far, reference, times[:k], THETA0)
    assert before.residual.max() <= 1e-9


def test_two_joint_arm_least_squares_round_trip():
    """2 joints, 3 equations (over-determined): the paper arm with its tool 0.13 m past the
    elbow. With yaw 0 the tool stays in the x-z plane of the CoM, where a path is reachable."""
    with resources.as_file(resources.files("rise_jax.data") / PAPER_MODEL_FILE) as path:
        doc = read_toml(path, "model")
    model, nominal = parse_model({**doc, "tool": {"link": 2, "offset": [0.13, 0.0, 0.0]}}, "paper_tip")
    com = sinusoids([[(0.3, W, COS)], [], [(0.1, W, 0.0)], []])
    theta0 = np.array([0.3, 1.2])
    p0 = np.asarray(hover_tool_position(model, nominal, jnp.asarray(theta0), jnp.zeros(3), 0.0))
    tool = sinusoids([[(0.3, W, COS), (0.03, 2 * W, 0.0)], [], [(0.1, W, 0.0), (0.03, W, 0.0)]], offsets=p0)
    joint_ref, solution = end_effector_reference(model, nominal, tool, com, T_END, step=STEP, theta0=theta0)
    assert solution.residual.max() <= 1e-12
    fk = jax.jit(jax.vmap(lambda t: _fk(model, nominal, com, joint_ref(t)[4:], t) - tool(t)))
    error = np.linalg.norm(np.asarray(fk(jnp.linspace(0.0, T_END, 401))), axis=1)
    assert error.max() <= 1e-9, error.max()
    # Out of the plane (the same path plus a y wobble): no exact solution, the least-squares
    # point is reported. The same term table as the in-plane path runs its compiled solve.
    off_plane = sinusoids(
        [[(0.3, W, COS), (0.03, 2 * W, 0.0)], [(0.01, W, 0.0)], [(0.1, W, 0.0), (0.03, W, 0.0)]], offsets=p0
    )
    with pytest.raises(ValueError, match=r"out of reach at t = 0\.02 s"):
        solve_ik(model, nominal, off_plane, com, solution.t, theta0)


def test_closed_loop_tracks_an_ik_reference(arm3):
    """A 0.2 s RISE rollout of the 3-joint arm, from rest on an IK reference (CoM hovering,
    the tool on a small 3-D path: a smooth spline through four points of a slow wobble),
    follows the tool to well under a millimetre."""
    model, nominal = arm3[0], arm3[1]
    p0 = np.asarray(hover_tool_position(model, nominal, jnp.asarray(THETA0), jnp.zeros(3), 0.0))
    duration = 0.2
    # A 4-waypoint spline tool path over a plain Sinusoids CoM reference: the input
    # structure of test_scenario_file_end_effector_waypoints, so both run one compiled solve.
    t = np.linspace(0.0, duration, 4)
    wobble = np.stack([0.02 * np.sin(W * t), 0.02 * np.cos(W * t) - 0.02, 0.01 * np.sin(2 * W * t)])
    tool = interpolating_spline([(t, p0[c] + wobble[c]) for c in range(3)])
    base = Scenario(reference=sinusoids([[]] * 7), disturbance=sinusoids([[]] * 9))
    scenario, solution = end_effector_scenario(model, nominal, tool, base, duration, theta0=THETA0)
    assert solution.residual.max() <= 1e-9
    run = jax.jit(make_rollout(model, "rise", SimSettings(duration=duration, record=False, final_window=0.1)))
    metrics = run(nominal, nominal, default_gains("rise", model, nominal), scenario).metrics
    assert int(metrics.status) == OK
    assert float(jnp.linalg.norm(metrics.rms_ee_error)) < 1e-3, metrics.rms_ee_error


def test_scenario_file_end_effector_waypoints(arm3, tmp_path):
    """[end_effector] waypoints plus CoM channels: the joints come from IK, the tool passes
    through every waypoint; without the arm, or with a joint channel too, a clear error."""
    model, nominal = arm3[0], arm3[1]
    p0 = np.asarray(hover_tool_position(model, nominal, jnp.asarray(THETA0), jnp.zeros(3), 0.0))
    t = [0.0, 0.2, 0.4, 0.6]
    path = p0[:, None] + np.array([[0.0, 0.01, 0.03, 0.03], [0.0, 0.0, -0.02, -0.02], [0.0, 0.01, 0.01, 0.01]])
    x, y, z = (", ".join(f"{v:.17g}" for v in row) for row in path)
    text = f"""duration = 0.5

[reference.x]
terms = [ {{ amplitude = 0.02, omega = 1.0 }} ]

[end_effector]
waypoints = {{ t = [0.0, 0.2, 0.4, 0.6], x = [{x}], y = [{y}], z = [{z}] }}
theta0 = [0.0, 0.6, 0.8]
"""
    file = tmp_path / "ee.toml"
    file.write_text(text)
    scenario, duration = load_scenario(file, 3, model=model, nominal=nominal)
    assert duration == 0.5 and isinstance(scenario.reference, Reference)
    for k, tk in enumerate(t[:3]):
        tool = _fk(model, nominal, scenario.reference, scenario.reference(tk)[4:], tk)
        np.testing.assert_allclose(tool, path[:, k], rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match=r"end_effector.*need the arm"):
        load_scenario(file, 3)
    file.write_text(text + "\n[reference.joint2]\noffset = 0.1\n")
    with pytest.raises(ValueError, match=r"reference.joint2.*the joints come from \[end_effector\]"):
        load_scenario(file, 3, model=model, nominal=nominal)
