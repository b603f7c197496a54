"""`rise-jax montecarlo` streams and resumes: a run killed with SIGKILL after some chunks,
then resumed, leaves the files of an uninterrupted run; --first-draw runs a slice of it."""

import csv
import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from cli_helpers import run_cli

from rise_jax.batch.statistics import clean_draws_needed, failure_upper_bound
from rise_jax.cli.main import main

# The settings of tests/test_montecarlo_cli.py (same compiled chunk program), 3 chunks.
DURATION, CHUNK, N_DRAWS, SEED = 0.3, 4, 12, 42
COMMON = ["montecarlo", "--scenario", "2", "--duration", str(DURATION), "--draws", str(N_DRAWS), "--chunk",
          str(CHUNK), "--seed", str(SEED), "--com-offset", "0.005", "--disturbance-amplitude", "0.2",
          "--disturbance-phase", "0.3"]  # fmt: skip
# Timing and the counts of draws run or loaded differ between any two runs; nothing else may.
TIMING = {"wall_time_s", "compile_time_s", "run_time_s", "draws_per_second", "draws_run", "draws_resumed"}

# SIGKILL right after the n-th chunk reached the disk: the harshest stop, at a known point.
KILLED_AFTER = """
import os, signal, sys
from rise_jax.batch import chunk_store
save, count = chunk_store.ChunkStore.save, [0]
def killing_save(self, *args, **kwargs):
    save(self, *args, **kwargs)
    count[0] += 1
    if count[0] == int(os.environ["KILL_AFTER_CHUNKS"]):
        os.kill(os.getpid(), signal.SIGKILL)
chunk_store.ChunkStore.save = killing_save
from rise_jax.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


def _without_timing(doc):
    if isinstance(doc, dict):
        return {k: _without_timing(v) for k, v in doc.items() if k not in TIMING}
    return doc


def _summary(out):
    return json.loads((out / "summary.json").read_text())


def _rows(out):
    with open(out / "draws.csv", newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("mc_full")
    assert main([*COMMON, "--target-failure-rate", "0.01", "--out", str(out)]) == 0
    return out


def test_a_run_killed_after_two_chunks_resumes_to_the_uninterrupted_files(uninterrupted, tmp_path, capsys):
    out = tmp_path / "killed"
    # One CPU device, as in this test process: the same compiled program, so bit-equal results.
    env = dict(os.environ, KILL_AFTER_CHUNKS="2", RISE_JAX_CPU_DEVICES="1")
    argv = [*COMMON, "--target-failure-rate", "0.01", "--out", str(out)]
    killed = subprocess.run([sys.executable, "-c", KILLED_AFTER, *argv], env=env, capture_output=True, text=True,
                            timeout=600)  # fmt: skip
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert sorted(p.name for p in (out / "chunks" / "rise").glob("*.npz")) == ["0000000000.npz", "0000000004.npz"]
    assert not (out / "summary.json").exists()
    assert len(_rows(out)) == 2 * CHUNK  # draws.csv was appended chunk by chunk
    # Without --resume the folder is refused, and the message offers --resume.
    code, _, err = run_cli(main, argv, capsys)
    assert code == 2 and "--resume" in err and len(err.strip().splitlines()) == 1

    code, printed, err = run_cli(main, [*argv, "--resume"], capsys)
    assert code == 0, err
    assert "resuming" in err
    assert (out / "draws.csv").read_bytes() == (uninterrupted / "draws.csv").read_bytes()
    resumed, full = _summary(out), _summary(uninterrupted)
    assert _without_timing(resumed) == _without_timing(full)
    assert resumed["draws_resumed"] == 2 * CHUNK and resumed["draws_run"] == N_DRAWS - 2 * CHUNK
    assert full["draws_resumed"] == 0 and full["draws_run"] == N_DRAWS
    assert "failure rate <=" in printed


def test_resume_refuses_the_chunks_of_another_run(uninterrupted, tmp_path, capsys):
    out = tmp_path / "other"
    argv = [*COMMON, "--draws", "4", "--out", str(out)]
    assert run_cli(main, argv, capsys)[0] == 0
    code, _, err = run_cli(main, [*argv, "--seed", "7", "--resume"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "belong to another run" in err and "seed: 42 then, 7 now" in err
    code, _, err = run_cli(main, [*argv, "--resume", "--force"], capsys)
    assert code == 2 and "contradict" in err


def test_first_draw_runs_a_slice_of_the_same_draws(uninterrupted, tmp_path, capsys):
    out = tmp_path / "slice"
    code, _, err = run_cli(main, [*COMMON, "--first-draw", "4", "--draws", "8", "--out", str(out)], capsys)
    assert code == 0, err
    full = {r["draw"]: r for r in _rows(uninterrupted)}
    part = _rows(out)
    assert [r["draw"] for r in part] == [str(i) for i in range(4, 12)]
    for row in part:
        assert row == full[row["draw"]]
    assert _summary(out)["first_draw"] == 4


def test_the_rare_event_view_in_the_summary(uninterrupted):
    block = _summary(uninterrupted)
    rare = block["rare_events"]
    failures = N_DRAWS - block["successes"]
    assert rare["failures"] == failures and rare["draws"] == N_DRAWS
    assert rare["failure_upper_bound"] == pytest.approx(failure_upper_bound(failures, N_DRAWS, 0.95))
    assert rare["target"] == {"failure_rate": 0.01, "clean_draws_needed": clean_draws_needed(0.01), "shown": False}
    tool = rare["tail"]["final_rms_ee_error_norm_m"]
    values = np.array([float(r["final_rms_ee_error_norm_m"]) for r in _rows(uninterrupted)])
    # 12 draws: p99 is the largest; its interval has no upper end (too few draws for this tail)
    assert tool["p99"]["value"] == pytest.approx(values.max()) and tool["p99"]["ci"][1] is None
    assert set(rare["tail"]) == {"final_rms_com_estimate_error_norm_m", "final_rms_ee_error_norm_m",
                                 "final_rms_position_error_norm_m"}  # fmt: skip


@pytest.mark.parametrize("argv, needle", [
    (["--first-draw", "-1"], "--first-draw"),
    (["--first-draw", "4294967290"], "--first-draw"),
    (["--target-failure-rate", "0"], "--target-failure-rate"),
    (["--target-failure-rate", "1.5"], "--target-failure-rate"),
])  # fmt: skip
def test_bad_stream_flags_exit_2_with_one_line(tmp_path, capsys, argv, needle):
    code, _, err = run_cli(main, [*COMMON, *argv, "--out", str(tmp_path / "bad")], capsys)
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bad").exists()


def test_a_chunk_cut_short_is_run_again_and_a_damaged_one_is_one_line(uninterrupted, tmp_path, capsys):
    out = tmp_path / "damaged"
    argv = [*COMMON, "--target-failure-rate", "0.01", "--out", str(out)]
    assert run_cli(main, argv, capsys)[0] == 0
    chunk = out / "chunks" / "rise" / "0000000004.npz"
    chunk.write_bytes(chunk.read_bytes()[:100])  # cut short: no zip directory, so not done
    code, _, err = run_cli(main, [*argv, "--resume"], capsys)
    assert code == 0, err
    assert (out / "draws.csv").read_bytes() == (uninterrupted / "draws.csv").read_bytes()
    assert _summary(out)["draws_run"] == CHUNK
    data = bytearray(chunk.read_bytes())
    data[40:400] = bytes(360)  # zeros inside the file: its directory is intact, its data is not
    chunk.write_bytes(bytes(data))
    code, _, err = run_cli(main, [*argv, "--resume"], capsys)
    # one error line (after the inputs' warnings, which the run printed when it started)
    assert code == 2 and err.count("error:") == 1
    line = err.strip().splitlines()[-1]
    assert "cannot be read" in line and "0000000004.npz" in line and "--resume" in line
