"""Several processes on jax.distributed: two local processes with one CPU device each run
the Monte Carlo and the tuning of one process, and a run that loses a process ends within
bounded time."""

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import run_cli

from rise_jax.batch.processes import check_processes
from rise_jax.cli.main import main

# The arm-less multirotor of tests/data/no_arm.toml (the engine splits draws whatever the
# vehicle, and its programs compile in a fraction of the paper arm's time), 16 draws.
ARGV = ["montecarlo", "--model", str(Path(__file__).parent / "data" / "no_arm.toml"), "--scenario", "2",
        "--duration", "0.3", "--draws", "16", "--chunk", "4", "--seed", "42",
        "--com-offset", "0.005", "--disturbance-amplitude", "0.2", "--disturbance-phase", "0.3"]  # fmt: skip
# Process 1 dies (SIGKILL) once its first chunk is done, while process 0 goes on to the next.
DIES_AFTER_ONE_CHUNK = """
import os, signal, sys
from rise_jax.batch import chunk_store
save = chunk_store.ChunkStore.save
def dying_save(self, *args, **kwargs):
    save(self, *args, **kwargs)
    if os.environ.get("DIE") == "1":
        os.kill(os.getpid(), signal.SIGKILL)
chunk_store.ChunkStore.save = dying_save
from rise_jax.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(out, process_id: int, port: int, extra=(), script=None, env_extra=None, argv=ARGV):
    env = dict(os.environ, RISE_JAX_CPU_DEVICES="1", **(env_extra or {}))
    flags = [*argv, "--out", str(out), "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
             "--process-id", str(process_id), *extra]  # fmt: skip
    command = [sys.executable, "-c", script, *flags] if script else [sys.executable, "-m", "rise_jax.cli.main", *flags]
    return subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_two_processes_give_the_results_of_one(tmp_path, capsys):
    port = _free_port()
    procs = [_start(tmp_path / "two", i, port) for i in (0, 1)]
    outputs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs[0][1][-2000:] + outputs[1][1][-2000:]
    assert "/16 ok" in outputs[0][0]
    assert " ok (" not in outputs[1][0]  # process 1 prints no result (gloo's own line aside) and writes no file
    code, _, err = run_cli(main, [*ARGV, "--out", str(tmp_path / "one")], capsys)
    assert code == 0, err
    two, one = (json.loads((tmp_path / name / "summary.json").read_text()) for name in ("two", "one"))
    assert two["status_counts"] == one["status_counts"] and two["devices"] == 2 and one["devices"] == 1
    assert len(two["settings"]["devices"]) == 2
    for name, stats in one["metrics"].items():
        for stat, value in stats.items():
            if value is not None:
                np.testing.assert_allclose(two["metrics"][name][stat], value, rtol=1e-9, atol=1e-15, err_msg=name)
    assert (tmp_path / "two" / "draws.csv").read_text().count("\n") == 17


@pytest.mark.slow  # about 40 s: two processes compile, then one waits out the heartbeat
def test_a_run_that_loses_a_process_ends_with_an_error_in_bounded_time(tmp_path):
    port = _free_port()
    extra = ["--heartbeat-timeout", "5", "--join-timeout", "60"]
    procs = [_start(tmp_path / "lost", i, port, extra, DIES_AFTER_ONE_CHUNK, {"DIE": str(i)}) for i in (0, 1)]
    # The bound is communicate's timeout: a run that hung on the lost process would raise here.
    outputs = [p.communicate(timeout=300) for p in procs]
    assert procs[1].returncode == -signal.SIGKILL
    assert procs[0].returncode != 0, outputs[0][1][-2000:]
    assert "distributed service detected fatal errors" in outputs[0][1]
    assert not (tmp_path / "lost" / "summary.json").exists()


@pytest.mark.parametrize("kwargs, needle", [
    ({"coordinator": "127.0.0.1:1234"}, "all three"),
    ({"coordinator": "nohost", "num_processes": 2, "process_id": 0}, "HOST:PORT"),
    ({"coordinator": "h:70000", "num_processes": 2, "process_id": 0}, "HOST:PORT"),
    ({"coordinator": "h:1234", "num_processes": 2, "process_id": 2}, "0 .. 1"),
    ({"auto": True, "process_id": 0}, "alone"),
])  # fmt: skip
def test_bad_process_flags_are_refused(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        check_processes(**kwargs)
    assert check_processes() is False and check_processes("h:1", 1, 0) is True


def test_bad_process_flags_exit_2_with_one_line(tmp_path, capsys):
    code, _, err = run_cli(main, [*ARGV, "--out", str(tmp_path / "x"), "--coordinator", "127.0.0.1:1"], capsys)
    assert code == 2 and "all three" in err and len(err.strip().splitlines()) == 1


# tune on the arm-less multirotor with tests/test_tuning.py's CLI settings (its one-device
# programs are reused by the one-process run).
TUNE_ARGV = ["tune", "--model", str(Path(__file__).parent / "data" / "no_arm.toml"), "--duration", "0.2",
             "--draws", "2", "--heldout-draws", "2", "--eval-every", "1", "--iterations", "2"]  # fmt: skip


# About 100 s on 2 cores: both processes compile the sharded loss, gradient and held-out
# programs. The fast check of the same engine is test_two_processes_give_the_results_of_one.
@pytest.mark.slow
def test_two_processes_tune_to_the_gains_of_one(tmp_path, capsys):
    port = _free_port()
    procs = [_start(tmp_path / "two", i, port, argv=TUNE_ARGV) for i in (0, 1)]
    outputs = [p.communicate(timeout=900) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs[0][1][-2000:] + outputs[1][1][-2000:]
    assert "held-out mean cost" in outputs[0][0] and "held-out mean cost" not in outputs[1][0]
    assert "[   2/2]" in outputs[0][1] and "[   2/2]" not in outputs[1][1]  # one progress log, process 0's
    code, _, err = run_cli(main, [*TUNE_ARGV, "--out", str(tmp_path / "one")], capsys)
    assert code == 0, err
    two, one = (json.loads((tmp_path / name / "gains.json").read_text()) for name in ("two", "one"))
    assert two.keys() == one.keys()
    for name in one:
        if name != "controller":
            np.testing.assert_allclose(two[name], one[name], rtol=1e-12, err_msg=name)
    # The training loss (smooth sign) sums the same draws in another order: f64 rounding.
    rows = [(tmp_path / name / "history.csv").read_text().splitlines()[1:] for name in ("two", "one")]
    train = [[float(r.split(",")[2]) for r in side] for side in rows]
    np.testing.assert_allclose(train[0], train[1], rtol=1e-12)
    # The held-out cost flies the exact sign, whose chattering turns the devices' rounding
    # differences into about 1e-6 of the cost; success and draws are the same.
    reports = [json.loads((tmp_path / name / "report.json").read_text()) for name in ("two", "one")]
    for side in ("initial", "tuned"):
        assert reports[0][side]["status_counts"] == reports[1][side]["status_counts"]
        np.testing.assert_allclose(reports[0][side]["mean_cost"], reports[1][side]["mean_cost"], rtol=1e-4)
    assert reports[0]["rollouts_used"] == reports[1]["rollouts_used"] == 4


def test_a_tuning_run_of_a_process_other_than_0_writes_nothing(tmp_path):
    from tuning.checkpoint import RunFiles

    files = RunFiles(tmp_path / "helper", "rise", writer=False)
    gains = {"K_up": np.ones(2)}
    files.write_history([{"iteration": 0}])
    files.write_best(gains)
    files.write_start(gains)
    files.save_checkpoint({"iteration": 0}, {"z": np.zeros(3)})
    assert not (tmp_path / "helper").exists()
