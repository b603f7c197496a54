"""Adam vs CMA-ES vs random search at the same rollout budget, on the same loss.

For each scenario and controller, one ``Tuner`` (one compiled held-out evaluation, one
compiled training loss) is reused by every method: the same uniform +-30 % uncertainty,
the same training draw stream, the same held-out draws (exact sign) and the same
settings (input saturation on; smooth sign of width ``--eps`` for Adam's gradients).
The budget of every method is ``iterations x draws`` rollouts.

    python -m experiments.tuning_comparison --out results/tuning/cmp \
        --duration 6 --draws 8 --iterations 30 --heldout-draws 16 --scenarios 2,figure_eight

Writes, under --out:
    <scenario>/<controller>/<method>/{history.csv, best_gains.json, gains.json, summary.json}
    table.csv, table.md            every summary.json found under --out (runs accumulate)
    best_heldout_vs_rollouts.png   best held-out cost vs rollouts, one panel per scenario
    eps_sweep/{eps_sweep.csv, eps_sweep.md}   with --eps-sweep
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

TABLE_FIELDS = (
    "scenario", "controller", "method", "rollout_budget", "rollouts_used",
    "initial_heldout_cost", "best_heldout_cost", "cost_ratio",
    "rollouts_to_beat_initial", "rollouts_to_half_initial",
    "initial_median_final_rms_mm", "tuned_median_final_rms_mm",
    "initial_final_rms_xyz_mm", "tuned_final_rms_xyz_mm",
    "initial_success", "tuned_success", "wall_s", "first_iter_s",
)  # fmt: skip


def log(msg):
    print(msg, flush=True)


def build_problem(scenario_name: str, controller: str, duration: float, eps: float, checkpoint_every: int):
    import jax

    jax.config.update("jax_enable_x64", True)
    from rise_jax.batch.uncertainty import UncertaintySpec
    from rise_jax.controllers import ControlSettings
    from rise_jax.controllers.gains import default_gains
    from rise_jax.loop.rollout import SimSettings
    from rise_jax.robot.model import paper_model
    from rise_jax.scenarios.references import paper_scenario
    from tuning.loss import LossConfig
    from tuning.optimize import Problem

    model, nominal = paper_model()
    if scenario_name in ("1", "2"):
        scenario = paper_scenario(int(scenario_name), model.n_joints)
    else:
        from rise_jax.scenarios.scenario_file import SHIPPED_SCENARIOS, load_scenario, shipped_scenario

        path = shipped_scenario(scenario_name) if Path(scenario_name).stem in SHIPPED_SCENARIOS else Path(scenario_name)
        scenario, _ = load_scenario(path, model.n_joints)
    n_steps = int(round(duration / 1e-3))
    settings = SimSettings(
        duration=duration,
        final_window=min(5.0, duration / 2),
        record=False,
        saturate=True,
        checkpoint_every=checkpoint_every if 0 < checkpoint_every < n_steps else 0,
        control=ControlSettings(sign="exact", sign_eps=eps),
    )
    gains = default_gains(controller, model, nominal)
    return Problem(model, nominal, scenario, controller, gains, settings, UncertaintySpec("uniform", 0.3), LossConfig())


def make_tuner(problem, args):
    from tuning.optimize import TuneConfig, Tuner
    from tuning.parametrize import GainParametrization

    config = TuneConfig(
        method="adam", iterations=args.iterations, draws=args.draws, heldout_draws=args.heldout_draws,
        eval_every=args.eval_every, lr=args.lr, eps=args.eps, seed=args.seed, popsize=args.popsize,
    )  # fmt: skip
    param = GainParametrization(problem.controller, problem.initial_gains)
    return Tuner(problem, config, param), config


def first_rollouts_below(history, threshold):
    for row in history:
        h = float(row["heldout_cost"])
        if math.isfinite(h) and h < threshold:
            return int(row["rollouts"])
    return None


def run_method(tuner, base_config, method, initial, out: Path, scenario_name: str):
    from rise_jax.controllers.gains import save_gains
    from tuning.optimize import RunFiles, run_tuning

    tuner = tuner.with_config(method=method)  # shares the compiled loss and evaluation
    files = RunFiles(out, tuner.problem.controller)
    log(f"=== {scenario_name} / {tuner.problem.controller} / {method}: budget {base_config.iterations * base_config.draws} rollouts")
    start = time.perf_counter()
    result = run_tuning(tuner, files, log=log)
    wall = time.perf_counter() - start
    save_gains(out / "gains.json", tuner.problem.controller, result["best_gains"])
    best = result["best"]["report"]
    c0 = initial["mean_cost"]
    hist = result["history"]
    summary = {
        "scenario": scenario_name,
        "controller": tuner.problem.controller,
        "method": method,
        "rollout_budget": base_config.iterations * base_config.draws,
        "rollouts_used": int(result["rollouts"]),
        "initial_heldout_cost": c0,
        "best_heldout_cost": best["mean_cost"],
        "cost_ratio": best["mean_cost"] / c0,
        "rollouts_to_beat_initial": first_rollouts_below(hist, c0),
        "rollouts_to_half_initial": first_rollouts_below(hist, 0.5 * c0),
        "initial_median_final_rms_mm": 1e3 * initial["median_final_rms_position_error_norm_m"],
        "tuned_median_final_rms_mm": 1e3 * best["median_final_rms_position_error_norm_m"],
        "initial_final_rms_xyz_mm": [round(1e3 * v, 3) for v in initial["median_final_rms_position_error_m"]],
        "tuned_final_rms_xyz_mm": [round(1e3 * v, 3) for v in best["median_final_rms_position_error_m"]],
        "initial_success": initial["success_rate"],
        "tuned_success": best["success_rate"],
        "wall_s": wall,
        "first_iter_s": float(hist[0]["wall_time_s"]) if hist else None,
        "best_iteration": int(result["best"]["iteration"]),
        "curve": [[0, c0]] + [[int(r["rollouts"]), float(r["best_heldout_cost"])] for r in hist],
        "config": asdict(tuner.config),
        "settings": {"duration": tuner.problem.settings.duration, "final_window": tuner.problem.settings.final_window,
                     "saturate": tuner.problem.settings.saturate, "checkpoint_every": tuner.problem.settings.checkpoint_every},
        "initial_report": initial,
        "tuned_report": best,
    }  # fmt: skip
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    log(f"--> {method}: held-out {c0:.4g} -> {best['mean_cost']:.4g}, {wall:.0f} s")
    return summary


def _fmt(v):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "/".join(f"{x:.3g}" for x in v)
    return str(v)


def write_tables(root: Path):
    summaries = [json.loads(p.read_text()) for p in sorted(root.glob("*/*/*/summary.json"))]
    if not summaries:
        return []
    with open(root / "table.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=TABLE_FIELDS, extrasaction="ignore")
        w.writeheader()
        for s in summaries:
            w.writerow({k: (json.dumps(s[k]) if isinstance(s[k], list) else s[k]) for k in TABLE_FIELDS})
    lines = ["| " + " | ".join(TABLE_FIELDS) + " |", "|" + "---|" * len(TABLE_FIELDS)]
    lines += ["| " + " | ".join(_fmt(s[k]) for k in TABLE_FIELDS) + " |" for s in summaries]
    (root / "table.md").write_text("\n".join(lines) + "\n")
    plot(summaries, root / "best_heldout_vs_rollouts.png")
    return summaries


def plot(summaries, png: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenarios = sorted({s["scenario"] for s in summaries})
    fig, axes = plt.subplots(1, len(scenarios), figsize=(6 * len(scenarios), 4), squeeze=False)
    for ax, sc in zip(axes[0], scenarios):
        for s in summaries:
            if s["scenario"] != sc:
                continue
            x, y = zip(*s["curve"])
            ax.step(x, y, where="post", label=f"{s['controller']} / {s['method']}")
        ax.set_title(f"scenario {sc}")
        ax.set_xlabel("training rollouts used")
        ax.set_ylabel("best held-out mean cost (exact sign)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def eps_sweep(args, out: Path):
    from tuning.optimize import RunFiles, run_tuning

    scenario_name, controller = args.scenarios.split(",")[0], args.controllers.split(",")[0]
    problem = build_problem(scenario_name, controller, args.duration, args.eps, args.checkpoint_every)
    tuner, _ = make_tuner(problem, args)
    z0 = tuner.param.initial_z
    initial = tuner.evaluate_heldout(problem.initial_gains)
    rows, grads = [], {}
    for eps in (0.01, 0.05, 0.2):
        sweep = tuner.with_config(eps=eps, iterations=args.sweep_iterations)
        t0 = time.perf_counter()
        _, g, _ = sweep.loss_and_grad(z0, 0)
        grads[eps] = np.asarray(g)
        t_grad = time.perf_counter() - t0
        sweep.rollouts = 0
        d = out / f"eps_{eps:g}"
        result = run_tuning(sweep, RunFiles(d, controller), log=log)
        g0 = grads[0.01]
        cos = float(np.dot(grads[eps], g0) / (np.linalg.norm(grads[eps]) * np.linalg.norm(g0) + 1e-300))
        best = result["best"]["report"]
        row = {
            "eps": eps, "cosine_to_eps0.01": cos, "grad_norm": float(np.linalg.norm(grads[eps])),
            "initial_heldout_cost": initial["mean_cost"], "tuned_heldout_cost": best["mean_cost"],
            "tuned_median_final_rms_mm": 1e3 * best["median_final_rms_position_error_norm_m"],
            "iterations": args.sweep_iterations, "first_grad_s": t_grad, "wall_s": time.perf_counter() - t0,
        }  # fmt: skip
        rows.append(row)
        log(f"eps {eps}: cos {cos:.4f}, held-out {initial['mean_cost']:.4g} -> {best['mean_cost']:.4g}")
        with open(out / "eps_sweep.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        lines = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
        lines += ["| " + " | ".join(_fmt(v) for v in r.values()) + " |" for r in rows]
        (out / "eps_sweep.md").write_text(f"scenario {scenario_name}, {controller}\n\n" + "\n".join(lines) + "\n")
    return rows


def add_tuning_arguments(p, duration: float, iterations: int, eval_every: int, scenarios: str, controllers: str):
    """Options shared by the tuning experiments (this one and fair_comparison), with their defaults."""
    p.add_argument("--out", required=True)
    p.add_argument("--duration", type=float, default=duration)
    p.add_argument("--draws", type=int, default=8)
    p.add_argument("--iterations", type=int, default=iterations)
    p.add_argument("--heldout-draws", type=int, default=16)
    p.add_argument("--eval-every", type=int, default=eval_every)
    p.add_argument("--lr", type=float, default=0.05)
    p.add_argument("--eps", type=float, default=0.05, help="smooth-sign width for Adam training")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--checkpoint-every", type=int, default=500)
    p.add_argument("--scenarios", default=scenarios)
    p.add_argument("--controllers", default=controllers)
    p.add_argument("--cache-dir", default="results/tuning/.jax_cache", help="persistent XLA compile cache ('' off)")


def prepare_output(args) -> Path:
    """Create --out and turn on the persistent compile cache (--cache-dir)."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    import jax

    if args.cache_dir:
        jax.config.update("jax_compilation_cache_dir", args.cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return out


def main(argv=None) -> int:
    from rise_jax.batch.devices import use_cpu_cores

    use_cpu_cores()  # one JAX device per core; before any JAX work
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_tuning_arguments(p, duration=6.0, iterations=30, eval_every=3, scenarios="2,figure_eight", controllers="rise")
    p.add_argument("--popsize", type=int, default=6)
    p.add_argument("--methods", default="adam,cmaes,random")
    p.add_argument("--eps-sweep", action="store_true", help="smooth-sign width sweep (first scenario/controller, Adam)")
    p.add_argument("--sweep-iterations", type=int, default=9)
    args = p.parse_args(argv)
    out = prepare_output(args)
    (out / f"args{'_eps' if args.eps_sweep else ''}.json").write_text(json.dumps(vars(args), indent=2) + "\n")
    if args.eps_sweep:
        eps_sweep(args, out / "eps_sweep")
        return 0
    for sc in args.scenarios.split(","):
        for ctrl in args.controllers.split(","):
            problem = build_problem(sc, ctrl, args.duration, args.eps, args.checkpoint_every)
            tuner, base = make_tuner(problem, args)
            t0 = time.perf_counter()
            initial = tuner.evaluate_heldout(problem.initial_gains)
            log(f"{sc}/{ctrl}: initial held-out cost {initial['mean_cost']:.4g} ({time.perf_counter() - t0:.0f} s incl. compile)")
            for method in args.methods.split(","):
                run_method(tuner, base, method, initial, out / sc / ctrl / method, sc)
                write_tables(out)
    write_tables(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
