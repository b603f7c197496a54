"""experiments/paper_figures.py, section V of the paper: Figs. 2-4 and the metrics table.

One full-length run (15 s, dt = 1 ms, masses and inertias x1.3, the paper's disturbance)
of RISE with Table I, DOB, ASMC and RISE with rise_hand_tuned.json (--rise-gains), shared
by the module. The cost is one compile per controller (the scenarios and gain sets share
it) plus ~2 s per rollout. The files are checked for existence; the numbers are
recomputed from the recorded trajectories the figures are drawn from and checked
against the paper's claims and against the table docs/results.md publishes.
"""

import contextlib
import io
import math
from importlib import resources

import numpy as np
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
DURATION, WINDOW, DT = 15.0, 5.0, 1e-3
HAND = "rise-rise_hand_tuned"
RUNS = ("rise", "dob", "asmc", HAND)


@pytest.fixture(scope="module")
def figures(tmp_path_factory):
    """(out folder, {(scenario, run key): RunResult}, printed text) of one full run of main()."""
    out = tmp_path_factory.mktemp("figs")
    hand_tuned = resources.files("rise_jax.data") / "gains" / "rise_hand_tuned.json"
    captured = []
    original = paper_figures.run_all

    def spy(*args, **kwargs):
        results = original(*args, **kwargs)
        captured.extend(results)
        return results

    printed = io.StringIO()
    with pytest.MonkeyPatch.context() as mp, resources.as_file(hand_tuned) as path:
        mp.setattr(paper_figures, "run_all", spy)
        with contextlib.redirect_stdout(printed):
            code = paper_figures.main(["--out", str(out), "--duration", str(DURATION), "--rise-gains", str(path)])
    assert code == 0
    return out, {(r.scenario, r.spec.key): r for r in captured}, printed.getvalue()


def _final_rms(result, columns):
    """Final-5-s RMS of (recorded) errors; columns: "com" (x, y, z), "attitude" or "joints"."""
    tr = result.trajectory
    t = np.asarray(tr.t)
    final = t >= DURATION - WINDOW - 0.5 * DT
    if columns == "com":
        e = np.asarray(tr.com) - np.asarray(tr.com_desired)
    elif columns == "attitude":
        e = np.asarray(tr.q)[:, 3:6] - np.asarray(tr.q_f_desired)[:, 1:4]
    else:
        e = np.asarray(tr.q)[:, 6:] - np.asarray(tr.q_f_desired)[:, 4:]
    return np.sqrt(np.mean(e[final] ** 2, axis=0)), np.sqrt(np.mean(e[t < WINDOW] ** 2, axis=0))


def test_files_and_table(figures):
    out, results, printed = figures
    assert set(results) == {(s, k) for s in (1, 2) for k in RUNS}
    for name in FILES:
        path = out / name
        assert path.is_file(), f"{name} not written"
        if name.endswith(".png"):
            assert path.stat().st_size > 1024 and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import json

    assert set(json.loads((out / "metrics.json").read_text())) == {f"scenario{s}/{k}" for s, k in results}
    table = (out / "metrics_table.md").read_text()
    for label in ("RISE", "DOB", "ASMC", "RISE (rise_hand_tuned)"):
        assert f"| {label} |" in table
    assert printed.count("wall") >= len(results) and "| scenario |" in printed


def test_every_run_completes_with_positive_thrust(figures):
    """The paper: "a uniformly positive total thrust T is obtained in both scenarios"."""
    _, results, _ = figures
    for key, r in results.items():
        tr = r.trajectory
        assert len(tr.t) == round(DURATION / DT), key  # not cut at a failure
        np.testing.assert_allclose(tr.t, DT * np.arange(len(tr.t)), atol=1e-9)
        assert np.all(np.asarray(tr.u)[:, 0] > 0), key


