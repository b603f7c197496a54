"""The tuning headline: Adam against CMA-ES, TPE and random search at one budget, then the
tuned gains against Table I on independent Monte Carlo draws.

Every step is a ``rise-jax`` command (printed before it runs, so each number in the
output can be reproduced on its own); a step whose output folder already holds its result
is not run again, so the script can be resumed or re-aggregated.

    python -m experiments.tuning_headline --out results/headline

1. ``rise-jax tune`` for RISE with --method adam, cmaes, tpe and random: scenario 2, the
   same 8 training draws per step (per-body uniform +-30 %), the same 32 held-out draws,
   actuator limits on, 15 s, from ``rise_hand_tuned.json``; the budget is
   ``--iterations x 8`` rollouts for every method. DOB and ASMC are tuned by the same
   Adam command from their shipped gains.
2. Back-off: the Adam gains sit close to where a few draws in a hundred fail. The gains
   g(a) = g_start^(1 - a) g_tuned^a (log-gain space, g_start: the tuner's starting point
   after its control-rate restoration) for a in BACKOFF are scored on ``--mc-draws``
   VALIDATION draws (``--seed 11``); the largest a with every draw successful becomes
   ``rise_tuned.json``.
3. ``rise-jax montecarlo`` with the exact sign, saturation on, on TEST draws no tuner or
   back-off saw (``--seed 7``): every gain set on scenario 2, RISE also on the figure-eight.
4. RISE (Table I, Adam, rise_tuned.json) on ``--mc-draws`` held-out trajectories of the
   default scenario family, each with its own per-body plant (the tuner's held-out report).
5. ``table.md`` (the tables), ``curves.png`` (best held-out cost against rollouts and
   against wall-clock seconds) and ``rise_tuned.json``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

GAINS = Path("rise_jax/data/gains")
METHODS = ("adam", "cmaes", "tpe", "random")
SCENARIOS = {"2": "2", "figure_eight": "rise_jax/data/scenarios/figure_eight.toml"}  # name -> --scenario
BACKOFF = (1.0, 0.85, 0.7, 0.5)


def run(argv: list[str], done: Path) -> None:
    """Run ``rise-jax ARGV`` unless ``done`` exists; print the command either way.

    A folder left by an interrupted run (no ``done``) is overwritten (``--force``).
    """
    line = "rise-jax " + " ".join(argv)
    if done.exists():
        print(f"[have] {line}", flush=True)
        return
    if done.parent.exists():
        argv = [*argv, "--force"]
    print(f"[run]  {line}", flush=True)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "rise_jax.cli.main", *argv], check=True)
    print(f"       {time.perf_counter() - start:.0f} s", flush=True)


def tune_argv(controller: str, method: str, out: Path, iterations: int, draws: int = 8, heldout: int = 32,
              extra: tuple = ()) -> list[str]:  # fmt: skip
    argv = ["tune", "--controller", controller, "--scenario", "2", "--draws", str(draws), "--heldout-draws", str(heldout),
            "--iterations", str(iterations), "--eval-every", "5", "--method", method, *extra, "--out", str(out)]  # fmt: skip
    if controller == "rise":
        argv += ["--gains", str(GAINS / "rise_hand_tuned.json"), "--enforce-theorem2"]
    return argv


def history(folder: Path) -> list[dict]:
    with open(folder / "history.csv") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def first_reaching(rows: list[dict], cost: float, key: str):
    """The first ``key`` (rollouts or wall_time_s) at which the best held-out cost is <= ``cost``."""
    for row in rows:
        if row["best_heldout_cost"] <= cost:
            return row[key]
    return None


def step_cost(rows: list[dict]) -> dict:
    """Adam's steady step against the forward pass of the same 8-draw batch, from history.csv.

    Adam: the median lap of iterations without a held-out evaluation. CMA-ES: every
    generation scores 8 candidates on 8 draws and evaluates 32 held-out draws, i.e. 12
    forward batches of 8 draws, so one forward batch is the median generation lap / 12.
    The first lap of each run (compiles) is left out.
    """
    def laps(h, evaluated):
        return [b["wall_time_s"] - a["wall_time_s"] for a, b in zip(h[1:], h[2:]) if math.isnan(b["heldout_cost"]) != evaluated]

    by_method = {r["method"]: r["history"] for r in rows}
    step = float(np.median(laps(by_method["adam"], evaluated=False)))
    forward = float(np.median(laps(by_method["cmaes"], evaluated=True))) / 12.0
    return {"adam_step_s": step, "forward_batch_s": forward, "ratio": step / forward}


def method_rows(tunes: Path) -> list[dict]:
    rows = []
    for method in METHODS:
        folder = tunes / f"rise_{method}"
        report = json.loads((folder / "report.json").read_text())
        rows.append({"method": method, "report": report, "history": history(folder)})
    best_baseline = min(r["report"]["tuned"]["mean_cost"] for r in rows if r["method"] != "adam")
    for r in rows:
        r["rollouts_to_best_baseline"] = first_reaching(r["history"], best_baseline, "rollouts")
        r["seconds_to_best_baseline"] = first_reaching(r["history"], best_baseline, "wall_time_s")
    return rows, best_baseline


def mm(block: dict, name: str, stat: str) -> str:
    value = block["metrics"][name][stat]
    return "n/a" if value is None else f"{1e3 * value:.3g}"


def montecarlo_table(mc: Path, sets: list[tuple[str, str, str, str]]) -> list[str]:
    lines = [
        "| scenario | gains | ok / draws | 95 % CI | controllable median [mm] | controllable p95 [mm] "
        "| true-CoM median [mm] | offset floor median [mm] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for scenario in SCENARIOS:
        for name, slug, _, _ in sets:
            path = mc / scenario / slug / "summary.json"
            if not path.exists():
                continue
            block = json.loads(path.read_text())
            low, high = block["success_ci"]
            lines.append(
                f"| {scenario} | {name} | {block['successes']} / {block['draws']} | [{low:.3f}, {high:.3f}] "
                f"| {mm(block, 'final_rms_com_estimate_error_norm_m', 'median')} "
                f"| {mm(block, 'final_rms_com_estimate_error_norm_m', 'p95')} "
                f"| {mm(block, 'final_rms_position_error_norm_m', 'median')} "
                f"| {mm(block, 'final_rms_com_offset_norm_m', 'median')} |"
            )
    return lines


def family_report(gains_path: str, draws: int, done: Path) -> dict:
    """RISE on ``draws`` held-out trajectories of the default scenario family (each with its
    own per-body plant), exact sign, saturation on, 15 s: the tuner's held-out report."""
    if done.exists():
        print(f"[have] family evaluation of {gains_path}", flush=True)
        return json.loads(done.read_text())
    print(f"[run]  family evaluation of {gains_path}: {draws} draws", flush=True)
    import jax

    jax.config.update("jax_enable_x64", True)
    from experiments.family_under_profile import evaluate  # jax and the project load only when a step runs

    report = evaluate(gains_path, "ideal", draws, seed=7, filter_control={})
    done.parent.mkdir(parents=True, exist_ok=True)
    done.write_text(json.dumps(report, indent=2) + "\n")
    return report


