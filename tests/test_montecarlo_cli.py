"""`rise-jax montecarlo`: outputs, several controllers on one plot, exit-2 errors."""

import csv
import json

import jax
import matplotlib.image
import numpy as np
import pytest
from cli_helpers import run_cli, write_file

import rise_jax
from rise_jax.controllers.gains import default_gains
from rise_jax.cli.main import main
from rise_jax.reports.montecarlo_report import HISTOGRAM
from rise_jax.scenarios.references import paper_scenario
from rise_jax.batch.statistics import clopper_pearson
from rise_jax.batch.uncertainty import UncertaintySpec, make_batch_sampler

# Same settings as tests/test_montecarlo.py.
DURATION, CHUNK, N_DRAWS, SEED = 0.3, 4, 6, 42
COMMON = ["--scenario", "2", "--duration", str(DURATION), "--draws", str(N_DRAWS), "--chunk", str(CHUNK),
          "--seed", str(SEED), "--com-offset", "0.005", "--disturbance-amplitude", "0.2",
          "--disturbance-phase", "0.3"]  # fmt: skip


def _run(argv, capsys):
    return run_cli(main, argv, capsys)


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def two_controllers(tmp_path_factory):
    """One run of rise and dob on the same 6 draws (module-scoped: two compiles)."""
    out = tmp_path_factory.mktemp("mc2")
    code = main(["montecarlo", *COMMON, "--controller", "rise,dob", "--tol-position", "0.01", "--out", str(out)])
    return code, out


def test_writes_summary_csv_and_side_by_side_histograms(two_controllers):
    code, out = two_controllers
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["draws"] == N_DRAWS and set(summary["controllers"]) == {"rise", "dob"}
    assert summary["settings"]["uncertainty"]["distribution"] == "uniform"
    assert summary["settings"]["dtype"] == "float64" and summary["settings"]["seed"] == SEED
    assert summary["settings"]["control"]["sign"] == "exact" and "attitude_reference" in summary["settings"]["control"]
    assert summary["controllers"]["dob"]["gains"]["K_fp"] == [float(v) for v in default_gains("dob")["K_fp"]]
    rows = _rows(out / "draws.csv")
    assert len(rows) == 2 * N_DRAWS
    by = {c: [r for r in rows if r["controller"] == c] for c in ("rise", "dob")}
    for controller, block in summary["controllers"].items():
        mine = by[controller]
        for key in ("draws", "successes", "success_rate", "success_ci", "confidence", "metrics",
                    "wall_time_s", "draws_per_second", "tolerances", "status_counts"):  # fmt: skip
            assert key in block, key
        ok = [r for r in mine if r["status"] == "ok"]
        assert block["successes"] == len(ok)
        assert block["success_ci"] == pytest.approx(list(clopper_pearson(len(ok), N_DRAWS)))
        final = [float(r["final_rms_position_error_norm_m"]) for r in ok]
        stats = block["metrics"]["final_rms_position_error_norm_m"]
        assert stats["median"] == pytest.approx(np.median(final)) and stats["max"] == pytest.approx(max(final))
        assert stats["p95"] == pytest.approx(np.percentile(final, 95))
        within = block["tolerances"]["final_rms_position_error_norm_m"]
        assert within["successes"] == sum(f <= 0.01 for f in final)
        assert block["draws_per_second"] > 0 and block["wall_time_s"] > 0
    # Both controllers saw the same plants (paired draws), and those are the sampler's draws.
    _, nominal = rise_jax.paper_model()
    spec = UncertaintySpec("uniform", 0.3, com_offset=0.005, disturbance_amplitude=0.2, disturbance_phase=0.3)
    draws = make_batch_sampler(nominal, paper_scenario(2).disturbance, spec)(jax.random.PRNGKey(SEED), np.arange(6))
    for a, b in zip(by["rise"], by["dob"]):
        assert a["link1_mass_kg"] == b["link1_mass_kg"] and a["base_inertia_yy_kgm2"] == b["base_inertia_yy_kgm2"]
    np.testing.assert_array_equal(
        [float(r["link1_mass_kg"]) for r in by["rise"]], np.asarray(draws.params.link_mass)[:, 0]
    )
    assert "disturbance_x_term1_amplitude" in rows[0]
    # One figure with a panel per controller, side by side (wider than tall).
    image = matplotlib.image.imread(out / HISTOGRAM)
    assert image.shape[1] > 1.8 * image.shape[0]


