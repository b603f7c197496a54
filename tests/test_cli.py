"""rise-jax CLI: simulate's outputs equal the library's, every bad input exits 2 with one line
before any work, output folders are locked and never silently overwritten, SIGTERM stops
a run cleanly, and the installed entry point behaves the same."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import run_cli, write_file

import rise_jax
from rise_jax.cli.common import uses_float32
from rise_jax.cli.main import main
from rise_jax.files.output_files import LOCK_NAME, RUN_MARKER

DATA = Path(__file__).parent / "data"
ENTRY = Path(sys.executable).with_name("rise-jax")


def _run(argv, capsys):
    return run_cli(main, argv, capsys)


def _one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip() and not line.startswith("warning:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_simulate_metrics_equal_the_library_rollout(tmp_path, capsys):
    out = tmp_path / "sim"
    argv = ["simulate", "--duration", "0.05", "--scale", "0.3", "--controller", "dob", "--out", str(out)]
    code, stdout, _ = _run(argv, capsys)
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    direct = rise_jax.simulate(controller="dob", duration=0.05, scale=0.3).metrics
    for key, value in direct.items():
        if isinstance(value, (int, float, list)) and not isinstance(value, bool):
            assert metrics[key] == pytest.approx(value, rel=1e-12, abs=1e-15), key
        else:
            assert metrics[key] == value, key
    assert metrics["status"] == "ok" and metrics["controller"] == "dob" and metrics["scale"] == 0.3
    trajectory = np.load(out / "trajectory.npz")
    assert trajectory["q"].shape == (50, 8) and trajectory["u"].shape == (50, 6)
    # The final window is the whole 0.05 s run, and the console says so.
    assert "final 0.05 s" in stdout and "final-5-s" not in stdout
    record = json.loads((out / RUN_MARKER).read_text())
    assert record["finished"] and record["exit_code"] == 0 and record["command"] == "simulate"
    assert not (out / LOCK_NAME).exists()


def test_simulate_default_plant_is_the_nominal_one(tmp_path, capsys):
    """Without --scale the plant is the nominal one: the true and estimated CoM coincide."""
    code, _, _ = _run(["simulate", "--duration", "0.02", "--out", str(tmp_path / "s")], capsys)
    assert code == 0
    metrics = json.loads((tmp_path / "s" / "metrics.json").read_text())
    assert metrics["final_rms_com_offset_norm_m"] < 1e-12
    assert metrics["final_rms_position_error_m"] == pytest.approx(metrics["final_rms_com_estimate_error_m"], abs=1e-12)


# (subcommand argv, needle): each must exit 2 with one line naming the problem, before any
# work, and leave no output folder behind.
BAD = [
    (["simulate", "--controller", "pid"], "invalid choice"),
    (["simulate", "--gains", "/nonexistent/gains.json"], "no such gains file"),
    (["simulate", "--gains", str(DATA)], "is a folder"),
    (["simulate", "--duration", "-1"], "--duration"),
    (["simulate", "--duration", "0"], "--duration"),
    (["simulate", "--duration", "inf"], "--duration"),
    (["simulate", "--duration", "nan"], "--duration"),
    (["simulate", "--duration", "0.0001"], "shorter than one control period"),
    (["simulate", "--dt", "inf"], "--dt"),
    (["simulate", "--dt", "10"], "--dt"),
    (["simulate", "--dt", "1e-300"], "too many"),
    (["simulate", "--dt", "abc"], "not a number"),
    (["simulate", "--control-every", "0"], "--control-every"),
    (["simulate", "--control-every", "1000"], "control period"),
    (["simulate", "--control-every", "2.5"], "whole number"),
    (["simulate", "--filter-wn", "inf"], "--filter-wn"),
    (["simulate", "--filter-wn", "0"], "--filter-wn"),
    (["simulate", "--eps", "inf"], "--eps"),
    (["simulate", "--eps", "-1"], "--eps"),
    (["simulate", "--scale", "-1.5"], "--scale"),
    (["simulate", "--scale", "inf"], "--scale"),
    (["simulate", "--scale", "1e308"], "overflow"),
    (["simulate", "--uncertainty", "0.3"], "unrecognized arguments"),
    (["simulate", "--max-position-error", "-2"], "--max-position-error"),
    (["simulate", "--scenario", "/nonexistent/scenario.toml"], "no such scenario file"),
    (["simulate", "--scenario", ""], "--scenario is empty"),
    (["simulate", "--scenario", str(DATA)], "is a folder"),
    (["simulate", "--scenario", "3"], "no such scenario file"),
    (["simulate", "--model", "/nonexistent/model.toml"], "no such model file"),
    (["simulate", "--model", ""], "--model is empty"),
    (["simulate", "--attitude-reference", "sideways"], "invalid choice"),
    (["simulate", "--realism", "lab2"], "unknown realism profile 'lab2'"),
    (["simulate", "--realism", "/nonexistent/profile.toml"], "cannot read realism profile file"),
    (["montecarlo", "--draws", "3", "--realism", str(DATA)], "realism profile"),
    (["tune", "--realism", "harsh2"], "unknown realism profile"),
    (["tune", "--validate-draws", "100", "--target-success", "0.999"], "use at least 2995 draws"),
    (["tune", "--validate-draws", "100", "--target-success", "1"], "--target-success must be strictly between 0 and 1"),
    (["check-gains", "--realism", "lab2"], "unknown realism profile 'lab2'"),
    (["montecarlo"], "--draws"),
    (["montecarlo", "--draws", "0"], "--draws"),
    (["montecarlo", "--draws", "3", "--uncertainty", "inf"], "--uncertainty"),
    (["montecarlo", "--draws", "3", "--confidence", "1"], "--confidence"),
    (["montecarlo", "--draws", "3", "--chunk", "0"], "--chunk"),
    (["montecarlo", "--draws", "3", "--controller", "rise,lqr"], "unknown controller"),
    (["montecarlo", "--draws", "3", "--tol-position", "inf"], "--tol-position"),
    (["montecarlo", "--draws", "3", "--seed", "-1"], "--seed"),
    (["montecarlo", "--draws", "3", "--disturbance-phase", "inf"], "--disturbance-phase"),
    (["tune", "--lr", "inf"], "--lr"),
    (["tune", "--lr", "0"], "--lr"),
    (["tune", "--eps", "inf"], "--eps"),
    (["tune", "--eps-final", "nan"], "--eps-final"),
    (["tune", "--draws", "0"], "--draws"),
    (["tune", "--iterations", "0"], "--iterations"),
    (["tune", "--cvar", "2"], "--cvar"),
    (["tune", "--uncertainty", "1.5"], "--uncertainty"),
    (["tune", "--noise-q", "-1"], "--noise-q"),
    (["tune", "--tilt-margin", "2"], "tilt_margin"),
    (["tune", "--rate-limit", "3"], "rate_limit"),
    (["tune", "--rate-limit", "0"], "--rate-limit"),
    (["tune", "--rate-weight", "-1"], "--rate-weight"),
    (["tune", "--revert-factor", "0.5"], "revert_factor"),
    (["tune", "--resume"], "no checkpoint"),
    (["tune", "--resume", "--force"], "contradict"),
    (["tune", "--sign", "smooth"], "unrecognized arguments"),
    (["tune", "--controller", "dob", "--enforce-lemma2"], "RISE controller only"),
    (["tune", "--bound", "nonsense"], "NAME=LOWER:UPPER"),
    (["check-gains", "--draws", "0"], "--draws"),
    (["check-gains", "--time-step", "20"], "--time-step"),
    (["check-gains", "--uncertainty", "1.5"], "--uncertainty"),
    (["check-gains", "--dt", "nan"], "--dt"),
    (["check-gains", "--gains", "/nonexistent/g.json"], "no such gains file"),
]


@pytest.mark.parametrize("argv, needle", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_exits_2_with_one_line_and_no_output(tmp_path, capsys, argv, needle):
    out = tmp_path / "o"
    code, _, err = _run([*argv, "--out", str(out)], capsys)
    assert code == 2
    assert needle in _one_error_line(err)
    assert not out.exists()


def test_bad_file_contents_exit_2(tmp_path, capsys):
    gains = write_file(tmp_path, "g.json", json.dumps({"controller": "rise", "K_up": [1.0]}))
    code, _, err = _run(["simulate", "--gains", gains, "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "missing entries" in _one_error_line(err)
    scenario = write_file(tmp_path, "s.toml", "[reference.joint9]\noffset = 1.0\n")
    code, _, err = _run(["simulate", "--scenario", scenario, "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "joint9" in _one_error_line(err)
    model = write_file(tmp_path, "m.toml", (DATA / "no_arm.toml").read_text().replace("[base]", "[base]\nmass = -1\n", 1))
    code, _, err = _run(["simulate", "--model", model, "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "m.toml" in _one_error_line(err)


@pytest.mark.parametrize("kind", ["file", "dev-null-child", "proc"])
def test_unusable_out_exits_2_before_work(tmp_path, capsys, kind):
    target = {"file": tmp_path / "f", "dev-null-child": Path("/dev/null/x"), "proc": Path("/proc/x/y")}[kind]
    if kind == "file":
        target.write_text("not a folder")
    code, _, err = _run(["simulate", "--duration", "0.02", "--out", str(target)], capsys)
    assert code == 2 and "--out" in _one_error_line(err)


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write into a read-only folder")
def test_read_only_out_exits_2(tmp_path, capsys):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        code, _, err = _run(["simulate", "--duration", "0.02", "--out", str(folder / "x")], capsys)
    finally:
        folder.chmod(0o700)
    assert code == 2 and "--out" in _one_error_line(err)


def test_previous_run_is_not_overwritten_without_force(tmp_path, capsys):
    """The second run differs in its plant (--scale, a traced argument), not its duration,
    so all three share the 0.02 s program of the tests around them."""
    out = tmp_path / "run"
    assert _run(["simulate", "--duration", "0.02", "--out", str(out)], capsys)[0] == 0
    before = (out / "metrics.json").read_bytes()
    code, _, err = _run(["simulate", "--duration", "0.02", "--scale", "0.1", "--out", str(out)], capsys)
    assert code == 2 and "--force" in _one_error_line(err)
    assert (out / "metrics.json").read_bytes() == before
    assert _run(["simulate", "--duration", "0.02", "--scale", "0.1", "--out", str(out), "--force"], capsys)[0] == 0
    assert (out / "metrics.json").read_bytes() != before


def test_second_run_into_a_locked_folder_exits_2_naming_the_pid(tmp_path, capsys):
    out = tmp_path / "locked"
    out.mkdir()
    # A live holder of the lock: it holds the file's flock (a pid alone is not a lock).
    hold = ("import fcntl, os, sys, time; f = open(sys.argv[1], 'a+'); fcntl.flock(f, fcntl.LOCK_EX); "
            "f.write(f'{os.getpid()}\\n'); f.flush(); print('held', flush=True); time.sleep(60)")  # fmt: skip
    holder = subprocess.Popen([sys.executable, "-c", hold, str(out / LOCK_NAME)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        code, _, err = _run(["simulate", "--duration", "0.02", "--out", str(out)], capsys)
        assert code == 2 and f"pid {holder.pid}" in _one_error_line(err)
        assert not (out / "metrics.json").exists()
    finally:
        holder.kill()
        holder.wait()
    # A lock whose holder is gone is stale: the next run takes it over.
    assert _run(["simulate", "--duration", "0.02", "--out", str(out)], capsys)[0] == 0


def test_empty_cpu_devices_variable_means_the_default():
    """RISE_JAX_CPU_DEVICES= (set but empty) means one device per core; garbage is an error."""
    code = "from rise_jax.batch.devices import host_core_count, use_cpu_cores; print(use_cpu_cores(), host_core_count())"
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=dict(env, RISE_JAX_CPU_DEVICES=""))  # fmt: skip
    requested, cores = proc.stdout.split()
    assert proc.returncode == 0 and requested == cores
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=dict(env, RISE_JAX_CPU_DEVICES="two"))  # fmt: skip
    assert proc.returncode != 0 and "must be a positive integer" in proc.stderr


def _entry(*argv, env=None, **kwargs):
    return subprocess.run([str(ENTRY), *argv], capture_output=True, text=True, env=env, **kwargs)


@pytest.mark.skipif(not ENTRY.exists(), reason="the rise-jax script is installed by pip install -e .")
def test_installed_entry_point_exit_codes(tmp_path):
    version = _entry("--version")
    assert version.returncode == 0 and version.stdout.startswith("rise-jax ")
    helps = _entry("tune", "--help")
    assert helps.returncode == 0 and "--gains" in helps.stdout and "(default: 0.05)" in helps.stdout
    for argv, needle in ((["simulate", "--dt", "inf"], "--dt"), (["bogus"], "invalid choice"),
                         (["montecarlo", "--draws", "2", "--scenario", ""], "--scenario is empty")):  # fmt: skip
        proc = _entry(*argv, "--out", str(tmp_path / "o"))
        assert proc.returncode == 2 and needle in _one_error_line(proc.stderr), proc.stderr
    env = dict(os.environ, RISE_JAX_CPU_DEVICES="")
    proc = _entry("simulate", "--dt", "inf", "--out", str(tmp_path / "o"), env=env)
    assert proc.returncode == 2 and "--dt" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.skipif(not ENTRY.exists(), reason="the rise-jax script is installed by pip install -e .")
def test_sigterm_stops_a_run_cleanly(tmp_path):
    out = tmp_path / "mc"
    proc = subprocess.Popen(
        [str(ENTRY), "montecarlo", "--draws", "4000", "--chunk", "4", "--duration", "0.05", "--out", str(out)],
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        # The run has started once it holds the lock and has written its record.
        while not (out / RUN_MARKER).exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert (out / LOCK_NAME).exists() and (out / RUN_MARKER).exists(), "the run never started"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    assert "terminated (SIGTERM)" in err and "Traceback" not in err
    assert not (out / LOCK_NAME).exists()  # the lock is released
    assert not list(out.glob(".*.tmp"))  # no half-written file
    assert json.loads((out / RUN_MARKER).read_text())["finished"] is False


def test_precision_defaults_to_float64_on_cpus_and_float32_on_accelerators(tmp_path, capsys):
    assert uses_float32(False, False, "cpu") is False and uses_float32(False, False, "gpu") is True
    assert uses_float32(True, False, "cpu") is True and uses_float32(False, True, "gpu") is False
    code, _, err = run_cli(main, ["simulate", "--float32", "--float64", "--out", str(tmp_path / "x")], capsys)
    assert code == 2 and "--float64" in err and len(err.strip().splitlines()) == 1