def family_table(reports: dict) -> list[str]:
    lines = ["| gains (default family, held-out trajectories) | ok / draws | 95 % CI | controllable median [mm] "
             "| controllable p95 [mm] | true-CoM median [mm] | offset floor median [mm] |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip

    def m(r, key):
        return "n/a" if r[key] is None else f"{1e3 * r[key]:.3g}"

    for name, r in reports.items():
        low, high = r["success_ci"]
        ok = r["status_counts"]["ok"]
        lines.append(f"| {name} | {ok} / {r['draws']} | [{low:.3f}, {high:.3f}] "
                     f"| {m(r, 'median_final_rms_com_estimate_error_norm_m')} | {m(r, 'p95_final_rms_com_estimate_error_norm_m')} "
                     f"| {m(r, 'median_final_rms_position_error_norm_m')} | {m(r, 'median_final_rms_com_offset_norm_m')} |")  # fmt: skip
    return lines


def plot_curves(rows: list[dict], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for r in rows:
        h = r["history"]
        start = r["report"]["initial"]["mean_cost"]
        for ax, key in zip(axes, ("rollouts", "wall_time_s")):
            ax.step([0] + [row[key] for row in h], [start] + [row["best_heldout_cost"] for row in h],
                    where="post", label=r["method"])  # fmt: skip
    for ax, label in zip(axes, ("training rollouts", "wall-clock s (compile included)")):
        ax.set_xlabel(label)
        ax.set_ylabel("best held-out cost (32 draws, exact sign)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle("RISE on scenario 2, per-body +-30 %, 15 s, from rise_hand_tuned.json")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def backoff_gains(start: dict, tuned: dict, a: float) -> dict:
    """g_start^(1 - a) g_tuned^a, entry by entry (every gain is positive)."""
    return {k: np.exp((1 - a) * np.log(np.asarray(start[k], float)) + a * np.log(np.asarray(tuned[k], float))).tolist()
            for k in tuned if k != "controller"}  # fmt: skip


def montecarlo(scenario: str, controller: str, gains: str, draws: int, seed: int, folder: Path) -> dict:
    argv = ["montecarlo", "--scenario", SCENARIOS.get(scenario, scenario), "--controller", controller, "--gains", gains,
            "--draws", str(draws), "--saturate", "--seed", str(seed), "--out", str(folder)]  # fmt: skip
    run(argv, folder / "summary.json")
    return json.loads((folder / "summary.json").read_text())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="folder for every run and the tables")
    p.add_argument("--iterations", type=int, default=60, help="budget: iterations x 8 rollouts per method")
    p.add_argument("--mc-draws", type=int, default=500, help="Monte Carlo draws per gain set and scenario")
    args = p.parse_args(argv)
    out = Path(args.out)
    tunes, mc = out / "tune", out / "mc"
    for method in METHODS:
        folder = tunes / f"rise_{method}"
        run(tune_argv("rise", method, folder, args.iterations), folder / "report.json")
    for controller in ("dob", "asmc"):
        folder = tunes / f"{controller}_adam"
        run(tune_argv(controller, "adam", folder, args.iterations), folder / "report.json")
    # Back-off on validation draws (seed 11), never on the test draws (seed 7).
    tuned = json.loads((tunes / "rise_adam" / "gains.json").read_text())
    start = json.loads((tunes / "rise_adam" / "start_gains.json").read_text())
    chosen = None
    for a in BACKOFF:
        path = out / "backoff" / f"a{a:g}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"controller": "rise", **backoff_gains(start, tuned, a)}, indent=2) + "\n")
        block = montecarlo("2", "rise", str(path), args.mc_draws, 11, out / "backoff" / f"validation_a{a:g}")
        print(f"       back-off a = {a:g}: {block['successes']}/{block['draws']} ok on the validation draws", flush=True)
        if block["successes"] == block["draws"]:
            chosen = path
            break
    chosen = chosen or path  # none passed: the smallest a tried
    shipped = out / "rise_tuned.json"
    shipped.write_text(chosen.read_text())
    sets = [  # (label, folder, controller, gains file)
        ("rise Table I", "rise_table1", "rise", str(GAINS / "rise_table1.json")),
        ("rise hand-tuned", "rise_hand_tuned", "rise", str(GAINS / "rise_hand_tuned.json")),
        ("rise Adam", "rise_adam", "rise", str(tunes / "rise_adam" / "gains.json")),
        (f"rise_tuned.json (Adam, back-off a = {chosen.stem[1:]}, validated on seed 11)",
         "rise_tuned", "rise", str(shipped)),  # fmt: skip
        ("dob shipped", "dob", "dob", str(GAINS / "dob.json")),
        ("dob_tuned.json (Adam)", "dob_adam", "dob", str(tunes / "dob_adam" / "gains.json")),
        ("asmc shipped", "asmc", "asmc", str(GAINS / "asmc.json")),
        ("asmc_tuned.json (Adam)", "asmc_adam", "asmc", str(tunes / "asmc_adam" / "gains.json")),
    ]
    for scenario in SCENARIOS:
        for label, slug, controller, gains in sets:
            if scenario != "2" and slug not in ("rise_table1", "rise_adam", "rise_tuned"):
                continue  # the figure-eight checks the RISE result off its training trajectory
            montecarlo(scenario, controller, gains, args.mc_draws, 7, mc / scenario / slug)
    family = {label: family_report(gains, args.mc_draws, out / "family" / f"{slug}.json")
              for label, slug, controller, gains in sets if slug in ("rise_table1", "rise_adam", "rise_tuned")}  # fmt: skip
    rows, best_baseline = method_rows(tunes)
    lines = [
        f"Best held-out cost of the derivative-free baselines: {best_baseline:.4g}.",
        "",
        "| method | initial → best held-out cost | best at rollouts | rollouts used | wall [s] "
        "| rollouts to the best baseline's cost | seconds to it |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        rep, h = r["report"], r["history"]
        best_row = min(h, key=lambda row: row["best_heldout_cost"] if math.isfinite(row["best_heldout_cost"]) else math.inf)
        reach_r, reach_s = r["rollouts_to_best_baseline"], r["seconds_to_best_baseline"]
        lines.append(
            f"| {r['method']} | {rep['initial']['mean_cost']:.4g} → {rep['tuned']['mean_cost']:.4g} "
            f"| {int(first_reaching(h, best_row['best_heldout_cost'], 'rollouts'))} | {rep['rollouts_used']} "
            f"| {rep['wall_time_s']:.0f} | {'-' if reach_r is None else int(reach_r)} "
            f"| {'-' if reach_s is None else f'{reach_s:.0f}'} |"
        )
    cost = step_cost(rows)
    lines += ["", f"Adam step {cost['adam_step_s']:.2f} s against a forward batch of the same 8 draws "
              f"{cost['forward_batch_s']:.2f} s: ratio {cost['ratio']:.1f}.", "", *montecarlo_table(mc, sets), "", *family_table(family)]
    (out / "table.md").write_text("\n".join(lines) + "\n")
    plot_curves(rows, out / "curves.png")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
