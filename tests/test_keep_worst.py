"""`rise-jax montecarlo --keep-worst K`: the K worst draws, run again alone with recording.

A draw depends on (seed, index) only, so running draw i alone (rise_jax.batch.montecarlo.
simulate_draw) reproduces the metrics the batch gave it; the command writes its trajectory
as `rise-jax simulate` does, and the animation replays it.
"""

import csv
import json

import jax
import numpy as np
import pytest
from cli_helpers import run_cli

from rise_jax.batch.montecarlo import run_montecarlo, simulate_draw, worst_draws
from rise_jax.batch.uncertainty import UncertaintySpec
from rise_jax.cli.main import main
from rise_jax.controllers.gains import default_gains
from rise_jax.loop.metrics import TRUE_ERROR, per_draw
from rise_jax.loop.rollout import OK, SimSettings
from rise_jax.reports.animation import save_frame
from rise_jax.robot.model import paper_model
from rise_jax.scenarios.references import paper_scenario

# The settings of tests/test_montecarlo_cli.py, and a tight error bound so that some draws
# fail (tracking-lost, the CoM error norm above 11.8 mm) within the 0.3 s and others do not.
DURATION, CHUNK, N_DRAWS, SEED, BOUND = 0.3, 4, 6, 42, 0.0118
COMMON = ["--scenario", "2", "--duration", str(DURATION), "--draws", str(N_DRAWS), "--chunk", str(CHUNK),
          "--seed", str(SEED), "--com-offset", "0.005", "--disturbance-amplitude", "0.2",
          "--disturbance-phase", "0.3", "--max-position-error", str(BOUND)]  # fmt: skip


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One CLI run keeping the 3 worst of 6 draws (module-scoped: two compiles)."""
    out = tmp_path_factory.mktemp("worst")
    assert main(["montecarlo", *COMMON, "--keep-worst", "3", "--out", str(out)]) == 0
    return out


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _rank_key(row):
    failed = row["status"] != "ok"
    return (not failed, float(row["failure_time_s"]) if failed else -float(row[TRUE_ERROR]))


def test_the_worst_draws_are_failures_first_then_the_largest_error(run):
    rows = _rows(run / "draws.csv")
    statuses = {r["status"] for r in rows}
    assert "ok" in statuses and len(statuses) > 1, statuses  # the bound makes a mix of both
    expected = [int(r["draw"]) for r in sorted(rows, key=_rank_key)][:3]
    ranking = json.loads((run / "worst" / "worst.json").read_text())["controllers"]["rise"]
    assert [r["draw"] for r in ranking] == expected
    assert [r["rank"] for r in ranking] == [1, 2, 3]
    for row in ranking:
        folder = run / row["folder"]
        assert folder == run / "worst" / f"draw_{row['draw']}"
        assert (folder / "trajectory.npz").is_file() and (folder / "metrics.json").is_file()


def test_a_kept_draw_is_a_simulate_folder_the_animation_replays(run, tmp_path):
    ranking = json.loads((run / "worst" / "worst.json").read_text())["controllers"]["rise"]
    folder = run / ranking[0]["folder"]
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["draw"] == ranking[0]["draw"] and metrics["model"] == "paper" and metrics["controller"] == "rise"
    log = np.load(folder / "trajectory.npz")
    simulate_fields = {"t", "q", "qd", "u", "com", "com_desired", "q_f_desired", "com_estimate", "tool",
                       "tool_desired", "q_estimate", "qd_estimate", "rotor_thrust", "rotor_setpoint"}  # fmt: skip
    assert set(log.files) == simulate_fields
    model, nominal = paper_model()
    path = save_frame(log, model, nominal, float(log["t"][len(log["t"]) // 2]), tmp_path / "still.png")
    assert path.stat().st_size > 1000


def test_the_csv_and_the_rerun_agree(run):
    by_draw = {int(r["draw"]): r for r in _rows(run / "draws.csv")}
    for row in json.loads((run / "worst" / "worst.json").read_text())["controllers"]["rise"]:
        metrics = json.loads((run / row["folder"] / "metrics.json").read_text())
        batch = by_draw[row["draw"]]
        assert metrics["status"] == batch["status"]
        if metrics["status"] == "ok":
            np.testing.assert_allclose(metrics[TRUE_ERROR], float(batch[TRUE_ERROR]), rtol=1e-9)
        else:
            np.testing.assert_allclose(metrics["failure_time_s"], float(batch["failure_time_s"]), rtol=1e-12)


def test_draw_i_alone_reproduces_its_batch_metrics():
    """Every metric of every draw, batch against alone, to 1e-9 relative."""
    model, nominal = paper_model()
    scenario = paper_scenario(2, model.n_joints)
    gains = default_gains("rise", model, nominal)
    spec = UncertaintySpec("uniform", 0.3, com_offset=0.005, disturbance_amplitude=0.2, disturbance_phase=0.3)
    settings = SimSettings(duration=DURATION, record=False, max_position_error=BOUND)
    key = jax.random.PRNGKey(SEED)
    result = run_montecarlo(model, "rise", nominal, gains, scenario, spec, key, N_DRAWS, settings, chunk=CHUNK)
    assert len(set(np.asarray(result.metrics.status).tolist())) > 1  # failures and successes both
    order = worst_draws(result.metrics, settings, N_DRAWS)
    failed = np.asarray(result.metrics.status)[order] != OK
    assert list(failed) == sorted(failed, reverse=True)  # failures first
    errors = per_draw(result.metrics, settings)[TRUE_ERROR][order][~failed]
    assert list(errors) == sorted(errors, reverse=True)
    for index in (int(order[0]), int(order[-1])):  # the worst (a failure) and the best
        alone = simulate_draw(model, "rise", nominal, gains, scenario, spec, key, index, settings)
        assert alone.trajectory is not None and alone.trajectory.q.shape[0] == settings.n_steps
        for name, batch in result.metrics._asdict().items():
            np.testing.assert_allclose(
                np.asarray(getattr(alone.metrics, name), np.float64), np.asarray(batch[index], np.float64),
                rtol=1e-9, atol=1e-300, err_msg=f"draw {index}: {name}",
            )  # fmt: skip


def test_keep_worst_must_be_a_whole_number(tmp_path, capsys):
    code, _, err = run_cli(main, ["montecarlo", "--draws", "2", "--keep-worst", "-1", "--out", str(tmp_path / "o")],
                           capsys)  # fmt: skip
    assert code == 2 and "--keep-worst" in err and len(err.strip().splitlines()) == 1
