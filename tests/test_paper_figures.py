"""Smoke test of experiments/paper_figures.py: a 0.2 s run of every controller on both scenarios.

The cost is one jit compile per controller (the two scenarios share it).
"""

import csv
import json

import pytest

from experiments import paper_figures

FILES = (
    "fig2_scenario1_errors.png",
    "fig3_scenario2_errors.png",
    "fig4_trajectories.png",
    "metrics_table.md",
    "metrics_table.csv",
    "metrics.json",
)


def test_paper_figures_short_run(tmp_path, capsys):
    out = tmp_path / "figs"
    assert paper_figures.main(["--out", str(out), "--duration", "0.2"]) == 0

    for name in FILES:
        path = out / name
        assert path.is_file(), f"{name} not written"
        size = path.stat().st_size
        assert size > (1024 if name.endswith(".png") else 0), f"{name} too small ({size} bytes)"
        if name.endswith(".png"):
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    metrics = json.loads((out / "metrics.json").read_text())
    expected = {f"scenario{s}/{c}" for s in (1, 2) for c in ("rise", "dob", "asmc")}
    assert set(metrics) == expected
    assert len(metrics) == 6
    for key, entry in metrics.items():
        assert entry["status"] == "ok", f"{key}: {entry['status']}"
        assert entry["min_thrust_N"] > 0

    with open(out / "metrics_table.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6
    assert {r["status"] for r in rows} == {"ok"}

    table = (out / "metrics_table.md").read_text()
    for label in ("RISE", "DOB", "ASMC"):
        assert f"| {label} |" in table

    printed = capsys.readouterr().out
    assert printed.count("wall") >= 6  # one progress line per run
    assert "| scenario |" in printed  # the table at the end


@pytest.mark.filterwarnings("ignore:gains violate Theorem 2")  # Table I itself does on the joints
def test_extra_rise_gains_rows(tmp_path):
    """--rise-gains adds 'RISE (<stem>)' rows; the RISE rollout is compiled once for both gain sets."""
    from rise_jax.gains import default_gains, save_gains

    gains_file = tmp_path / "tuned.json"
    save_gains(gains_file, "rise", {k: 1.1 * v for k, v in default_gains("rise").items()})
    out = tmp_path / "figs"
    argv = ["--out", str(out), "--duration", "0.2", "--controllers", "rise", "--rise-gains", str(gains_file)]
    assert paper_figures.main(argv) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"scenario1/rise", "scenario2/rise", "scenario1/rise-tuned", "scenario2/rise-tuned"}
    assert all(m["status"] == "ok" for m in metrics.values())
    assert "| RISE (tuned) |" in (out / "metrics_table.md").read_text()
    assert (out / "fig4_trajectories.png").stat().st_size > 1024
