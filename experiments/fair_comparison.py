"""The fair version of the seed's comparison: RISE, DOB and ASMC at EQUAL tuning effort.

Each controller starts from its shipped gains (RISE: Table I; DOB / ASMC:
``rise_jax/data/gains/{dob,asmc}.json``) and is tuned by the same tuner (Adam on the
failure-aware smooth-sign loss, tuning/loss.py) with the same loss weights, the same
training draws (per-body uniform +-30 % masses and second moments, the scenario's
disturbance; fresh draws every iteration, the same stream for every controller), the
same rollout budget (iterations x draws) and saturation on. Best gains are kept by a
held-out set (exact sign), as ``rise-jax tune`` does; because that selection looks at
the held-out set, the final comparison uses a THIRD draw set (the test set, exact sign,
the same draws for every controller), so no controller's number is flattered by the
selection.

    python -m experiments.fair_comparison --out results/fair --duration 4 --draws 8 \
        --iterations 20 --heldout-draws 16 --test-draws 32 \
        --scenarios 2,experiments/scenarios/figure8_climb.toml

Writes, under --out:
    <scenario>/<controller>/{history.csv, best_gains.json, gains.json, summary.json}
    table.md, table.csv     one row per scenario x controller (test set), from every summary.json
    fair_comparison.png     per scenario: best held-out cost vs rollouts, and test-set final
                            RMS CoM error per draw (initial vs tuned)
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from experiments.tuning_comparison import add_tuning_arguments, build_problem, log, prepare_output
from rise_jax.controllers import CONTROLLERS

TEST_SEED_OFFSET = 10_000  # the test set is the held-out stream of seed + this: disjoint from training and held-out
TABLE_FIELDS = (
    "scenario", "controller", "initial_cost", "tuned_cost", "initial_success", "tuned_success",
    "initial_median_final_rms_mm", "tuned_median_final_rms_mm", "tuned_p95_final_rms_mm",
    "rollouts", "wall_s",
)  # fmt: skip


def scenario_label(name: str) -> str:
    return Path(name).stem if name.endswith(".toml") else name


def evaluate(tuner, gains) -> dict:
    """Held-out style report on ``tuner``'s held-out draws, plus the per-draw final RMS errors."""
    from tuning.optimize import heldout_report

    draws, keys, _ = tuner.heldout
    p = tuner.problem
    costs, m = tuner.evaluate_fn(gains, p.nominal, draws.params, p.scenario, draws.disturbance, keys)
    report = heldout_report(np.asarray(costs), m, p.settings)
    report["successes"] = int(np.sum(np.asarray(m.status) == 0))
    report["per_draw_final_rms_m"] = np.linalg.norm(np.asarray(m.final_rms_position_error), axis=-1).tolist()
    report["per_draw_ok"] = (np.asarray(m.status) == 0).tolist()
    return report


def run_one(scenario_name: str, controller: str, args, out: Path) -> dict:
    from rise_jax.controllers.gains import save_gains
    from tuning.optimize import RunFiles, TuneConfig, Tuner, run_tuning
    from tuning.parametrize import GainParametrization

    problem = build_problem(scenario_name, controller, args.duration, args.eps, args.checkpoint_every)
    problem.loss = replace(problem.loss, margin_weight=args.margin_weight)
    config = TuneConfig(
        method="adam", iterations=args.iterations, draws=args.draws, heldout_draws=args.heldout_draws,
        eval_every=args.eval_every, lr=args.lr, eps=args.eps, seed=args.seed, fresh_draws=not args.fixed_draws,
    )  # fmt: skip
    tuner = Tuner(problem, config, GainParametrization(controller, problem.initial_gains))
    test = tuner.with_config(seed=args.seed + TEST_SEED_OFFSET, heldout_draws=args.test_draws)
    label = scenario_label(scenario_name)
    log(f"=== {label} / {controller}: budget {config.iterations * config.draws} rollouts")
    heldout_initial = tuner.evaluate_heldout(problem.initial_gains)["mean_cost"]
    start = time.perf_counter()
    result = run_tuning(tuner, RunFiles(out, controller), log=log)
    wall = time.perf_counter() - start
    save_gains(out / "gains.json", controller, result["best_gains"])
    initial, tuned = evaluate(test, problem.initial_gains), evaluate(test, result["best_gains"])
    summary = {
        "scenario": label,
        "controller": controller,
        "rollouts": int(result["rollouts"]),
        "wall_s": wall,
        "best_iteration": int(result["best"]["iteration"]),
        "heldout_initial_cost": heldout_initial,
        "heldout_best_cost": float(result["best"]["cost"]),
        "curve": [[0, heldout_initial]] + [[int(r["rollouts"]), float(r["best_heldout_cost"])] for r in result["history"]],
        "test_initial": initial,
        "test_tuned": tuned,
        "settings": {"duration": problem.settings.duration, "final_window": problem.settings.final_window,
                     "saturate": problem.settings.saturate, "uncertainty": "uniform 0.3 per body"},
        "args": vars(args),
    }  # fmt: skip
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    log(f"--> {label}/{controller}: test cost {initial['mean_cost']:.4g} -> {tuned['mean_cost']:.4g}, "
        f"ok {initial['successes']}/{initial['draws']} -> {tuned['successes']}/{tuned['draws']}, {wall:.0f} s")  # fmt: skip
    return summary


