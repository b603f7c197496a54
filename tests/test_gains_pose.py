"""Effective inertias over the scenario's joint range (rise_jax.controllers.gains.joint_range_rule) on a
yaw-first arm, against the zero-pose rule.

The arm (tests/data/yaw_first_arm3.toml) hangs straight down on its shoulder-yaw axis at
q = 0, so joint 1's inertia there is the links' own z inertias (1.4e-4 kg m^2); scenario 2
pitches joint 2 by up to pi/4 and swings the links out. Checked: (a) the range rule's
joint-1 inertia is far above q = 0's, (b) its gains keep the control-rate factor
(rise_jax.analysis.control_rate) within its limit, (c) how the two rules' gains track under
per-body uncertainty draws.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from cli_helpers import run_cli
from conftest import DATA

import rise_jax.cli.main as cli_main
from rise_jax.analysis.control_rate import CONTROL_RATE_LIMIT, coordinate_names, make_rate_factors
from rise_jax.batch.montecarlo import make_batch_rollout, run_montecarlo
from rise_jax.batch.uncertainty import UncertaintySpec, sample_draws
from rise_jax.cli import gains as gains_command
from rise_jax.controllers.gains import (
    INERTIA_STATISTICS,
    channel_inertia,
    default_gains,
    joint_range_poses,
    joint_range_rule,
    pose_rule,
    zero_pose_rule,
)
from rise_jax.loop.rollout import OK, SimSettings
from rise_jax.robot.model import load_model, paper_model
from rise_jax.scenarios.references import Scenario, paper_scenario
from rise_jax.scenarios.scenario_file import load_scenario

ARM = DATA / "yaw_first_arm3.toml"
SPEC = UncertaintySpec("uniform", 0.3)  # every mass and second moment of every body: U(-30 %, +30 %)
JOINT1 = 4  # index of joint 1 in the f channels (z, roll, pitch, yaw, joint1..)


@pytest.fixture(scope="module")
def arm():
    model, nominal = load_model(ARM)
    scenario = paper_scenario(2, model.n_joints)
    rule = joint_range_rule(scenario.reference, model.n_joints, 15.0, name="scenario 2")
    zero = default_gains("rise", model, nominal)
    ranged = default_gains("rise", model, nominal, rule=rule)
    return model, nominal, scenario, rule, zero, ranged


def test_shoulder_yaw_inertia_over_the_range_is_far_above_zero_pose(arm):
    model, nominal, _, rule, zero, ranged = arm
    at_zero = channel_inertia(model, nominal)["f"]
    over_range = channel_inertia(model, nominal, rule.poses, rule.statistic)["f"]
    assert rule.poses.shape == (200, 3) and rule.description == "median over scenario 2's joint range (200 poses)"
    assert at_zero[JOINT1] == pytest.approx(1.4e-4, rel=1e-9)  # the three links' z inertias
    assert over_range[JOINT1] > 40 * at_zero[JOINT1]  # 7.31e-3 kg m^2: 52x
    # The force-level gains follow the inertia; the bandwidth gains do not move.
    for name in ("K_f", "Lambda_f3"):
        ratio = np.asarray(ranged[name])[JOINT1] / np.asarray(zero[name])[JOINT1]
        assert ratio == pytest.approx(over_range[JOINT1] / at_zero[JOINT1] * 0.0325122 / 0.0317368, rel=1e-4)
    for name in ("K_fp", "K_fd", "Lambda_f1", "Lambda_f2"):
        np.testing.assert_array_equal(np.asarray(ranged[name]), np.asarray(zero[name]))
    # Joints 2 and 3 pitch about y: no pose of scenario 2 changes their own inertia.
    np.testing.assert_allclose(over_range[5:], at_zero[5:], rtol=1e-12)
    # The statistics are ordered, and `min` is the pose where the links hang straight down.
    values = [channel_inertia(model, nominal, rule.poses, s)["f"][JOINT1] for s in ("min", "median", "max")]
    assert values[0] == pytest.approx(at_zero[JOINT1], rel=1e-9) and values[0] < values[1] < values[2]


def test_the_paper_arm_gets_the_shipped_gains_under_every_rule():
    model, nominal = paper_model()
    shipped = default_gains("rise")
    reference = paper_scenario(2).reference
    rules = [zero_pose_rule(2), pose_rule([0.0, 0.0])]
    rules += [joint_range_rule(reference, 2, 15.0, s) for s in INERTIA_STATISTICS]
    for rule in rules:
        for name, value in default_gains("rise", model, nominal, rule=rule).items():
            np.testing.assert_array_equal(np.asarray(value), np.asarray(shipped[name]), err_msg=rule.description)


def test_a_reference_that_holds_still_is_one_pose(tmp_path):
    path = tmp_path / "still.toml"
    path.write_text("[reference.joint1]\noffset = 0.5\n\n[reference.joint2]\noffset = -0.2\n")
    scenario, _ = load_scenario(path, 3)
    poses = joint_range_poses(scenario.reference, 3, 15.0)
    np.testing.assert_allclose(poses, [[0.5, -0.2, 0.0]])
    rule = joint_range_rule(scenario.reference, 3, 15.0, "max", name="scenario still.toml")
    assert rule.description == "scenario still.toml's joint reference holds one pose, q = [0.5, -0.2, 0] rad"


def _append_lane(batch, one):
    """``one`` (unbatched) as the last lane of ``batch`` (leading axis B), in the batch's dtypes."""
    return jax.tree.map(lambda many, x: jnp.concatenate([many, jnp.asarray(x, many.dtype)[None]]), batch, one)


