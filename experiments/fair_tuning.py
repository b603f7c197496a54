"""Adam, CMA-ES, TPE and random search compared on equal terms, in one process.

One problem, one :class:`~tuning.tuner.Tuner` (compiled once; every method's tuner comes
from :meth:`Tuner.with_config` and shares its programs), and for every method and seed:

* **the same training draws in the same order** (common random numbers). Training draw
  set k is a function of (seed, k) only (tuning/tuner.py, ``_training_stream``); Adam's
  step k and a population method's generation k (all its lambda candidates) both
  simulate set k. At equal rollouts a population method has seen lambda x fewer sets:
  sets 0..G-1 of Adam's 0..lambda G - 1.
* **the same population** lambda = 4 + floor(3 ln n) (CMA-ES's default for n free
  entries) for CMA-ES, TPE and random search; CMA-ES starts with step ``--sigma0`` and
  restarts IPOP-style (population doubled, from its best gains) when it stalls
  (``TuneConfig.cma_restarts``, tuning/optimize.py).
* **the same budget, evaluations included**: ``G lambda`` Adam steps or ``G``
  generations of D draws each, plus the run's own held-out evaluations (every lambda
  Adam steps, every generation), counted in its rollouts (``count_evaluations``).
* **selection apart from scoring**: each run's own evaluations (best gains, Adam's
  returns to the best) use the selection stream (``SELECTION_STREAM`` of the run's
  seed); the number reported is the held-out cost (``HELD_OUT_STREAM`` of
  ``--score-seed``, one set for every method and seed) of the gains the run holds as
  best, scored the moment it picks them. No run ever sees the scoring draws.
* **wall-clock in the same process**: compile time paid once up front (reported apart),
  the seeds interleaved (seed 0 of every method, then seed 1, ...), scoring time left
  out of each run's seconds, and each method's seconds also as a multiple of one forward
  batch (D draws, exact sign) timed in the same process.

The target is the best baseline's final held-out cost (median over seeds); for every
method the rollouts and seconds until its held-out cost first reaches it, and for every
baseline the rollouts and seconds until it first reaches its own final cost.

    python -m experiments.fair_tuning --out experiments/outputs/fair_tuning --duration 1.0

Writes, under --out: table.md, table.csv (one row per method: median [min, max] over
seeds), summary.json (timing, target, ratios), seeds/<method>_seed<k>.json (per run:
config, curve, draw sets), best_heldout_vs_rollouts.png, runs/<method>/seed<k>/ (each
run's history and checkpoint).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import statistics
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from experiments.plotting import plt
from experiments.tuning_comparison import _fmt, build_problem, log, prepare_output
from rise_jax.batch.devices import use_cpu_cores
from rise_jax.controllers.gains import load_gains
from tuning.optimize import RunFiles, TuneConfig, Tuner, cma_default_popsize, run_tuning
from tuning.parametrize import GainParametrization
from tuning.tuner import SELECTION_STREAM

BASELINES = ("cmaes", "tpe", "random")
FORWARD_REPEATS = 3  # the forward batch is timed this many times; its median is the unit
TABLE_FIELDS = (
    "method", "seeds", "popsize", "sigma0", "restarts", "final_heldout_cost", "rollouts", "wall_s",
    "wall_forward_batches", "rollouts_to_target", "seconds_to_target", "reached_target",
    "rollouts_to_stay_below_target", "seconds_to_stay_below_target",
    "rollouts_to_own_final", "seconds_to_own_final", "final_p95_cost", "final_max_rate_factor",
    "final_median_rms_mm",
)  # fmt: skip
# Of the scoring report of a run's final best gains, what the record keeps (``final_report``).
FINAL_REPORT_KEYS = ("mean_cost", "p95_cost", "success_rate", "max_control_rate_factor", "max_control_rate_factor_at",
                     "median_final_rms_position_error_norm_m")  # fmt: skip


class ScoredFiles(RunFiles):
    """A run's output folder that scores its best gains on the held-out draws the moment the
    run writes them: ``curve`` holds (rollouts, seconds, held-out cost) per new best, the
    rollouts the run's own (evaluations included), the seconds the run's own (scoring left out)."""

    def __init__(self, out, controller: str, tuner: Tuner, scorer: Tuner):
        super().__init__(out, controller)
        self.tuner, self.scorer = tuner, scorer
        self.curve: list[list] = []
        self.scoring_s = 0.0
        self.start = time.perf_counter()

    def write_best(self, gains: dict) -> None:
        super().write_best(gains)
        t0 = time.perf_counter()
        self.report = self.scorer.evaluate_heldout(gains)
        self.curve.append([self.tuner.rollouts, t0 - self.start - self.scoring_s, self.report["mean_cost"]])
        self.scoring_s += time.perf_counter() - t0


def method_tuner(base: Tuner, method: str, seed: int, generations: int, sigma0: float, cma_restarts: int) -> Tuner:
    """``base``'s tuner for one run: lambda-sized generations, G lambda Adam steps, evaluations
    every lambda steps (every generation) on the selection stream, counted in its rollouts."""
    popsize = cma_default_popsize(base.param.size)
    return base.with_config(
        method=method, seed=seed, iterations=generations * popsize, eval_every=popsize, popsize=popsize,
        sigma0=sigma0, cma_restarts=cma_restarts if method == "cmaes" else 0,
        selection_stream=SELECTION_STREAM, count_evaluations=True,
    )  # fmt: skip


def _record_draw_sets(tuner: Tuner, seen: list) -> None:
    """Append to ``seen`` the index of every training draw set the run simulates (in order, once per change)."""
    for name in ("loss_and_grad", "train_cost"):
        original = getattr(tuner, name)

        def recorded(x, iteration, _original=original):
            if not seen or seen[-1] != iteration:
                seen.append(iteration)
            return _original(x, iteration)

        setattr(tuner, name, recorded)


def run_one(base: Tuner, scorer: Tuner, method: str, seed: int, generations: int, sigma0: float, cma_restarts: int,
            out: Path, log=log) -> dict:  # fmt: skip
    """One method and seed: the per-seed record (seeds/<method>_seed<k>.json)."""
    tuner = method_tuner(base, method, seed, generations, sigma0, cma_restarts)
    draw_sets: list[int] = []
    _record_draw_sets(tuner, draw_sets)
    files = ScoredFiles(out / "runs" / method / f"seed{seed}", tuner.problem.controller, tuner, scorer)
    log(f"=== {method} seed {seed}: popsize {tuner.config.popsize}, {tuner.config.iterations} x "
        f"{tuner.config.draws} training rollouts + evaluations of {tuner.config.heldout_draws}")  # fmt: skip
    files.start = time.perf_counter()
    result = run_tuning(tuner, files, log=lambda line: None if line.startswith(("[", "compiling")) else log(line))
    wall = time.perf_counter() - files.start - files.scoring_s
    evaluations = sum(math.isfinite(float(r["heldout_cost"])) for r in result["history"]) + 1
    record = {
        "method": method, "seed": seed, "popsize": result.get("popsize", tuner.config.popsize),
        "initial_popsize": tuner.config.popsize, "sigma0": tuner.config.sigma0 if method == "cmaes" else None,
        "restarts": result.get("restarts", 0), "rollouts": int(result["rollouts"]),
        "evaluation_rollouts": evaluations * tuner.config.heldout_draws, "evaluations": evaluations,
        "wall_s": wall, "scoring_s": files.scoring_s, "final_heldout_cost": files.curve[-1][2],
        "final_selection_cost": float(result["best"]["cost"]), "best_iteration": int(result["best"]["iteration"]),
        "curve": files.curve, "draw_sets": draw_sets, "config": asdict(tuner.config),
        "final_report": {k: files.report[k] for k in FINAL_REPORT_KEYS},
    }  # fmt: skip
    log(f"--> {method} seed {seed}: held-out {files.curve[0][2]:.4g} -> {record['final_heldout_cost']:.4g}, "
        f"{record['rollouts']} rollouts, {wall:.0f} s, restarts {record['restarts']}")  # fmt: skip
    return record


def warm_up(base: Tuner, scorer: Tuner) -> dict:
    """Compile every program the runs use, then time a forward batch: {'compile_s', 'forward_batch_s'}."""
    param = base.param
    t0 = time.perf_counter()
    scorer.evaluate_heldout(base.problem.initial_gains)
    z = base.place(param.initial_z)
    base.loss_and_grad(z, 0)[1].block_until_ready()
    base.control_rate(z, 0)
    base.train_cost(param.to_gains(param.initial_z), 0)
    compile_s = time.perf_counter() - t0
    laps = []
    for k in range(FORWARD_REPEATS):
        t0 = time.perf_counter()
        base.train_cost(param.to_gains(param.initial_z), k + 1)
        laps.append(time.perf_counter() - t0)
    return {"compile_s": compile_s, "forward_batch_s": statistics.median(laps), "forward_batch_laps_s": laps}


def compare(base: Tuner, methods, seeds, generations: int, sigma0: float = 0.3, cma_restarts: int = 2,
            out: Path = Path("fair_tuning"), score_seed: int | None = None, log=log) -> dict:  # fmt: skip
    """Every method x seed on ``base``'s problem: {'records', 'timing', 'summary'}.

    ``base`` supplies the compiled programs and the draw sizes; the scoring draws are its
    held-out stream at ``score_seed`` (None: ``base.config.seed``)."""
    scorer = base.with_config(seed=base.config.seed if score_seed is None else score_seed, selection_stream=None,
                              count_evaluations=False)  # fmt: skip
    timing = warm_up(base, scorer)
    log(f"compiled in {timing['compile_s']:.0f} s; forward batch of {base.config.draws} draws "
        f"{timing['forward_batch_s']:.3f} s")  # fmt: skip
    records = [run_one(base, scorer, m, s, generations, sigma0, cma_restarts, out, log) for s in seeds for m in methods]
    return {"records": records, "timing": timing, "summary": summarize(records, timing["forward_batch_s"])}


def rescore(base: Tuner, out: Path, score_seed: int, log=log) -> dict:
    """The result of a finished run read back from ``out`` (seeds/*.json, summary.json), each
    record's ``final_report`` taken again from its runs/<method>/seed<k>/best_gains.json on
    the scoring draws (for records written without one)."""
    scorer = base.with_config(seed=score_seed, selection_stream=None, count_evaluations=False)
    doc = json.loads((out / "summary.json").read_text())
    records = [json.loads(p.read_text()) for p in sorted((out / "seeds").glob("*.json"))]
    order = list(doc["methods"])
    records.sort(key=lambda r: (r["seed"], order.index(r["method"])))
    for r in records:
        path = out / "runs" / r["method"] / f"seed{r['seed']}" / "best_gains.json"
        report = scorer.evaluate_heldout(load_gains(path, base.problem.model.n_joints)[1])
        if not math.isclose(report["mean_cost"], r["final_heldout_cost"], rel_tol=1e-6):
            raise ValueError(f"{r['method']} seed {r['seed']}: best_gains.json scores {report['mean_cost']}, "
                             f"its record {r['final_heldout_cost']}")  # fmt: skip
        r["final_report"] = {k: report[k] for k in FINAL_REPORT_KEYS}
    log(f"rescored {len(records)} runs")
    return {
        "records": records,
        "timing": doc["timing"],
        "summary": summarize(records, doc["timing"]["forward_batch_s"]),
    }


def first_reaching(curve, threshold: float):
    """(rollouts, seconds) of the first curve point with held-out cost <= threshold, or (None, None)."""
    for rollouts, seconds, cost in curve:
        if cost <= threshold:
            return rollouts, seconds
    return None, None


def first_staying(curve, threshold: float):
    """(rollouts, seconds) of the first curve point from which every later one is <= threshold, or (None, None)."""
    for i, (rollouts, seconds, _) in enumerate(curve):
        if all(cost <= threshold for _, _, cost in curve[i:]):
            return rollouts, seconds
    return None, None


def _spread(values):
    """{'median', 'min', 'max', 'n'} of the values that are not None (None medians when none is)."""
    finite = [float(v) for v in values if v is not None]
    if not finite:
        return {"median": None, "min": None, "max": None, "n": 0}
    return {"median": statistics.median(finite), "min": min(finite), "max": max(finite), "n": len(finite)}


def summarize(records: list[dict], forward_batch_s: float) -> dict:
    """Per-method spreads over seeds, the target (best baseline's median final held-out cost) and the ratios."""
    methods = list(dict.fromkeys(r["method"] for r in records))
    by_method = {m: [r for r in records if r["method"] == m] for m in methods}
    finals = {m: _spread([r["final_heldout_cost"] for r in rs])["median"] for m, rs in by_method.items()}
    baselines = [m for m in methods if m in BASELINES]
    best = min(baselines, key=lambda m: finals[m]) if baselines else None
    target = finals[best] if best else None
    rows = {}
    for m, rs in by_method.items():
        to_target = [first_reaching(r["curve"], target) if target is not None else (None, None) for r in rs]
        to_own = [first_reaching(r["curve"], r["final_heldout_cost"]) for r in rs]
        staying = [first_staying(r["curve"], target) if target is not None else (None, None) for r in rs]
        rows[m] = {
            "method": m, "seeds": len(rs), "popsize": _spread([r["popsize"] for r in rs]),
            "sigma0": rs[0]["sigma0"], "restarts": _spread([r["restarts"] for r in rs]),
            "final_heldout_cost": _spread([r["final_heldout_cost"] for r in rs]),
            "rollouts": _spread([r["rollouts"] for r in rs]), "wall_s": _spread([r["wall_s"] for r in rs]),
            "wall_forward_batches": _spread([r["wall_s"] / forward_batch_s for r in rs]),
            "rollouts_to_target": _spread([x[0] for x in to_target]),
            "seconds_to_target": _spread([x[1] for x in to_target]),
            "reached_target": sum(x[0] is not None for x in to_target),
            "rollouts_to_stay_below_target": _spread([x[0] for x in staying]),
            "seconds_to_stay_below_target": _spread([x[1] for x in staying]),
            "rollouts_to_own_final": _spread([x[0] for x in to_own]),
            "seconds_to_own_final": _spread([x[1] for x in to_own]),
            "final_p95_cost": _spread([r["final_report"]["p95_cost"] for r in rs]),
            "final_max_rate_factor": _spread([r["final_report"]["max_control_rate_factor"] for r in rs]),
            "final_median_rms_mm": _spread([1e3 * r["final_report"][FINAL_REPORT_KEYS[-1]] for r in rs]),
        }  # fmt: skip
    summary = {"target": target, "best_baseline": best, "methods": rows, "forward_batch_s": forward_batch_s}
    if best and "adam" in rows:
        # A seed that never reaches the target counts as infinitely many rollouts and seconds.
        adam = [first_reaching(r["curve"], target) for r in by_method["adam"]]
        median = lambda xs: statistics.median([math.inf if x is None else x for x in xs])
        mark = rows[best]
        summary["rollout_ratio"] = mark["rollouts_to_own_final"]["median"] / median([x[0] for x in adam])
        summary["wall_ratio"] = mark["seconds_to_own_final"]["median"] / median([x[1] for x in adam])
        summary["claim_5x_rollouts_3x_wall"] = bool(summary["rollout_ratio"] >= 5 and summary["wall_ratio"] >= 3)
        # Stricter: Adam's held-out cost at or below the target from some point to the end of its run.
        stay = [first_staying(r["curve"], target) for r in by_method["adam"]]
        summary["stay_rollout_ratio"] = mark["rollouts_to_own_final"]["median"] / median([x[0] for x in stay])
        summary["stay_wall_ratio"] = mark["seconds_to_own_final"]["median"] / median([x[1] for x in stay])
    return summary


def _cell(value) -> str:
    if isinstance(value, dict):
        if value["median"] is None:
            return "-"
        if value["min"] == value["max"]:
            return _fmt(value["median"])
        return f"{_fmt(value['median'])} [{_fmt(value['min'])}, {_fmt(value['max'])}]"
    return _fmt(value)


def write_outputs(out: Path, result: dict, command: str) -> None:
    """table.md, table.csv, summary.json, seeds/*.json and the figure."""
    summary, rows = result["summary"], result["summary"]["methods"]
    (out / "seeds").mkdir(parents=True, exist_ok=True)
    for r in result["records"]:
        (out / "seeds" / f"{r['method']}_seed{r['seed']}.json").write_text(json.dumps(r, indent=2) + "\n")
    doc = {"command": command, "timing": result["timing"], **summary}
    (out / "summary.json").write_text(json.dumps(doc, indent=2) + "\n")
    spread = [k for k in TABLE_FIELDS if isinstance(next(iter(rows.values()))[k], dict)]
    with open(out / "table.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([c for k in TABLE_FIELDS
                    for c in ([f"{k}_median", f"{k}_min", f"{k}_max"] if k in spread else [k])])  # fmt: skip
        for row in rows.values():
            w.writerow([c for k in TABLE_FIELDS
                        for c in ([row[k]["median"], row[k]["min"], row[k]["max"]] if k in spread else [row[k]])])  # fmt: skip
    lines = ["| " + " | ".join(TABLE_FIELDS) + " |", "|" + "---|" * len(TABLE_FIELDS)]
    lines += ["| " + " | ".join(_cell(row[k]) for k in TABLE_FIELDS) + " |" for row in rows.values()]
    timing = result["timing"]
    note = (f"Median [min, max] over seeds. Target: {_fmt(summary['target'])} (best baseline "
            f"{summary['best_baseline']}'s median final held-out cost). Compile {timing['compile_s']:.0f} s "
            f"(once); forward batch {timing['forward_batch_s']:.3f} s.")  # fmt: skip
    lines += ["", note]
    if "rollout_ratio" in summary:
        lines.append(f"Adam vs {summary['best_baseline']}: {summary['rollout_ratio']:.3g}x fewer rollouts, "
                     f"{summary['wall_ratio']:.3g}x less wall-clock (medians: Adam to the target, "
                     f"{summary['best_baseline']} to its own final cost).")  # fmt: skip
        lines.append(f"Adam staying at or below the target to the end of its run: {summary['stay_rollout_ratio']:.3g}x "
                     f"fewer rollouts, {summary['stay_wall_ratio']:.3g}x less wall-clock (a seed that never "
                     "stays counts as infinite).")  # fmt: skip
    (out / "table.md").write_text("\n".join(lines) + "\n")
    plot(result["records"], summary["target"], out / "best_heldout_vs_rollouts.png")


def plot(records: list[dict], target, png: Path) -> None:
    """Held-out cost of the gains each run holds as best vs its rollouts: median and range over seeds."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    top = max(r["rollouts"] for r in records)
    grid = np.linspace(0, top, 400)
    for method in dict.fromkeys(r["method"] for r in records):
        curves = []
        for r in (r for r in records if r["method"] == method):
            x = np.array([c[0] for c in r["curve"]], dtype=float)
            y = np.array([c[2] for c in r["curve"]])
            curves.append(y[np.clip(np.searchsorted(x, grid, side="right") - 1, 0, len(y) - 1)])
        curves = np.array(curves)
        (line,) = ax.step(grid, np.median(curves, axis=0), where="post", label=f"{method} ({len(curves)} seeds)")
        ax.fill_between(grid, curves.min(axis=0), curves.max(axis=0), step="post", alpha=0.2, color=line.get_color())
    if target is not None:
        ax.axhline(target, color="grey", linestyle=":", linewidth=1, label="target")
    start = records[0]["curve"][0][2]
    ax.set(xlabel="rollouts (training + the run's own evaluations)", ylabel="held-out mean cost of the best gains",
           yscale="log", title="median and range over seeds (range clipped at 30 x the start)")  # fmt: skip
    ax.set_ylim(top=min(ax.get_ylim()[1], 30 * start))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    use_cpu_cores()  # one JAX device per core; before any JAX work
    formatter = argparse.ArgumentDefaultsHelpFormatter
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=formatter)
    p.add_argument("--out", default="experiments/outputs/fair_tuning")
    p.add_argument("--scenario", default="2")
    p.add_argument("--controller", default="rise")
    p.add_argument("--duration", type=float, default=1.0)
    p.add_argument("--draws", type=int, default=8)
    p.add_argument("--heldout-draws", type=int, default=16)
    p.add_argument("--generations", type=int, default=8, help="generations of a population; Adam: x popsize steps")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--methods", default="adam,cmaes,tpe,random")
    p.add_argument("--lr", type=float, default=0.05)
    p.add_argument("--eps", type=float, default=0.05, help="smooth-sign width of Adam's training loss")
    p.add_argument("--sigma0", type=float, default=0.3, help="CMA-ES initial step (log-gain units)")
    p.add_argument("--cma-restarts", type=int, default=2)
    p.add_argument("--score-seed", type=int, default=0, help="seed of the held-out draws that score every run")
    p.add_argument("--checkpoint-every", type=int, default=500)
    p.add_argument("--cache-dir", default="results/tuning/.jax_cache", help="persistent XLA compile cache ('' off)")
    p.add_argument("--rescore", action="store_true", help="rewrite the outputs of the run in --out, final reports anew")
    args = p.parse_args(argv)
    out = prepare_output(args)
    problem = build_problem(args.scenario, args.controller, args.duration, args.eps, args.checkpoint_every)
    config = TuneConfig(draws=args.draws, heldout_draws=args.heldout_draws, lr=args.lr, eps=args.eps,
                        seed=args.score_seed)  # fmt: skip
    base = Tuner(problem, config, GainParametrization(args.controller, problem.initial_gains))
    argv = sys.argv[1:] if argv is None else argv
    if args.rescore:
        result = rescore(base, out, args.score_seed)
        command = json.loads((out / "summary.json").read_text())["command"]
    else:
        result = compare(base, args.methods.split(","), range(args.seeds), args.generations, args.sigma0,
                         args.cma_restarts, out, args.score_seed)  # fmt: skip
        command = "python -m experiments.fair_tuning " + " ".join(argv)
    write_outputs(out, result, command)
    log((out / "table.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
