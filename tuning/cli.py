"""``rise-jax tune``: gradient (or derivative-free) gain tuning over uncertainty draws.

Writes gains.json (the best gains by held-out cost, the format ``--gains`` reads),
history.csv, learning_curves.png and report.json (initial vs tuned on the held-out draws
with the exact sign), and keeps best_gains.json and the checkpoint current during the
run, so SIGINT or SIGTERM loses nothing and ``--resume`` continues. Registered as a
``rise-jax`` subcommand through the ``rise_jax.commands`` entry-point group.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from dataclasses import asdict
from pathlib import Path

import jax

from rise_jax.loop import metrics as schema
from rise_jax.cli import common
from rise_jax.analysis.control_rate import CONTROL_RATE_LIMIT
from rise_jax.controllers.gains import control_of, save_gains, theorem2_violations
from rise_jax.files.output_files import write_figure, write_json
from rise_jax.scenarios.scenario_family import default_family, load_family
from rise_jax.scenarios.tool_family import Rejections
from rise_jax.batch.processes import is_writer
from rise_jax.batch.statistics import failures_allowed, success_lower_bound
from tuning.lemma2 import lemma2_floors
from tuning.loss import LossConfig, default_stability_weight
from tuning.optimize import Problem, RunFiles, TuneConfig, Tuner, run_tuning, training_draw_set
from tuning.parametrize import GainParametrization, parse_bounds
from tuning.tuner import HELD_OUT_STREAM
from tuning.validate import validate_and_back_off


class _DeprecatedAlias(argparse.Action):
    """``--init-gains``: still accepted, with a note, for ``--gains``."""

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"note: {option_string} is deprecated; use --gains", file=sys.stderr)
        setattr(namespace, self.dest, values)


def add_arguments(p) -> None:
    common.add_problem_flags(p)
    common.add_rollout_flags(p)
    common.add_sampling_flags(p, draws_default=64)
    p.add_argument("--controller", choices=common.CONTROLLERS, default="rise", help="which controller to tune")
    p.add_argument(
        "--family", default=None,
        help="train over a scenario family: a family TOML file (ranges) or 'default' (circles and figure-eights "
        "at the paper's speeds); held-out draws use unseen trajectories of it, and --scenario is evaluated too",
    )  # fmt: skip
    p.add_argument("--gains", default=None, help="initial gains JSON (default: the controller's shipped gains)")
    p.add_argument("--init-gains", dest="gains", action=_DeprecatedAlias, help=argparse.SUPPRESS)
    p.add_argument("--method", choices=("adam", "cmaes", "tpe", "random"), default="adam",
                   help="optimiser: Adam on the gradient, or a derivative-free baseline at the same rollout budget "
                   "(CMA-ES; optuna's TPE, pip install optuna; random search)")  # fmt: skip
    p.add_argument("--heldout-draws", type=common.positive_int, default=64, help="held-out draws (exact sign)")
    p.add_argument("--iterations", type=common.positive_int, default=200,
                   help="Adam steps (budget = iterations x draws rollouts)")  # fmt: skip
    p.add_argument("--eval-every", type=common.positive_int, default=10, help="iterations between held-out evaluations")
    p.add_argument("--lr", type=common.positive_float, default=0.05, help="Adam step, log-gain units")
    p.add_argument("--lr-schedule", choices=("constant", "cosine"), default="constant", help="learning-rate schedule")
    p.add_argument("--eps", type=common.positive_float, default=0.05, help="width of the training loss's smooth sign")
    p.add_argument("--eps-final", type=common.positive_float, default=None,
                   help="anneal the smooth sign's width geometrically to this (default: constant)")  # fmt: skip
    p.add_argument("--revert-factor", type=common.nonnegative_float, default=1.5,
                   help="Adam: when a held-out cost exceeds this x the best, continue from the best gains with half "
                   "the step (0: never)")  # fmt: skip
    p.add_argument("--fixed-draws", action="store_true", help="one fixed training set instead of fresh draws")
    p.add_argument("--cvar", type=common.unit_interval, default=0.0,
                   help="tail-risk objective: mean of the worst fraction of draws (0: the mean)")  # fmt: skip
    p.add_argument("--position-error", choices=("estimate", "true"), default="estimate",
                   help="CoM error the loss scores: the controller's estimated CoM (controllable) or the true CoM")
    p.add_argument("--effort-weight", type=common.nonnegative_float, default=1e-6, help="weight of the input effort")
    p.add_argument("--attitude-weight", type=common.nonnegative_float, default=0.1, help="weight of the attitude error")
    p.add_argument("--joint-weight", type=common.nonnegative_float, default=0.1, help="weight of the joint error")
    p.add_argument("--tool-weight", type=common.nonnegative_float, default=0.0,
                   help="weight of the tool point's error, per axis, 1/(m^2 s) (0: off); for end-effector tasks")  # fmt: skip
    p.add_argument("--margin-weight", type=common.nonnegative_float, default=1.0,
                   help="weight of the safety-margin term (0: off); see --thrust-margin, --tilt-margin")  # fmt: skip
    p.add_argument("--thrust-margin", type=common.positive_float, default=0.25,
                   help="safety margin: thrust below this x hover")  # fmt: skip
    p.add_argument("--tilt-margin", type=common.positive_float, default=0.4,
                   help="safety margin: |roll|, |pitch| above this (rad, < pi/2)")  # fmt: skip
    p.add_argument("--failure-cost", type=common.nonnegative_float, default=1.0,
                   help="cost of losing the whole horizon to a failure")  # fmt: skip
    p.add_argument("--rate-limit", type=common.positive_float, default=CONTROL_RATE_LIMIT,
                   help="control-rate limit: largest period x velocity gain / inertia allowed on any coordinate "
                   "(rise_jax.analysis.control_rate; 2 is the sampled loop's stability edge)")  # fmt: skip
    p.add_argument("--rate-weight", type=common.nonnegative_float, default=1.0,
                   help="weight of the control-rate penalty (0: off, and no restoration)")  # fmt: skip
    p.add_argument("--stability-weight", type=common.nonnegative_float, default=None,
                   help="weight of the sampled-loop term: the growth rate of the closed loop's slowest mode on each "
                   "training draw's vehicle, above --stability-limit (rise_jax.analysis.sampled_loop; default 0.1 under a "
                   "--realism profile, 0 on the ideal plant, where the control-rate term covers the one-period map)")
    p.add_argument("--stability-limit", type=float, default=0.0,
                   help="1/s: the slowest mode's growth rate must stay below this (0: it decays; an integral loop's "
                   "slowest mode decays slowly by nature, -0.0015 /s for Table I on the ideal plant, so keep it near 0)")  # fmt: skip
    p.add_argument("--stability-every", type=common.positive_float, default=0.25,
                   help="s between the sampled-loop analysis windows along the training horizon (from t = 0)")
    p.add_argument("--freeze", default="", help="comma-separated gain names kept fixed")
    p.add_argument("--bound", action="append", default=[], help="NAME=LOWER:UPPER (repeatable)")
    p.add_argument("--enforce-theorem2", action="store_true", help="keep 2*Lambda_2 > 1 (RISE)")
    p.add_argument("--enforce-lemma2", action="store_true",
                   help="keep Lambda_3 >= 1.1 x Lemma 2's bound on the training draws (RISE; implies --enforce-theorem2)")
    p.add_argument("--no-saturation", action="store_true", help="do not clip inputs to the model's [limits]")
    p.add_argument("--noise-q", type=common.nonnegative_float, default=0.0, help="measurement noise std on q")
    p.add_argument("--noise-qd", type=common.nonnegative_float, default=0.0, help="measurement noise std on qd")
    p.add_argument("--validate-draws", type=common.nonnegative_int, default=0,
                   help="after tuning, fly the gains on this many fresh draws (none used in training or held-out) "
                   "and back off towards the initial gains until --target-success is shown (0: no validation)")
    p.add_argument("--target-success", type=common.unit_interval, default=0.99,
                   help="success rate the validation must show: its one-sided 95 %% Clopper-Pearson lower bound "
                   "(0 failures in N draws bounds it by 0.05^(1/N))")  # fmt: skip
    p.add_argument("--popsize", type=common.positive_int, default=8, help="CMA-ES / TPE / random-search population")
    p.add_argument("--checkpoint-every", type=common.nonnegative_int, default=500,
                   help="control steps per jax.checkpoint chunk of the backward pass (0: none)")  # fmt: skip
    p.add_argument("--remat-step", action="store_true",
                   help="also rematerialise every step in the backward pass (least memory, slower)")  # fmt: skip
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    common.add_output_flags(p)
    common.add_process_flags(p)


def prepare(args):
    if args.resume and args.force:
        raise common.UsageError("--resume and --force contradict each other; give one")
    out = Path(args.out)
    if args.resume and not RunFiles.has_checkpoint(out):
        raise common.UsageError(f"--resume: no checkpoint in {out}; run once without --resume first")
    if args.validate_draws and not 0 < args.target_success < 1:
        raise common.UsageError(f"--target-success must be strictly between 0 and 1, got {args.target_success}")
    if args.validate_draws and failures_allowed(args.validate_draws, args.target_success) < 0:
        raise common.UsageError(
            f"--validate-draws {args.validate_draws} cannot show --target-success {args.target_success}: even with "
            f"no failure the 95 % lower bound is {success_lower_bound(args.validate_draws, args.validate_draws):.4%}; "
            f"use at least {math.ceil(math.log(0.05) / math.log(args.target_success))} draws"
        )
    _check_split_over_processes(args)
    if args.enforce_lemma2 and args.controller != "rise":
        raise common.UsageError(f"--enforce-lemma2 applies to the RISE controller only, not {args.controller}")
    model, nominal, scenario, duration = common.load_problem(args)
    gains = common.load_gains(args, args.controller, model, nominal)
    base = common.rollout_settings(args, duration, control=common.gains_control(args), record=False)
    settings = common.usage(
        base.replace,
        saturate=not args.no_saturation, noise_q=args.noise_q, noise_qd=args.noise_qd,
        checkpoint_every=args.checkpoint_every if args.checkpoint_every < base.n_steps else 0,
        remat_step=args.remat_step, thrust_margin=args.thrust_margin, tilt_margin=args.tilt_margin,
    )  # fmt: skip
    spec = common.uncertainty_spec(args)
    loss = common.usage(
        LossConfig, attitude_weight=args.attitude_weight, joint_weight=args.joint_weight,
        tool_weight=args.tool_weight, effort_weight=args.effort_weight, cvar_alpha=args.cvar,
        margin_weight=args.margin_weight, failure_cost=args.failure_cost, position_error=args.position_error,
        rate_weight=args.rate_weight, rate_limit=args.rate_limit,
        stability_weight=default_stability_weight(settings) if args.stability_weight is None else args.stability_weight,
        stability_limit=args.stability_limit, stability_every=args.stability_every,
    )  # fmt: skip
    config = common.usage(
        TuneConfig, method=args.method, iterations=args.iterations, draws=args.draws,
        heldout_draws=args.heldout_draws, eval_every=args.eval_every, lr=args.lr,
        lr_schedule=args.lr_schedule, fresh_draws=not args.fixed_draws, eps=args.eps,
        eps_final=args.eps_final, seed=args.seed, popsize=args.popsize, revert_factor=args.revert_factor,
    )  # fmt: skip
    frozen = tuple(n.strip() for n in args.freeze.split(",") if n.strip())
    bounds = common.usage(parse_bounds, args.bound)
    family = None
    if args.family is not None:
        family = common.usage(default_family, model.n_joints) if args.family == "default" else common.usage(
            load_family, args.family, model.n_joints)  # fmt: skip
    problem = Problem(model, nominal, scenario, args.controller, gains, settings, spec, loss,
                      scenario_name=str(args.scenario), family=family)  # fmt: skip
    common.usage(GainParametrization, args.controller, gains, frozen=frozen, bounds=bounds)  # names, bounds

    def work(out: Path) -> int:
        # Several processes (rise_jax.batch.processes): each computes its share of every batch
        # and the same iterates; process 0 alone prints and writes.
        writer = is_writer()
        say = common.say if writer else _quiet
        show = print if writer else _quiet
        lemma2 = None
        floors = bounds
        if args.enforce_lemma2:
            draws, _ = training_draw_set(problem, config)
            floors, lemma2 = common.usage(lemma2_floors, problem, draws, frozen, bounds)
        param = common.usage(
            GainParametrization, args.controller, gains, frozen=frozen, bounds=floors,
            enforce_theorem2=args.enforce_theorem2 or args.enforce_lemma2,
        )  # fmt: skip
        violations = theorem2_violations(args.controller, gains, model.n_joints)
        if violations and not args.enforce_theorem2:
            show(f"note: initial gains violate Theorem 2's 2*Lambda_2 > 1 on {', '.join(violations)} "
                  "(--enforce-theorem2 keeps it)")  # fmt: skip
        if param.projected:
            show(f"initial gains projected into their bounds on: {', '.join(sorted(set(param.projected)))}")
        start = time.perf_counter()
        if family is not None and family.end_effector is not None:
            say("sampling the family's tool paths: inverse kinematics for every draw (compiling…)")
        tuner = Tuner(problem, config, param)
        files = RunFiles(out, args.controller, control_of(settings.control), writer=writer)
        try:
            result = common.usage(run_tuning, tuner, files, resume=args.resume, log=say)
        except KeyboardInterrupt:
            say(f"stopped: best gains so far in {out / 'best_gains.json'}; continue with --resume")
            raise
        wall = time.perf_counter() - start
        final, validation = result["best_gains"], None
        if args.validate_draws:
            validation = validate_and_back_off(tuner, gains, final, args.validate_draws, args.target_success,
                                               log=say)  # fmt: skip
            final = validation.pop("gains")
            if not validation["reached"]:
                best = max((p["lower_bound"] or 0.0) for p in validation["points"])
                say(f"no point on the line back to the initial gains shows a success rate of "
                           f"{args.target_success:g} on {args.validate_draws} draws (best lower bound {best:.4%}); "
                           f"gains.json holds the tuned gains")  # fmt: skip
        if writer:
            save_gains(out / "gains.json", args.controller, final, files.control)
        report = {
            "controller": args.controller,
            "method": args.method,
            "initial": tuner.evaluate_heldout(gains),
            "tuned": tuner.evaluate_heldout(final),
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
        if family is not None:
            report["family"] = args.family
            rejections = getattr(tuner, "rejections", {})
            if rejections:
                heldout = rejections.get(HELD_OUT_STREAM)
                training = [r for stream, r in rejections.items() if stream != HELD_OUT_STREAM]
                report["family_rejections"] = {
                    "heldout": heldout._asdict() if heldout else None,
                    "other_draw_sets": {k: sum(getattr(r, k) for r in training) for k in Rejections._fields},
                }
            report["initial_on_scenario"] = tuner.evaluate_scenario(gains)
            report["tuned_on_scenario"] = tuner.evaluate_scenario(final)
        if validation is not None:
            report["validation"] = validation
        if lemma2 is not None:
            projected = {k: v for k, v in param.projected_entries.items() if k in ("Lambda_u3", "Lambda_f3")}
            report["lemma2"] = dict(lemma2, projected=projected)
        if not writer:
            return 0
        write_json(out / "report.json", _json_safe(report))
        plot_learning_curves(out / "history.csv", out / "learning_curves.png", title=f"{args.controller} / {args.method}")
        i, t = report["initial"], report["tuned"]
        print(
            f"held-out mean cost {i['mean_cost']:.4g} -> {t['mean_cost']:.4g}; success {i['success_rate']:.0%} -> "
            f"{t['success_rate']:.0%}; median final-window RMS CoM error, estimated (controllable) "
            f"{_mm(i, schema.HEADLINE)} -> {_mm(t, schema.HEADLINE)}, true {_mm(i, schema.TRUE_ERROR)} -> "
            f"{_mm(t, schema.TRUE_ERROR)}; {report['rollouts_used']} rollouts, {wall:.0f} s -> {out}"
        )
        if validation is not None:
            if not validation["reached"]:
                return 1  # the run is complete, but it could not show the target: scripts can tell
            chosen = validation["points"][-1]
            print(f"validated: {chosen['successes']}/{chosen['trials']} fresh draws ok at a = {validation['fraction']:.2f} "
                  f"of the way from the initial to the tuned gains; success rate >= {chosen['lower_bound']:.4%} "
                  f"(one-sided 95 % Clopper-Pearson), target {args.target_success:g}")  # fmt: skip
        return 0

    return work


def _check_split_over_processes(args) -> None:
    """Several processes split every batch over all their devices, so each batch must split evenly."""
    if jax.process_count() == 1:
        return
    n = jax.device_count()
    for flag, count in (("--draws", args.draws), ("--heldout-draws", args.heldout_draws)):
        if count % n:
            raise common.UsageError(f"{flag} {count} does not split over the {n} devices of the "
                                    f"{jax.process_count()} processes; use a multiple of {n}")  # fmt: skip


def _quiet(*_args, **_kwargs) -> None:
    """The log of a process other than 0: process 0 prints for the run."""


def _mm(report: dict, name: str) -> str:
    return schema.format_mm(report.get("median_" + name))


def _json_safe(doc):
    """NaN and inf (e.g. a cost where every draw failed) as null: JSON has no such numbers."""
    if isinstance(doc, dict):
        return {k: _json_safe(v) for k, v in doc.items()}
    if isinstance(doc, (list, tuple)):
        return [_json_safe(v) for v in doc]
    if isinstance(doc, float) and not math.isfinite(doc):
        return None
    return doc


def plot_learning_curves(history_csv: Path, png: Path, title: str = "") -> None:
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
    write_figure(png, fig, dpi=110)
    plt.close(fig)


COMMAND = common.Command(
    name="tune",
    help="tune gains by gradient over uncertainty draws -> gains.json, report.json",
    description=__doc__,
    add_arguments=add_arguments,
    prepare=prepare,
)
