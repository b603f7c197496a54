"""The ``rise-jax`` command line: thin subcommands over the library.

Bad input exits with code 2 and one line saying what is wrong and how to fix it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


class _Parser(argparse.ArgumentParser):
    """argparse, but errors are one line (no usage dump) and exit code 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


class UsageError(Exception):
    """Bad input found after parsing (files, values); reported as one line, exit 2."""


def _positive_float(text):
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="2", help="1 (regulation), 2 (circle) or a scenario TOML file")
    p.add_argument("--model", default=None, help="model TOML file (default: the paper's arm)")
    p.add_argument("--uncertainty", type=float, default=0.3, help="true masses/inertias = (1 + x) * nominal")
    p.add_argument("--no-disturbance", action="store_true", help="drop the scenario's disturbance")
    p.add_argument("--dt", type=_positive_float, default=1e-3, help="plant RK4 step, s")
    p.add_argument("--control-every", type=int, default=1, help="plant steps per control period")
    p.add_argument("--duration", type=_positive_float, default=None, help="s (default: scenario's, else 15)")
    p.add_argument("--sign", choices=("exact", "smooth"), default="exact")
    p.add_argument("--eps", type=_positive_float, default=1e-2, help="width of the smooth sign")
    p.add_argument("--filter-wn", type=_positive_float, default=100.0, help="command filter wn, rad/s")
    p.add_argument(
        "--attitude-reference", choices=("auto", "filtered", "raw"), default="auto",
        help="desired roll/pitch: eq. (9) directly (raw), the command filter's output, or the controller's choice",
    )
    p.add_argument("--float32", action="store_true", help="simulate in float32 (default float64)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="rise-jax", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sim = sub.add_parser("simulate", help="one closed-loop rollout -> metrics.json, trajectory.npz, errors.png")
    _add_common(sim)
    sim.add_argument("--controller", choices=("rise", "dob", "asmc"), default="rise")
    sim.add_argument("--gains", default=None, help="gains JSON (default: the controller's shipped gains)")
    sim.add_argument("--out", required=True, help="output folder")
    from rise_jax.montecarlo_cli import add_parser as add_montecarlo
    from rise_jax.theory_cli import add_parser as add_check
    from tuning.cli import add_parser as add_tune

    add_montecarlo(sub)
    add_tune(sub)
    add_check(sub)
    from experiments.bench import add_arguments as add_bench

    add_bench(sub.add_parser("bench", help="throughput vs MuJoCo, gradient cost, 15 s rollout -> JSON"))
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from rise_jax.devices import use_cpu_cores

    use_cpu_cores()  # one JAX device per core; before any JAX work
    try:
        if args.command == "simulate":
            return _simulate(args)
        if args.command == "bench":
            from experiments.bench import run as run_bench

            return run_bench(args)
        if args.command == "tune":
            from tuning.cli import run as run_tune

            return run_tune(args)
        if args.command == "montecarlo":
            from rise_jax.montecarlo_cli import run as run_montecarlo

            return run_montecarlo(args)
        if args.command == "check-gains":
            from rise_jax.theory_cli import run as run_check

            return run_check(args)
    except UsageError as exc:
        print(f"rise-jax {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return 2


def load_problem(args, controller: str, warn: bool = True):
    """Resolve model, scenario, gains and settings from parsed args (raises UsageError)."""
    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    from rise_jax.gains import default_gains, load_gains, theorem2_violations
    from rise_jax.model import load_model, paper_model
    from rise_jax.references import paper_scenario
    from rise_jax.rollout import SimSettings

    try:
        model, nominal = paper_model() if args.model is None else load_model(args.model)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    duration = args.duration
    if args.scenario in ("1", "2"):
        scenario = paper_scenario(int(args.scenario), model.n_joints, disturbance=not args.no_disturbance)
    else:
        from rise_jax.scenario_file import load_scenario

        try:
            scenario, file_duration = load_scenario(args.scenario, model.n_joints)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        if args.no_disturbance:
            d = scenario.disturbance
            scenario = scenario._replace(disturbance=d._replace(offset=d.offset * 0, amplitude=d.amplitude * 0))
        duration = duration or file_duration
    if not 1.0 + args.uncertainty > 0:
        raise UsageError(f"--uncertainty {args.uncertainty} makes masses non-positive; use a value > -1")
    if args.control_every < 1:
        raise UsageError(f"--control-every must be >= 1, got {args.control_every}")
    try:
        if args.gains is None:
            gains = default_gains(controller, model.n_joints)
        else:
            _, gains = load_gains(args.gains, model.n_joints, controller=controller, warn=False)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    violations = theorem2_violations(controller, gains, model.n_joints)
    if violations and warn:
        print(f"warning: gains violate Theorem 2's 2*Lambda_2 > 1 on {', '.join(violations)}", file=sys.stderr)
    from rise_jax.controllers import ControlSettings

    settings = SimSettings(
        duration=duration or 15.0,
        dt=args.dt,
        control_every=args.control_every,
        control=ControlSettings(
            sign=args.sign, sign_eps=args.eps, filter_wn=args.filter_wn, attitude_reference=args.attitude_reference
        ),
    )
    return model, nominal, scenario, gains, settings


def _simulate(args) -> int:
    import jax
    import numpy as np

    controller = args.controller
    model, nominal, scenario, gains, settings = load_problem(args, controller)
    from rise_jax.plots import plot_tracking_errors
    from rise_jax.rollout import make_rollout, metrics_to_dict
    from rise_jax.uncertainty import scale_params

    true_params = scale_params(nominal, 1.0 + args.uncertainty)
    run = jax.jit(make_rollout(model, controller, settings))
    start = time.perf_counter()
    result = jax.block_until_ready(run(true_params, nominal, gains, scenario))
    wall = time.perf_counter() - start

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    metrics = metrics_to_dict(result.metrics)
    metrics["controller"] = controller
    metrics["wall_time_s"] = wall
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    traj = {k: np.asarray(v) for k, v in result.trajectory._asdict().items()}
    np.savez_compressed(out / "trajectory.npz", **traj)
    plot_tracking_errors({controller: result.trajectory}, out / "errors.png", title=f"{controller}, scenario {args.scenario}")
    if metrics["status"] != "ok":
        step = metrics["failure_step"]
        print(f"simulation failed: {metrics['status']} at control step {step} (t = {step * settings.control_period:.3f} s)")
    final = metrics["final_rms_position_error_m"]
    print(
        f"{controller}: status {metrics['status']}, final-5-s RMS CoM error "
        f"[{', '.join(f'{1e3 * v:.3f}' for v in final)}] mm, wall {wall:.1f} s -> {out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