def test_references_are_the_papers_scenarios(figures):
    """Scenario 1 regulates p_d = 0, scenario 2 follows the unit circle; theta_d = pi/4 [cos; sin](pi t / 5)."""
    _, results, _ = figures
    w = math.pi / 5
    for (scenario, _), r in results.items():
        t = np.asarray(r.trajectory.t)
        circle = np.stack([np.cos(w * t), np.sin(w * t), 0 * t], axis=1)
        np.testing.assert_allclose(r.trajectory.com_desired, circle if scenario == 2 else 0 * circle, atol=1e-12)
        joints = np.stack([np.pi / 4 * np.cos(w * t), np.pi / 4 * np.sin(w * t)], axis=1)
        np.testing.assert_allclose(np.asarray(r.trajectory.q_f_desired)[:, 4:], joints, atol=1e-12)


# docs/results.md, "The paper's comparison": final-5-s RMS per axis, CoM x / y / z [mm],
# attitude roll / pitch / yaw [mrad], joints [mrad], as printed there.
DOCUMENTED = {
    (1, "rise"): ("9.99 9.84 0.0035", "0.30 0.14 0.26", "10.2 0.03"),
    (1, "dob"): ("0.61 0.58 1e-10", "0.05 0.05 0.02", "0.09 0.26"),
    (1, "asmc"): ("0.80 0.80 0.06", "0.79 0.44 0.03", "1.13 0.18"),
    (1, HAND): ("1.90 1.90 0.0035", "0.03 0.03 0.02", "0.05 0.009"),
    (2, "rise"): ("10.8 10.6 0.0034", "0.27 0.16 0.25", "10.1 0.03"),
    (2, "dob"): ("0.63 0.60 2e-6", "0.09 0.07 0.02", "0.09 0.26"),
    (2, "asmc"): ("0.99 1.08 0.06", "0.77 0.43 0.02", "1.17 0.18"),
    (2, HAND): ("2.04 2.04 0.0034", "0.03 0.02 0.02", "0.07 0.009"),
}


def _matches(value, printed: str) -> bool:
    """value (mm or mrad) rounds to ``printed``: within 0.6 of its last digit ("2e-6": below 10x it)."""
    if "e" in printed:
        return abs(value) < 10 * float(printed)
    decimals = len(printed.split(".")[1]) if "." in printed else 0
    return abs(value - float(printed)) <= 0.6 * 10.0**-decimals


def test_table_published_in_the_docs(figures):
    _, results, _ = figures
    for key, documented in DOCUMENTED.items():
        for columns, printed in zip(("com", "attitude", "joints"), documented):
            values = 1e3 * _final_rms(results[key], columns)[0]
            for value, text in zip(values, printed.split()):
                assert _matches(value, text), (key, columns, values, printed)


def test_claims(figures):
    """What section V claims and what docs/results.md reports about it, per scenario:

    * RISE (hand-tuned) has the smallest final roll / pitch and joint errors of the three;
    * RISE (both gain sets) converges on z far below ASMC; DOB is below both on the CoM x-y;
    * Table I leaves joint 1 at ~10 mrad (it violates Theorem 2 there); on scenario 2 the
      hand-tuned gains reduce pitch and joint 1 at least tenfold from the first 5 s to the last.
    """
    _, results, _ = figures
    for s in (1, 2):
        final = {k: {c: _final_rms(results[(s, k)], c)[0] for c in ("com", "attitude", "joints")} for k in RUNS}
        for base in ("dob", "asmc"):
            assert np.all(final[HAND]["attitude"][:2] < final[base]["attitude"][:2]), (s, base)
            assert np.all(final[HAND]["joints"] < final[base]["joints"]), (s, base)
        for rise in ("rise", HAND):
            assert final[rise]["com"][2] < 1e-5 and final[rise]["com"][2] < 0.1 * final["asmc"]["com"][2]
            assert np.all(final["dob"]["com"][:2] < final[rise]["com"][:2])
        assert final["rise"]["joints"][0] > 5e-3
    first_att = _final_rms(results[(2, HAND)], "attitude")[1]
    first_joint = _final_rms(results[(2, HAND)], "joints")[1]
    last_att = _final_rms(results[(2, HAND)], "attitude")[0]
    last_joint = _final_rms(results[(2, HAND)], "joints")[0]
    assert last_att[1] < 0.1 * first_att[1] and last_joint[0] < 0.1 * first_joint[0]
