"""Gains for any arm: the documented rule (bandwidths copied, force-level gains scaled by the
channel's nominal effective inertia), exact for the paper arm, and runnable on 1-, 3- and
6-joint arms through `rise-jax gains` -> `rise-jax simulate`."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from cli_helpers import run_cli

import rise_jax

from rise_jax.cli.main import main
from rise_jax.physics.dynamics import mass_matrix
from rise_jax.controllers.gains import GAIN_SPECS, INPUT_LEVEL_GAINS, GainsError, default_gains, load_gains
from rise_jax.robot.model import load_model, paper_model


def arm_toml(n: int) -> str:
    """A chain of n small links hanging below the base, axes alternating y, z, x."""
    axes = ["[0.0, 1.0, 0.0]", "[0.0, 0.0, 1.0]", "[1.0, 0.0, 0.0]"]
    text = "gravity = 9.81\n\n[base]\nmass = 3.0\ninertia = [0.04, 0.04, 0.07]\n"
    for j in range(n):
        origin = "[0.0, 0.0, -0.08]" if j == 0 else "[0.15, 0.0, 0.0]"
        mass = 0.3 / (j + 1)
        text += (f"\n[[joints]]\norigin_xyz = {origin}\naxis = {axes[j % 3]}\nmass = {mass}\n"
                 f"com = [0.07, 0.0, 0.0]\ninertia = [{mass * 1e-3}, {mass * 2e-3}, {mass * 2e-3}]\n")  # fmt: skip
    return text


@pytest.mark.parametrize("controller", sorted(GAIN_SPECS))
def test_the_paper_arm_gets_exactly_the_shipped_gains(controller):
    model, nominal = paper_model()
    shipped = default_gains(controller)
    for name, value in default_gains(controller, model, nominal).items():
        np.testing.assert_array_equal(np.asarray(value), np.asarray(shipped[name]))


def test_the_rule_on_a_three_joint_arm(tmp_path):
    path = tmp_path / "arm3.toml"
    path.write_text(arm_toml(3))
    model, nominal = load_model(path)
    paper, paper_nominal = paper_model()
    gains = default_gains("rise", model, nominal)
    shipped = default_gains("rise")
    mine = np.diag(np.asarray(mass_matrix(model, nominal, jnp.zeros(model.n_dof))))
    ref = np.diag(np.asarray(mass_matrix(paper, paper_nominal, jnp.zeros(paper.n_dof))))
    source = [2, 3, 4, 5, 6, 7, 7]  # z, roll, pitch, yaw, joint1, joint2, joint3 -> paper's q index
    for name in ("K_fp", "K_fd", "Lambda_f1", "Lambda_f2"):  # bandwidths: copied
        np.testing.assert_array_equal(np.asarray(gains[name]), np.asarray(shipped[name])[[0, 1, 2, 3, 4, 5, 5]])
    for name in ("K_f", "Lambda_f3"):  # force level: scaled by the inertia ratio
        expected = np.asarray(shipped[name])[[0, 1, 2, 3, 4, 5, 5]] * mine[2:] / ref[source]
        np.testing.assert_allclose(np.asarray(gains[name]), expected, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(gains["K_u"]), np.asarray(shipped["K_u"]) * mine[0] / ref[0], rtol=1e-12)
    assert mine[0] == pytest.approx(3.0 + 0.3 + 0.15 + 0.1)  # the total mass
    assert set(INPUT_LEVEL_GAINS["rise"]) == {"K_u", "Lambda_u3", "K_f", "Lambda_f3"}


def test_no_silent_padding():
    with pytest.raises(GainsError, match="rise-jax gains"):
        default_gains("rise", 3)
    with pytest.raises(GainsError, match="nominal parameters"):
        default_gains("rise", paper_model()[0])


@pytest.mark.parametrize("n", [1, 3, 6])
def test_generated_gains_load_and_run(tmp_path, capsys, n):
    model_file = tmp_path / f"arm{n}.toml"
    model_file.write_text(arm_toml(n))
    gains_file = tmp_path / "gains.json"
    code, stdout, _ = run_cli(main, ["gains", "--model", str(model_file), "--out", str(gains_file)], capsys)
    assert code == 0 and f"{n} joint(s)" in stdout
    doc = json.loads(gains_file.read_text())
    assert doc["controller"] == "rise" and len(doc["K_fp"]) == 4 + n
    model, _ = load_model(model_file)
    load_gains(gains_file, model.n_joints)
    out = tmp_path / "sim"
    argv = ["simulate", "--model", str(model_file), "--gains", str(gains_file), "--duration", "0.3", "--out", str(out)]
    code, _, _ = run_cli(main, argv, capsys)
    metrics = json.loads((out / "metrics.json").read_text())
    assert code == 0 and metrics["status"] == "ok", metrics["status"]
    assert len(metrics["final_rms_joint_error_rad"]) == n
    # The shipped (2-joint) file is refused for this arm with one line naming the command.
    code, _, err = run_cli(main, ["simulate", "--model", str(model_file), "--out", str(tmp_path / "x"),
                                  "--gains", "rise_jax/data/gains/rise_table1.json"], capsys)  # fmt: skip
    assert (code == 2 and "rise-jax gains" in err) or n == 2


def test_gains_command_refuses_to_overwrite(tmp_path, capsys):
    target = tmp_path / "g.json"
    target.write_text("{}")
    code, _, err = run_cli(main, ["gains", "--out", str(target)], capsys)
    assert code == 2 and "--force" in err and target.read_text() == "{}"
    assert run_cli(main, ["gains", "--out", str(target), "--force"], capsys)[0] == 0
    assert json.loads(target.read_text())["K_fp"] == [float(v) for v in default_gains("rise")["K_fp"]]
    jax.clear_caches()


def test_rollout_checks_gains_and_scenario_against_the_model(tmp_path):
    """Shipped 2-joint gains or a 2-joint scenario on a 3-joint arm: one clear line before
    any arithmetic (not a bare shape error from inside jit)."""
    path = tmp_path / "arm3.toml"
    path.write_text(arm_toml(3))
    model, nominal = load_model(path)
    run = jax.jit(rise_jax.make_rollout(model, "rise", rise_jax.SimSettings(duration=0.01)))
    with pytest.raises(ValueError, match=r"gain K_fp has shape \(6,\), but this 3-joint arm needs \(7,\)"):
        run(nominal, nominal, default_gains("rise"), rise_jax.paper_scenario(2, 3))
    with pytest.raises(ValueError, match="scenario reference has 6 channels, but this 3-joint arm needs 7"):
        run(nominal, nominal, default_gains("rise", model, nominal), rise_jax.paper_scenario(2))
