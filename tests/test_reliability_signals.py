"""SIGINT and SIGTERM act within a second, even while XLA computes a long chunk or check-gains
evaluates its draws, and the folder stays locked until the process has stopped."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cli_helpers import run_cli

from rise_jax.cli.main import main
from rise_jax.files.output_files import LOCK_NAME, RUN_MARKER

ENTRY = Path(sys.executable).with_name("rise-jax")
pytestmark = pytest.mark.skipif(not ENTRY.exists(), reason="the rise-jax script is installed by pip install -e .")


def _start(argv, out):
    """The installed CLI, with SIGINT at its default (a background shell may have ignored it)."""
    command = [str(ENTRY), *argv, "--out", str(out)]
    launcher = (
        "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); os.execv(sys.argv[1], sys.argv[1:])"
    )
    proc = subprocess.Popen([sys.executable, "-c", launcher, *command], stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while not (out / RUN_MARKER).exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None and (out / RUN_MARKER).exists(), "the run never started"
    return proc


def _stop(proc, sig) -> float:
    start = time.monotonic()
    proc.send_signal(sig)
    try:
        proc.wait(timeout=30)
    finally:
        proc.kill()
    return time.monotonic() - start


def test_sigint_during_a_long_chunk_stops_within_2_s_and_holds_the_folder_until_then(tmp_path, capsys):
    out = tmp_path / "mc"
    # One chunk of 64 draws of 15 s each: tens of seconds of XLA work on a laptop CPU.
    proc = _start(["montecarlo", "--draws", "64", "--chunk", "64", "--duration", "15"], out)
    try:
        time.sleep(2.0)  # compiling or computing
        code, _, err = run_cli(main, ["montecarlo", "--draws", "2", "--force", "--out", str(out)], capsys)
        assert code == 2 and f"pid {proc.pid}" in err  # the running process holds the folder
        seconds = _stop(proc, signal.SIGINT)
        err = proc.stderr.read()
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert seconds < 2.0, f"took {seconds:.1f} s to stop"
    assert "interrupted; files written so far are complete" in err and "Traceback" not in err
    assert not (out / LOCK_NAME).exists() and not list(out.glob(".*.tmp"))
    assert json.loads((out / RUN_MARKER).read_text())["finished"] is False


def test_sigterm_during_check_gains_stops_within_2_s(tmp_path):
    out = tmp_path / "check"
    proc = _start(["check-gains", "--draws", "20000", "--duration", "15"], out)
    try:
        time.sleep(2.0)
        seconds = _stop(proc, signal.SIGTERM)
        err = proc.stderr.read()
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    assert seconds < 2.0, f"took {seconds:.1f} s to stop"
    assert "terminated (SIGTERM)" in err and "Traceback" not in err