def test_range_rule_keeps_the_control_rate_condition(arm):
    """c_j = h x velocity gain / true inertia at t = 0, where scenario 2 starts with the links
    hanging straight down: joint 1 at its lightest, the worst pose of the range for the
    range rule's larger K_f. Nominal plant and 8 uncertainty draws."""
    model, nominal, scenario, _, zero, ranged = arm
    settings = SimSettings(duration=1.0, record=False)
    draws = sample_draws(jax.random.PRNGKey(0), nominal, scenario.disturbance, SPEC, np.arange(8))
    # The nominal plant (with the scenario's own disturbance) is the batch's 9th lane: one
    # compiled program for the draws and the nominal, for both rules' gains.
    plants = _append_lane(draws.params, nominal)
    axes = (0, None, None, Scenario(reference=None, disturbance=0))
    rate = jax.jit(jax.vmap(make_rate_factors(model, "rise", settings), in_axes=axes))
    batched = scenario._replace(disturbance=_append_lane(draws.disturbance, scenario.disturbance))
    names = coordinate_names(model.n_joints)
    worst = {}
    for label, gains in (("zero", zero), ("range", ranged)):
        factors = np.asarray(rate(plants, nominal, gains, batched))
        assert factors.shape == (9, 6 + model.n_joints)
        worst[label] = factors.max(axis=0)  # the 8 draws' and the nominal's (row 8)
        assert np.all(worst[label] <= CONTROL_RATE_LIMIT), dict(zip(names, worst[label].round(3)))
    j1 = names.index("joint1")
    # The range rule raises joint 1's factor (its K_f is 53x q = 0's), and keeps it below the limit.
    assert worst["zero"][j1] < worst["range"][j1] < 0.8 * CONTROL_RATE_LIMIT


def _joint_errors(model, nominal, scenario, gains_by_rule, n_draws, duration):
    """Mean over draws of the per-draw RMS joint error norm (rad), per rule; same draws."""
    settings = SimSettings(duration=duration, record=False)
    runner = make_batch_rollout(model, "rise", settings)
    out = {}
    for label, gains in gains_by_rule.items():
        result = run_montecarlo(model, "rise", nominal, gains, scenario, SPEC, jax.random.PRNGKey(0), n_draws,
                                settings, chunk=n_draws, batch_rollout=runner)  # fmt: skip
        assert np.all(result.metrics.status == OK), label
        out[label] = float(np.mean(np.linalg.norm(np.asarray(result.metrics.rms_joint_error), axis=1)))
    return out


