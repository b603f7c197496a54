"""Output-folder locks die with their process, folders left by a stopped run name the one
command that recovers them, and --force never leaves two runs' files side by side."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from cli_helpers import run_cli

from rise_jax.cli.main import main
from rise_jax.files.output_files import LOCK_NAME, RUN_MARKER, FolderError, OutputFolder

HOLD = textwrap.dedent(
    """
    import sys, time
    from rise_jax.files.output_files import OutputFolder
    OutputFolder(sys.argv[1], "simulate").claim()
    print("locked", flush=True)
    time.sleep(60)
    """
)


def _one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture
def holder(tmp_path):
    """A live process that holds the flock on tmp_path/'held' (like a running rise-jax run)."""
    folder = tmp_path / "held"
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    yield folder, proc
    proc.kill()
    proc.wait()


def test_a_lock_file_naming_an_unrelated_live_pid_is_stale(tmp_path):
    """pid reuse: the pid in the file is alive, but nothing holds the flock, so the folder is free."""
    folder = tmp_path / "out"
    folder.mkdir()
    sleeper = subprocess.Popen(["sleep", "30"])
    try:
        (folder / LOCK_NAME).write_text(f"{sleeper.pid}\n")
        with OutputFolder(folder, "simulate") as claimed:
            assert claimed.locked
            assert (folder / LOCK_NAME).read_text().strip() == str(os.getpid())
        assert not (folder / LOCK_NAME).exists()
    finally:
        sleeper.kill()
        sleeper.wait()


def test_a_stale_lock_does_not_block_a_run_through_the_cli(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    sleeper = subprocess.Popen(["sleep", "30"])
    try:
        (out / LOCK_NAME).write_text(f"{sleeper.pid}\n")
        code, _, err = run_cli(main, ["simulate", "--duration", "0.02", "--out", str(out)], capsys)
    finally:
        sleeper.kill()
        sleeper.wait()
    assert code == 0, err
    assert (out / "metrics.json").exists() and not (out / LOCK_NAME).exists()


def test_a_lock_held_by_a_live_run_blocks_with_one_line(holder, capsys):
    folder, proc = holder
    code, _, err = run_cli(main, ["simulate", "--duration", "0.02", "--out", str(folder)], capsys)
    line = _one_line(err)
    assert code == 2 and f"pid {proc.pid}" in line and "in use by another rise-jax run" in line
    assert not (folder / "metrics.json").exists()
    with pytest.raises(FolderError, match=f"pid {proc.pid}"):
        OutputFolder(folder, "montecarlo").claim()


def test_the_kernel_releases_the_lock_of_a_killed_run(holder):
    folder, proc = holder
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert (folder / LOCK_NAME).exists()  # left behind, but its flock went with the process
    with OutputFolder(folder, "simulate") as claimed:
        assert claimed.locked


def _stopped_tune(folder):
    """What a tune killed while compiling leaves: its record, no checkpoint."""
    folder.mkdir()
    record = {"command": "tune", "argv": [], "pid": 1, "finished": False}
    (folder / RUN_MARKER).write_text(json.dumps(record))


def test_a_tune_stopped_before_its_first_checkpoint_names_force(tmp_path, capsys):
    out = tmp_path / "tune"
    _stopped_tune(out)
    code, _, err = run_cli(main, ["tune", "--out", str(out)], capsys)
    line = _one_line(err)
    assert code == 2 and "--force" in line and "--resume" not in line
    code, _, err = run_cli(main, ["tune", "--resume", "--out", str(out)], capsys)
    line = _one_line(err)
    assert code == 2 and "start it again with --force" in line and "run once without --resume" not in line


def test_a_tune_with_a_checkpoint_offers_resume_and_force(tmp_path):
    out = tmp_path / "tune"
    _stopped_tune(out)
    (out / "checkpoint.json").write_text("{}")
    with pytest.raises(FolderError, match="--resume to continue it or --force"):
        OutputFolder(out, "tune").check()


def test_force_removes_the_previous_run_before_the_new_one_writes(tmp_path):
    out = tmp_path / "mc"
    out.mkdir()
    (out / RUN_MARKER).write_text(json.dumps({"command": "montecarlo", "finished": True}))
    (out / "summary.json").write_text("{}")
    (out / "draws.csv").write_text("draw\n")
    (out / ".summary.json.x.tmp").write_text("")
    with pytest.raises(FolderError, match="holds a finished run"):
        OutputFolder(out, "montecarlo").claim()
    assert (out / "summary.json").exists()  # refused: left as it was
    with OutputFolder(out, "montecarlo", overwrite=True):
        assert sorted(os.listdir(out)) == [LOCK_NAME]
    assert os.listdir(out) == []


def test_force_through_the_cli_leaves_only_the_new_run(tmp_path, capsys):
    out = tmp_path / "sim"
    out.mkdir()
    (out / RUN_MARKER).write_text(json.dumps({"command": "montecarlo", "seed": 3, "finished": True}))
    (out / "summary.json").write_text("{}")
    code, _, err = run_cli(main, ["simulate", "--duration", "0.02", "--force", "--out", str(out)], capsys)
    assert code == 0, err
    assert not (out / "summary.json").exists()
    assert json.loads((out / RUN_MARKER).read_text())["command"] == "simulate"


def test_claiming_takes_well_under_a_second(tmp_path):
    start = time.perf_counter()
    for i in range(20):
        OutputFolder(tmp_path / str(i), "simulate").claim().release()
    assert time.perf_counter() - start < 1.0
