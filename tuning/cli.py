"""``rise-jax tune``: gradient (or derivative-free) gain tuning over uncertainty draws.

Writes DIR/gains.json (the best gains by held-out cost, the format ``--gains`` reads),
DIR/history.csv, DIR/learning_curves.png, DIR/report.json (initial vs tuned on the
held-out draws with the exact sign), and keeps DIR/best_gains.json + DIR/checkpoint.pkl
current during the run, so SIGINT loses nothing and ``--resume`` continues.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from dataclasses import asdict
from pathlib import Path


def add_parser(subparsers) -> argparse.ArgumentParser:
    from rise_jax.cli import _add_common, _positive_float

    p = subparsers.add_parser("tune", help="tune gains by gradient over uncertainty draws -> gains.json, report.json")
    _add_common(p)
    p.set_defaults(uncertainty=0.3)
    p.add_argument("--controller", choices=("rise", "dob", "asmc"), default="rise")
    p.add_argument("--init-gains", default=None, help="initial gains JSON (default: the shipped gains)")
    p.add_argument("--method", choices=("adam", "cmaes", "random"), default="adam")
    p.add_argument("--draws", type=int, default=64, help="training draws per iteration")
    p.add_argument("--heldout-draws", type=int, default=64)
    p.add_argument("--iterations", type=int, default=200, help="Adam steps (budget = iterations x draws rollouts)")
    p.add_argument("--eval-every", type=int, default=10)
    p.add_argument("--lr", type=_positive_float, default=0.05, help="Adam step, log-gain units")
    p.add_argument("--lr-schedule", choices=("constant", "cosine"), default="constant")
    p.add_argument("--eps-final", type=_positive_float, default=None, help="anneal the smooth sign to this width")
    p.add_argument("--distribution", choices=("uniform", "normal", "scale"), default="uniform")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fixed-draws", action="store_true", help="one fixed training set instead of fresh draws")
    p.add_argument("--cvar", type=float, default=0.0, help="tail-risk objective: mean of the worst fraction (0: mean)")
    p.add_argument("--effort-weight", type=float, default=1e-6)
    p.add_argument("--attitude-weight", type=float, default=0.1)
    p.add_argument("--joint-weight", type=float, default=0.1)
    p.add_argument("--margin-weight", type=float, default=1.0,
                   help="weight of the safety-margin term (0: off); see --thrust-margin, --tilt-margin")
    p.add_argument("--thrust-margin", type=float, default=0.25, help="safety margin: thrust below this x hover")
    p.add_argument("--tilt-margin", type=float, default=0.4, help="safety margin: |roll|, |pitch| above this (rad)")
    p.add_argument("--failure-cost", type=float, default=1.0, help="cost of losing the whole horizon to a failure")
    p.add_argument("--freeze", default="", help="comma-separated gain names kept fixed")
    p.add_argument("--bound", action="append", default=[], help="NAME=LOWER:UPPER (repeatable)")
    p.add_argument("--enforce-theorem2", action="store_true", help="keep 2*Lambda_2 > 1 (RISE)")
    p.add_argument("--enforce-lemma2", action="store_true",
                   help="keep Lambda_3 >= 1.1 x Lemma 2's bound on the training draws (RISE; implies --enforce-theorem2)")
    p.add_argument("--no-saturation", action="store_true", help="do not clip inputs to the model's [limits]")
    p.add_argument("--noise-q", type=float, default=0.0, help="measurement noise std on q")
    p.add_argument("--noise-qd", type=float, default=0.0, help="measurement noise std on qd")
    p.add_argument("--popsize", type=int, default=8, help="CMA-ES / random-search population")
    p.add_argument("--checkpoint-every", type=int, default=500,
                   help="control steps per jax.checkpoint chunk (0: none)")
    p.add_argument("--remat-step", action="store_true",
                   help="also rematerialise every step in the backward pass (least memory, ~15%% slower than the default chunks)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--out", required=True)
    p.set_defaults(eps=0.05)
    return p


def run(args) -> int:
    from rise_jax.cli import UsageError, load_problem

    for name in ("draws", "heldout_draws", "iterations", "eval_every", "popsize"):
        if getattr(args, name) < 1:
            raise UsageError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if not 0.0 <= args.cvar <= 1.0:
        raise UsageError(f"--cvar must be in [0, 1], got {args.cvar}")
    if args.noise_q < 0 or args.noise_qd < 0 or args.checkpoint_every < 0:
        raise UsageError("--noise-q, --noise-qd and --checkpoint-every must be >= 0")
    if args.distribution == "uniform" and not 0 <= args.uncertainty < 1:
        raise UsageError(f"--uncertainty must be in [0, 1) for uniform draws, got {args.uncertainty}")
    if args.resume and not (Path(args.out) / "checkpoint.pkl").exists():
        raise UsageError(f"--resume: no checkpoint in {args.out}; run once without --resume first")
    args.gains = args.init_gains
    # Uncertainty here is the sampler's; the simulate-style scaling in load_problem is unused.
    model, nominal, scenario, gains, settings = load_problem(args, args.controller, warn=False)
    from dataclasses import replace

    from rise_jax.uncertainty import UncertaintySpec
    from tuning.loss import LossConfig
    from tuning.lemma2 import lemma2_floors
    from tuning.optimize import Problem, RunFiles, TuneConfig, Tuner, run_tuning, training_draw_set
    from tuning.parametrize import GainParametrization, parse_bounds

    try:
        settings = replace(
            settings,
            saturate=not args.no_saturation,
            noise_q=args.noise_q,
            noise_qd=args.noise_qd,
            checkpoint_every=args.checkpoint_every if args.checkpoint_every < settings.n_steps else 0,
            remat_step=args.remat_step,
            thrust_margin=args.thrust_margin,
            tilt_margin=args.tilt_margin,
        )
        spec = UncertaintySpec(distribution=args.distribution, magnitude=args.uncertainty)
        loss = LossConfig(
            attitude_weight=args.attitude_weight, joint_weight=args.joint_weight,
            effort_weight=args.effort_weight, cvar_alpha=args.cvar,
            margin_weight=args.margin_weight, failure_cost=args.failure_cost,
        )  # fmt: skip
        config = TuneConfig(
            method=args.method, iterations=args.iterations, draws=args.draws, heldout_draws=args.heldout_draws,
            eval_every=args.eval_every, lr=args.lr, lr_schedule=args.lr_schedule, fresh_draws=not args.fixed_draws,
            eps=args.eps, eps_final=args.eps_final, seed=args.seed, popsize=args.popsize,
        )  # fmt: skip
        frozen = tuple(n.strip() for n in args.freeze.split(",") if n.strip())
        bounds = parse_bounds(args.bound)
        problem = Problem(model, nominal, scenario, args.controller, gains, settings, spec, loss)
        GainParametrization(args.controller, gains, frozen=frozen, bounds=bounds)  # names and bounds first (cheap)
        lemma2 = None
        if args.enforce_lemma2:
            if args.controller != "rise":
                raise ValueError(f"--enforce-lemma2 applies to the RISE controller only, not {args.controller}")
            draws, _ = training_draw_set(problem, config)
            bounds, lemma2 = lemma2_floors(problem, draws, frozen, bounds)
        param = GainParametrization(
            args.controller, gains, frozen=frozen, bounds=bounds,
            enforce_theorem2=args.enforce_theorem2 or args.enforce_lemma2,
        )  # fmt: skip
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    out = Path(args.out)

    from rise_jax.gains import theorem2_violations

    violations = theorem2_violations(args.controller, gains, model.n_joints)
    if violations and not args.enforce_theorem2:
        print(f"note: initial gains violate Theorem 2's 2*Lambda_2 > 1 on {', '.join(violations)} "
              "(--enforce-theorem2 keeps it)")  # fmt: skip
    start = time.perf_counter()
    tuner = Tuner(problem, config, param)
    files = RunFiles(out, args.controller)
    if param.projected:
        print(f"initial gains projected into their bounds on: {', '.join(sorted(set(param.projected)))}")
    try:
        result = run_tuning(tuner, files, resume=args.resume)
    except KeyboardInterrupt:
        print(f"interrupted: best gains so far in {out / 'best_gains.json'}; continue with --resume")
        return 130
    wall = time.perf_counter() - start
    from rise_jax.gains import save_gains

    save_gains(out / "gains.json", args.controller, result["best_gains"])
    report = {
        "controller": args.controller,
        "method": args.method,
        "initial": tuner.evaluate_heldout(gains),
        "tuned": tuner.evaluate_heldout(result["best_gains"]),
        "initial_projected": sorted(set(param.projected)),
        "initial_projected_entries": param.projected_entries,
        "best_iteration": int(result["best"]["iteration"]),
        "rollouts_used": int(result["rollouts"]),
        "wall_time_s": wall,
        "config": asdict(config),
        "loss": asdict(loss),
        "safety_margins": {"thrust_fraction_of_hover": settings.thrust_margin, "tilt_rad": settings.tilt_margin},
        "uncertainty": asdict(spec),
        "duration_s": settings.duration,
    }
    if lemma2 is not None:
        projected = {k: v for k, v in param.projected_entries.items() if k in ("Lambda_u3", "Lambda_f3")}
        report["lemma2"] = dict(lemma2, projected=projected)
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    plot_learning_curves(out / "history.csv", out / "learning_curves.png", title=f"{args.controller} / {args.method}")
    i, t = report["initial"], report["tuned"]
    print(
        f"held-out mean cost {i['mean_cost']:.4g} -> {t['mean_cost']:.4g}; median final RMS CoM error "
        f"{1e3 * i['median_final_rms_position_error_m']:.3f} -> {1e3 * t['median_final_rms_position_error_m']:.3f} mm; "
        f"{report['rollouts_used']} rollouts, {wall:.0f} s -> {out}"
    )
    return 0


def plot_learning_curves(history_csv: Path, png: Path, title: str = "") -> None:
    import math

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(history_csv) as f:
        rows = list(csv.DictReader(f))
    rollouts = [int(r["rollouts"]) for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(rollouts, [float(r["train_loss"]) for r in rows], color="0.6", label="training loss (smooth sign)")
    held = [(x, float(r["heldout_cost"])) for x, r in zip(rollouts, rows) if not math.isnan(float(r["heldout_cost"]))]
    if held:
        ax.plot(*zip(*held), "o-", color="C0", label="held-out cost (exact sign)")
    ax.plot(rollouts, [float(r["best_heldout_cost"]) for r in rows], "--", color="C3", label="best held-out")
    ax.set_xlabel("rollouts used")
    ax.set_ylabel("cost")
    ax.set_yscale("log")
    ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
