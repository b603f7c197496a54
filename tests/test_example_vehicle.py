"""examples/hexarotor_arm: the shipped URDF vehicle loads, its pick-and-place scenario loads
through inverse kinematics, and the README's command sequence runs (the slow test)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import run_cli

import rise_jax
from rise_jax.cli.main import main
from rise_jax.controllers.gains import load_gains
from rise_jax.scenarios.scenario_file import load_scenario

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "hexarotor_arm"
URDF = str(EXAMPLE / "robot.urdf")
SCENARIO = str(EXAMPLE / "pick_and_place.toml")


def _vehicle():
    return ["--model", URDF, "--scenario", SCENARIO]


def test_example_vehicle_smoke(tmp_path, capsys):
    """URDF + companion limits load, `gains` writes a 3-joint file, and a 0.2 s `simulate`
    of the pick-and-place scenario ends ok with a finite end-effector error."""
    model, nominal = rise_jax.load_model(URDF)
    assert model.n_joints == 3
    total = float(nominal.base_mass) + float(np.sum(nominal.link_mass))
    assert 4.0 < total < 5.0
    # robot.limits.toml: thrust and body torques; the URDF efforts: the joints.
    np.testing.assert_allclose(model.input_upper, [90.0, 6.0, 6.0, 1.5, 3.0, 4.0, 2.0])
    assert model.input_upper[0] > 1.8 * total * model.gravity

    gains = tmp_path / "gains.json"
    code, _, err = run_cli(main, ["gains", "--model", URDF, "--out", str(gains)], capsys)
    assert code == 0, err
    controller, loaded = load_gains(str(gains), 3, warn=False)
    assert controller == "rise" and len(loaded["K_fp"]) == 4 + 3

    scenario = load_scenario(SCENARIO, 3, model=model, nominal=nominal)
    assert scenario is not None

    out = tmp_path / "sim"
    argv = ["simulate", *_vehicle(), "--gains", str(gains), "--duration", "0.2", "--out", str(out)]
    code, _, err = run_cli(main, argv, capsys)
    assert code == 0, err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "ok"
    assert math.isfinite(metrics["final_rms_ee_error_norm_m"])
    assert metrics["final_rms_ee_error_norm_m"] < 0.05


@pytest.mark.slow
def test_example_readme_sequence(tmp_path, capsys):
    """The README's gains -> simulate -> montecarlo -> tune -> check-gains, at small sizes."""
    gains = tmp_path / "gains.json"
    code, _, err = run_cli(main, ["gains", "--model", URDF, "--out", str(gains)], capsys)
    assert code == 0, err

    sim = tmp_path / "sim"
    argv = ["simulate", *_vehicle(), "--gains", str(gains), "--duration", "1", "--out", str(sim)]
    code, _, err = run_cli(main, argv, capsys)
    assert code == 0, err
    metrics = json.loads((sim / "metrics.json").read_text())
    assert metrics["status"] == "ok" and math.isfinite(metrics["final_rms_ee_error_norm_m"])

    mc = tmp_path / "mc"
    argv = ["montecarlo", *_vehicle(), "--gains", str(gains), "--draws", "2", "--duration", "0.5", "--out", str(mc)]
    code, _, err = run_cli(main, argv, capsys)
    assert code == 0, err
    summary = json.loads((mc / "summary.json").read_text())
    assert summary["draws"] == 2 and summary["controllers"]["rise"]["success_rate"] == 1.0

    tune = tmp_path / "tune"
    argv = ["tune", *_vehicle(), "--gains", str(gains), "--draws", "1", "--heldout-draws", "2",
            "--iterations", "1", "--duration", "0.3", "--out", str(tune)]  # fmt: skip
    code, _, err = run_cli(main, argv, capsys)
    assert code == 0, err
    controller, tuned = load_gains(str(tune / "gains.json"), 3, warn=False)
    assert controller == "rise" and all(np.all(np.isfinite(v)) for v in tuned.values())
    assert (tune / "report.json").exists()

    check = tmp_path / "check"
    argv = ["check-gains", *_vehicle(), "--gains", str(tune / "gains.json"), "--draws", "2",
            "--duration", "0.5", "--out", str(check)]  # fmt: skip
    code, _, err = run_cli(main, argv, capsys)
    assert code == 0, err
    assert json.loads((check / "check.json").read_text())