def test_range_rule_tracks_no_worse_than_zero_pose(arm):
    """Scenario 2, 2 draws, 1 s: the range rule's RMS joint error is below the zero-pose
    rule's. Not by 3x: test_range_rule_tracks_3x_better_than_zero_pose measures 1.12x."""
    model, nominal, scenario, _, zero, ranged = arm
    errors = _joint_errors(model, nominal, scenario, {"zero": zero, "range": ranged}, n_draws=2, duration=1.0)
    assert errors["range"] < errors["zero"], errors


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="measured: the range rule's RMS joint error is 1.12x below q = 0's "
                   "(0.0160 vs 0.0179 rad, 15 s, 8 draws), not 3x: joint 1's start transient (set by the nominal "
                   "inverse dynamics) and the unscaled rho_f dominate it")  # fmt: skip
def test_range_rule_tracks_3x_better_than_zero_pose(arm):
    model, nominal, scenario, _, zero, ranged = arm
    errors = _joint_errors(model, nominal, scenario, {"zero": zero, "range": ranged}, n_draws=8, duration=15.0)
    print(f"RMS joint error, mean over 8 draws: {errors}; ratio {errors['zero'] / errors['range']:.3f}")
    assert errors["zero"] >= 3 * errors["range"], errors


# --- the command ----------------------------------------------------------------------------


@pytest.fixture
def gains_main(monkeypatch):
    """`rise-jax` with the gains command alone (no other command's import in the way)."""
    monkeypatch.setattr(cli_main, "commands", lambda: [gains_command.COMMAND])
    return cli_main.main


def test_command_prints_the_rule_and_the_inertias(tmp_path, capsys, gains_main, arm):
    _, _, _, _, zero, ranged = arm
    out = tmp_path / "g.json"
    code, stdout, _ = run_cli(gains_main, ["gains", "--model", str(ARM), "--out", str(out)], capsys)
    assert code == 0
    assert "effective inertias: median over scenario 2's joint range (200 poses)" in stdout
    assert "  joint1: 0.00731486 kg m^2" in stdout and "  x: 3.06 kg" in stdout
    assert json.loads(out.read_text())["K_f"] == [float(v) for v in ranged["K_f"]]
    code, stdout, _ = run_cli(gains_main, ["gains", "--model", str(ARM), "--out", str(out), "--force",
                                           "--pose", "0,0,0"], capsys)  # fmt: skip
    assert (
        code == 0 and "effective inertias: the pose q = [0, 0, 0] rad" in stdout and "joint1: 0.00014 kg m^2" in stdout
    )
    np.testing.assert_allclose(json.loads(out.read_text())["K_f"], np.asarray(zero["K_f"]), rtol=1e-12)


@pytest.mark.parametrize(
    "pose, message",
    [
        ("0,0", "--pose 0,0: 2 angle(s) for a 3-joint arm; give 3 joint angle(s) in rad, comma-separated"),
        ("0,x,0", "--pose 0,x,0: 'x' is not a number"),
        ("0,nan,0", "--pose 0,nan,0: nan is not finite"),
        ("0,0,inf", "--pose 0,0,inf: inf is not finite"),
    ],
)
def test_command_refuses_a_bad_pose(tmp_path, capsys, gains_main, pose, message):
    out = tmp_path / "g.json"
    code, _, err = run_cli(gains_main, ["gains", "--model", str(ARM), "--out", str(out), "--pose", pose], capsys)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1 and not out.exists()
    assert "e.g. --pose 0,0,0" in err
