"""Actuator limits: the [limits] table of a model file, and SimSettings(saturate=True).

A rollout with ``saturate=True`` integrates the plant with the command clipped to
``model.input_lower`` / ``input_upper``; ``saturation_time`` counts the control periods
in which the command is outside the limits, whether or not it is clipped. The plant
side is checked against an independent RK4 step from every recorded row.
"""

from importlib import resources

import jax
import numpy as np
import pytest

import rise_jax
from rise_jax.controllers.gains import default_gains
from rise_jax.scenarios.references import paper_scenario
from rise_jax.loop.rollout import OK, SimSettings, make_rollout
from rollout_helpers import row_stepper

PAPER_TOML = (resources.files("rise_jax.data") / "paper_arm.toml").read_text()
HOVER = 9.81 * (2.4 + 0.41 + 0.16)  # N, nominal total mass of Table I times g


def _model_with_limits(tmp_path, limits: str, name="limited.toml"):
    path = tmp_path / name
    path.write_text(PAPER_TOML + "\n[limits]\n" + limits)
    return rise_jax.load_model(path)


# ------------------------------------------------------------------ parsing [limits]


def test_default_limits_of_a_file_without_the_table():
    """No [limits]: thrust 0 .. 2 x hover (nominal mass), body torques +-[4, 4, 1] N m,
    every joint +-5 N m (docs/model.md)."""
    model, _ = rise_jax.paper_model()
    np.testing.assert_allclose(model.input_upper, [2 * HOVER, 4.0, 4.0, 1.0, 5.0, 5.0], rtol=1e-12)
    np.testing.assert_allclose(model.input_lower, [0.0, -4.0, -4.0, -1.0, -5.0, -5.0], rtol=1e-12)


def test_limits_table_lists(tmp_path):
    model, _ = _model_with_limits(
        tmp_path, "thrust_min = 5.0\nthrust_max = 40.0\ntorque_max = [1.0, 2.0, 0.5]\njoint_torque_max = [0.3, 0.2]\n"
    )
    np.testing.assert_array_equal(model.input_lower, [5.0, -1.0, -2.0, -0.5, -0.3, -0.2])
    np.testing.assert_array_equal(model.input_upper, [40.0, 1.0, 2.0, 0.5, 0.3, 0.2])


def test_limits_table_scalars_and_partial(tmp_path):
    """A scalar torque_max / joint_torque_max applies to every channel; a missing entry keeps its default."""
    model, _ = _model_with_limits(tmp_path, "torque_max = 2.5\njoint_torque_max = 0.7\n")
    np.testing.assert_allclose(model.input_upper, [2 * HOVER, 2.5, 2.5, 2.5, 0.7, 0.7], rtol=1e-12)
    np.testing.assert_allclose(model.input_lower, [0.0, -2.5, -2.5, -2.5, -0.7, -0.7], rtol=1e-12)
    model, _ = _model_with_limits(tmp_path, "thrust_max = 33.0\n", name="thrust_only.toml")
    np.testing.assert_allclose(model.input_upper, [33.0, 4.0, 4.0, 1.0, 5.0, 5.0], rtol=1e-12)


@pytest.mark.parametrize(
    "limits, field",
    [
        ("thrust_min = 10.0\nthrust_max = 10.0\n", "thrust_max"),
        ("thrust_min = -1.0\n", "thrust_max"),
        ("torque_max = [1.0, 0.0, 1.0]\n", "torque_max"),
        ("joint_torque_max = -2.0\n", "joint_torque_max"),
        ("joint_torque_max = [1.0, 1.0, 1.0]\n", "joint_torque_max"),
        ("thrust_maximum = 40.0\n", "thrust_maximum"),
        ("thrust_max = nan\n", "thrust_max"),
    ],
)
def test_bad_limits_name_the_field(tmp_path, limits, field):
    with pytest.raises(ValueError, match=rf"limited\.toml: limits: field '{field}'"):
        _model_with_limits(tmp_path, limits)


# ------------------------------------------------------------------ saturate=True

TIGHT = "thrust_max = {thrust}\ntorque_max = [0.02, 0.02, 0.05]\njoint_torque_max = 0.05\n".format(thrust=0.9 * HOVER)
SETTINGS = SimSettings(duration=0.06, dt=1e-3)


@pytest.fixture(scope="module")
def tight(tmp_path_factory):
    """The paper arm with limits it cannot hover within (thrust <= 0.9 x hover), both ways."""
    model, nominal = _model_with_limits(tmp_path_factory.mktemp("limits"), TIGHT)
    gains, scenario = default_gains("rise"), paper_scenario(2)
    out = {}
    for saturate in (True, False):
        settings = SimSettings(duration=SETTINGS.duration, dt=SETTINGS.dt, saturate=saturate)
        result = jax.jit(make_rollout(model, "rise", settings))(nominal, nominal, gains, scenario)
        out[saturate] = jax.tree.map(np.asarray, result)
    return model, nominal, scenario, out


@pytest.fixture(scope="module")
def stepper(tight):
    """The independent RK4 reference of one plant step from a recorded row (jitted once for both tests)."""
    model, nominal, scenario, _ = tight
    return row_stepper(model, nominal, scenario.disturbance, SETTINGS.dt, 1)


def test_saturated_plant_integrates_the_clipped_input(tight, stepper):
    model, _, _, out = tight
    m, traj = out[True]
    assert int(m.status) == OK
    lower, upper = model.input_lower, model.input_upper
    clipped = np.clip(traj.u, lower, upper)  # the recorded row, clipped as the plant sees it
    assert np.all(m.saturation_time[[0, 1, 2]] > 0)  # thrust and body torques are limited
    rows = lambda u: (traj.q[:-1], traj.qd[:-1], u[:-1], traj.t[:-1])  # noqa: E731
    q_next, _ = stepper(*rows(clipped))
    np.testing.assert_allclose(q_next, traj.q[1:], rtol=1e-12, atol=1e-12)
    q_raw, _ = stepper(*rows(traj.u))
    assert np.max(np.abs(np.asarray(q_raw) - traj.q[1:])) > 1e-8
    # Thrust capped at 0.9 x hover: the vehicle sinks (the CoM z error grows negative).
    assert np.all(clipped[:, 0] <= 0.9 * HOVER) and traj.com[-1, 2] - traj.com_desired[-1, 2] < -1e-4


def test_unsaturated_plant_integrates_the_command(tight, stepper):
    model, _, _, out = tight
    m, traj = out[False]
    outside = (traj.u < model.input_lower) | (traj.u > model.input_upper)
    assert outside.any()
    q_next, _ = stepper(traj.q[:-1], traj.qd[:-1], traj.u[:-1], traj.t[:-1])
    np.testing.assert_allclose(q_next, traj.q[1:], rtol=1e-12, atol=1e-12)
    assert not np.allclose(out[True].trajectory.q, traj.q, rtol=0, atol=1e-6)


@pytest.mark.parametrize("saturate", [True, False])
def test_saturation_time_counts_the_command_outside_the_limits(tight, saturate):
    model, _, _, out = tight
    m, traj = out[saturate]
    outside = (traj.u < model.input_lower) | (traj.u > model.input_upper)
    np.testing.assert_allclose(m.saturation_time, SETTINGS.control_period * outside.sum(axis=0), rtol=1e-12)
    assert m.saturation_time[0] > 0.5 * SETTINGS.duration  # the thrust command is above 0.9 x hover
    np.testing.assert_allclose(m.peak_abs_input, np.max(np.abs(traj.u), axis=0), rtol=1e-12)