def _success(report) -> str:
    lo, hi = report["success_ci"]
    return f"{report['successes']}/{report['draws']} [{lo:.2f}, {hi:.2f}]"


def table_rows(summaries) -> list[dict]:
    rows = []
    for s in summaries:
        i, t = s["test_initial"], s["test_tuned"]
        rows.append({
            "scenario": s["scenario"], "controller": s["controller"],
            "initial_cost": f"{i['mean_cost']:.4g}", "tuned_cost": f"{t['mean_cost']:.4g}",
            "initial_success": _success(i), "tuned_success": _success(t),
            "initial_median_final_rms_mm": f"{1e3 * i['median_final_rms_position_error_norm_m']:.2f}",
            "tuned_median_final_rms_mm": f"{1e3 * t['median_final_rms_position_error_norm_m']:.2f}",
            "tuned_p95_final_rms_mm": f"{1e3 * t['p95_final_rms_position_error_norm_m']:.2f}",
            "rollouts": str(s["rollouts"]), "wall_s": f"{s['wall_s']:.0f}",
        })  # fmt: skip
    return rows


def write_outputs(root: Path) -> list[dict]:
    summaries = [json.loads(p.read_text()) for p in sorted(root.glob("*/*/summary.json"))]
    if not summaries:
        return []
    order = {c: k for k, c in enumerate(CONTROLLERS)}
    summaries.sort(key=lambda s: (s["scenario"], order.get(s["controller"], 99)))
    rows = table_rows(summaries)
    with open(root / "table.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=TABLE_FIELDS)
        w.writeheader()
        w.writerows(rows)
    lines = ["| " + " | ".join(TABLE_FIELDS) + " |", "|" + "---|" * len(TABLE_FIELDS)]
    lines += ["| " + " | ".join(r[k] for k in TABLE_FIELDS) + " |" for r in rows]
    (root / "table.md").write_text(
        "Test set (exact sign; success = k/n [95 % Clopper-Pearson]); final RMS = CoM error norm over the final window.\n\n"
        + "\n".join(lines) + "\n"
    )  # fmt: skip
    plot(summaries, root / "fair_comparison.png")
    return summaries


def plot(summaries, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenarios = sorted({s["scenario"] for s in summaries})
    fig, axes = plt.subplots(len(scenarios), 2, figsize=(12, 4 * len(scenarios)), squeeze=False)
    for row, sc in zip(axes, scenarios):
        mine = [s for s in summaries if s["scenario"] == sc]
        # Failed draws have no (or a truncated) final window: drawn as x on a line above the rest.
        ok_errors = [e for s in mine for side in ("test_initial", "test_tuned")
                     for e, good in zip(s[side]["per_draw_final_rms_m"], s[side]["per_draw_ok"]) if good]  # fmt: skip
        fail_y = 2e3 * max(ok_errors) if ok_errors else 1.0
        for k, s in enumerate(mine):
            x, y = zip(*s["curve"])
            row[0].step(x, y, where="post", color=f"C{k}", label=s["controller"])
            for side, offset, alpha in (("test_initial", -0.15, 0.35), ("test_tuned", 0.15, 1.0)):
                rep = s[side]
                err = 1e3 * np.asarray(rep["per_draw_final_rms_m"])
                ok = np.asarray(rep["per_draw_ok"], dtype=bool)
                jitter = np.linspace(-0.06, 0.06, err.size)
                xs = k + offset + jitter
                row[1].scatter(xs[ok], err[ok], s=12, color=f"C{k}", alpha=alpha)
                row[1].scatter(xs[~ok], np.full((~ok).sum(), fail_y), s=18, marker="x", color="k", alpha=alpha)
        row[0].set_title(f"{sc}: best held-out cost (exact sign)")
        row[0].set_xlabel("training rollouts used")
        row[0].set_yscale("log")
        row[0].legend()
        row[0].grid(alpha=0.3)
        ticks = [f"{s['controller']}\ninitial | tuned\nok {s['test_initial']['successes']} | {s['test_tuned']['successes']}"
                 f" of {s['test_tuned']['draws']}" for s in mine]  # fmt: skip
        row[1].set_xticks(range(len(mine)), ticks)
        row[1].axhline(fail_y / 1.4, color="0.7", lw=0.8)
        row[1].set_yscale("log")
        row[1].set_ylabel("final-window RMS CoM error (mm); x (top) = failed")
        row[1].set_title(f"{sc}: test draws")
        row[1].grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    from rise_jax.batch.devices import use_cpu_cores

    use_cpu_cores()  # one JAX device per core; before any JAX work
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_tuning_arguments(
        p, duration=4.0, iterations=20, eval_every=4,
        scenarios="2,experiments/scenarios/figure8_climb.toml", controllers=",".join(CONTROLLERS),
    )  # fmt: skip
    p.add_argument("--test-draws", type=int, default=32)
    p.add_argument("--fixed-draws", action="store_true", help="one fixed training set instead of fresh draws")
    p.add_argument("--margin-weight", type=float, default=1.0, help="LossConfig.margin_weight (the same for every controller)")
    args = p.parse_args(argv)
    out = prepare_output(args)
    (out / "args.json").write_text(json.dumps(vars(args), indent=2) + "\n")
    for sc in args.scenarios.split(","):
        for ctrl in args.controllers.split(","):
            run_one(sc, ctrl, args, out / scenario_label(sc) / ctrl)
            write_outputs(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
