"""`--realism` end to end: simulate under the lab profile writes the rotor outputs, and a
profile file with an error is one line naming the field."""

import json

import numpy as np
from cli_helpers import run_cli, write_file

from rise_jax.cli.main import main
from rise_jax.robot.rotors import rotor_preset


def test_simulate_under_lab_writes_rotor_metrics_and_plot(tmp_path, capsys):
    out = tmp_path / "sim"
    code, stdout, err = run_cli(main, ["simulate", "--realism", "lab", "--duration", "0.3", "--out", str(out)], capsys)
    assert code == 0, err
    assert "realism lab: sensors position 120 Hz" in err and "6 rotors (hex_x)" in err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["realism"] == "lab" and metrics["status"] == "ok"
    hex_x = rotor_preset("hex_x")
    assert 0 < metrics["peak_rotor_command_N"] <= float(hex_x.thrust_max[0])
    assert len(metrics["rms_undelivered_command"]) == 4
    assert (out / "rotors.png").stat().st_size > 10_000
    trajectory = np.load(out / "trajectory.npz")
    assert trajectory["rotor_thrust"].shape == (300, 6)
    # the thrusts lag their setpoints: the two differ, and the thrusts stay inside the limits
    assert np.max(np.abs(trajectory["rotor_thrust"] - trajectory["rotor_setpoint"])) > 1e-3
    assert np.all(trajectory["rotor_thrust"] <= hex_x.thrust_max[0] + 1e-12)
    assert "rotors: " in stdout and "at a limit" in stdout


def test_simulate_ideal_writes_no_rotor_outputs(tmp_path, capsys):
    out = tmp_path / "sim"
    # 0.02 s: the ideal program that tests/test_cli.py compiles too
    code, _, err = run_cli(main, ["simulate", "--duration", "0.02", "--out", str(out)], capsys)
    assert code == 0, err
    metrics = json.loads((out / "metrics.json").read_text())
    assert "realism" not in metrics and "rotor_limit_time_s" not in metrics
    assert not (out / "rotors.png").exists()


def test_a_bad_profile_file_is_one_line_naming_the_field(tmp_path, capsys):
    profile = write_file(tmp_path, "my_lab.toml", "[sensors.position]\nrate = 120.0\nlatency = -1\n")
    code, _, err = run_cli(main, ["simulate", "--realism", profile, "--out", str(tmp_path / "o")], capsys)
    lines = [line for line in err.splitlines() if line.strip() and not line.startswith("warning:")]
    assert code == 2 and len(lines) == 1, err
    assert "my_lab.toml: sensors.position: field 'latency'" in lines[0]
    assert not (tmp_path / "o").exists()