def test_single_controller_summary_has_the_keys_at_top_level(tmp_path, capsys):
    out = tmp_path / "mc1"
    code, stdout, err = _run(["montecarlo", *COMMON, "--controller", "rise", "--confidence", "0.9", "--out", str(out)],
                             capsys)  # fmt: skip
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in ("draws", "successes", "success_rate", "success_ci", "confidence", "wall_time_s", "draws_per_second"):
        assert key in summary, key
    for stat in ("mean", "median", "p95", "max"):
        assert summary["metrics"]["final_rms_position_error_norm_m"][stat] is not None
    assert summary["confidence"] == 0.9 and summary["success_ci"] == summary["controllers"]["rise"]["success_ci"]
    assert len(_rows(out / "draws.csv")) == N_DRAWS
    # Progress: one line per chunk (2 chunks of 4 for 6 draws) on stderr; the result on stdout.
    progress = [line for line in err.splitlines() if "chunk" in line]
    assert len(progress) == 2 and "chunk 2/2" in progress[-1] and "6/6 draws" in progress[-1]
    assert "rise: " in stdout and "ok" in stdout


_bad_file = write_file


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--draws", "0"], "--draws"),
        (["--draws", "-5"], "--draws"),
        (["--draws", "ten"], "whole number"),
        (["--uncertainty", "-0.1"], "--uncertainty"),
        (["--uncertainty", "inf"], "--uncertainty"),
        (["--uncertainty", "nan"], "--uncertainty"),
        (["--uncertainty", "1.0"], "[0, 1)"),
        (["--uncertainty", "1.5", "--distribution", "uniform"], "--uncertainty"),
        (["--uncertainty", "0.2", "--distribution", "scale", "--com-offset", "1e308"], "--com-offset"),
        (["--distribution", "lognormal"], "invalid choice"),
        (["--controller", "pid"], "unknown controller 'pid'"),
        (["--controller", "rise,lqr"], "unknown controller 'lqr'"),
        (["--controller", "rise,rise"], "twice"),
        (["--gains", "/nonexistent/gains.json"], "no such gains file"),
        (["--controller", "rise,dob", "--gains", "/nonexistent/gains.json"], "one per controller"),
        (["--scenario", "/nonexistent/scenario.toml"], "no such scenario file"),
        (["--scenario", ""], "--scenario is empty"),
        (["--model", "/nonexistent/model.toml"], "no such model file"),
        (["--tol-position", "inf"], "--tol-position"),
        (["--dt", "inf"], "--dt"),
        (["--dt", "10"], "at most 0.1 s"),
        (["--dt", "0.1", "--duration", "0.05"], "shorter than one control period"),
        (["--duration", "0.0001"], "shorter than one control period"),
        (["--control-every", "1000"], "control period"),
        (["--control-every", "50", "--duration", "0.01"], "shorter than one control period"),
        (["--duration", "inf"], "--duration"),
        (["--filter-wn", "inf"], "--filter-wn"),
        (["--dt", "1e-300"], "too many"),
        (["--eps", "inf"], "--eps"),
        (["--max-position-error", "0"], "--max-position-error"),
        (["--chunk", "0"], "--chunk"),
        (["--confidence", "1.0"], "--confidence"),
        (["--tol-position", "-0.01"], "--tol-position"),
        (["--com-offset", "-0.01"], "--com-offset"),
        (["--seed", "-1"], "--seed"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, extra, needle):
    code, _, err = _run(["montecarlo", "--draws", "3", "--out", str(tmp_path / "o"), *extra], capsys)
    assert code == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert needle in lines[0], lines[0]
    assert not (tmp_path / "o").exists()


def test_bad_gains_and_scenario_content(tmp_path, capsys):
    gains = _bad_file(tmp_path, "g.json", json.dumps({"controller": "rise", "K_up": [1.0]}))
    code, _, err = _run(["montecarlo", "--draws", "3", "--gains", gains, "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "missing entries" in err and len(err.strip().splitlines()) == 1
    wrong = _bad_file(tmp_path, "dob.json", json.dumps({"controller": "dob"}))
    code, _, err = _run(["montecarlo", "--draws", "3", "--gains", wrong, "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "'dob'" in err and len(err.strip().splitlines()) == 1
    scenario = _bad_file(tmp_path, "s.toml", "[reference.joint9]\noffset = 1.0\n")
    code, _, err = _run(["montecarlo", "--draws", "3", "--scenario", scenario, "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "joint9" in err and len(err.strip().splitlines()) == 1
    binary = tmp_path / "s.bin"
    binary.write_bytes(b"\xff\xfe\x00")
    code, _, err = _run(["montecarlo", "--draws", "3", "--scenario", str(binary), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_montecarlo_report_runs_end_to_end(tmp_path):
    """experiments/montecarlo_report.py on a tiny problem: precision check, main run, report.md."""
    from experiments.montecarlo_report import main as report_main

    out = tmp_path / "report"
    argv = ["--controllers", "asmc", "--draws", "3", "--chunk", "2", "--duration", "0.2", "--check-precision", "2"]
    assert report_main([*argv, "--out", str(out)]) == 0
    text = (out / "report.md").read_text()
    assert "| asmc | " in text and "float32 vs float64" in text
    precision = json.loads((out / "precision_check.json").read_text())
    assert precision["asmc"]["draws"] == 2 and precision["asmc"]["same_status"] == 2
    assert json.loads((out / "run" / "summary.json").read_text())["draws"] == 3
