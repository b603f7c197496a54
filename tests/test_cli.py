"""rise-jax CLI: outputs of simulate, and one-line exit-2 errors on bad input."""

import json

import pytest
from cli_helpers import run_cli, write_file

from rise_jax.cli import main


def _run(argv, capsys):
    return run_cli(main, argv, capsys)


def test_simulate_writes_metrics_trajectory_and_plot(tmp_path, capsys):
    out = tmp_path / "sim"
    code, stdout, _ = _run(["simulate", "--scenario", "2", "--duration", "0.05", "--out", str(out)], capsys)
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    for key in (
        "status", "rms_position_error_m", "rms_base_position_error_m", "rms_attitude_error_rad",
        "rms_joint_error_rad", "final_rms_position_error_m", "max_abs_position_error_m",
        "min_thrust_N", "max_thrust_N",
    ):  # fmt: skip
        assert key in metrics
    assert metrics["status"] == "ok"
    assert len(metrics["rms_joint_error_rad"]) == 2
    assert (out / "trajectory.npz").stat().st_size > 0
    assert (out / "errors.png").stat().st_size > 1000
    assert "final-5-s RMS" in stdout


_bad_file = write_file


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--controller", "pid"], "invalid choice"),
        (["--gains", "/nonexistent/gains.json"], "cannot read gains file"),
        (["--duration", "-1"], "must be positive"),
        (["--uncertainty", "-1.5"], "--uncertainty"),
        (["--scenario", "/nonexistent/scenario.toml"], "scenario"),
        (["--model", "/nonexistent/model.toml"], "cannot read model file"),
        (["--control-every", "0"], "--control-every"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, extra, needle):
    code, _, err = _run(["simulate", "--out", str(tmp_path / "o")] + extra, capsys)
    assert code == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert needle in lines[0]


def test_bad_gains_and_scenario_content(tmp_path, capsys):
    gains = _bad_file(tmp_path, "g.json", json.dumps({"controller": "rise", "K_up": [1.0]}))
    code, _, err = _run(["simulate", "--gains", gains, "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "missing entries" in err and len(err.strip().splitlines()) == 1
    scenario = _bad_file(tmp_path, "s.toml", "[reference.joint9]\noffset = 1.0\n")
    code, _, err = _run(["simulate", "--scenario", scenario, "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "joint9" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("extra", [["--batches", "0"], ["--batches", "64,x"], ["--steps", "0"]])
def test_bench_bad_options_exit_2_with_one_line(tmp_path, capsys, extra):
    code, _, err = run_cli(main, ["bench", "--out", str(tmp_path / "b.json"), *extra], capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and "--batches" in err


def test_bench_small_run_writes_ratio(tmp_path, capsys):
    out = tmp_path / "bench.json"
    code, stdout, _ = run_cli(
        main, ["bench", "--out", str(out), "--batches", "2", "--steps", "20", "--dtypes", "float32", "--skip-extras"], capsys
    )
    assert code == 0
    result = json.loads(out.read_text())
    assert result["mujoco_rk4_steps_per_s"] > 0
    (row,) = result["rows"]
    assert row["batch"] == 2 and row["closed_loop_steps_per_s"] > 0
    assert result["closed_loop_ratio_to_mujoco"] is None  # no batch >= 256 was measured
    assert "MuJoCo" in stdout
