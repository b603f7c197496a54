"""What every ``rise-jax`` subcommand shares: the command record, flag groups defined once,
value checks, and the problem loader.

A subcommand registers only the flag groups it uses, so no command accepts a flag it
ignores. Every numeric flag is checked by its argparse type (finite, in range) before any
work starts; errors found after parsing are :class:`UsageError` (one line, exit 2).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

import jax

from rise_jax.batch.processes import DEFAULT_HEARTBEAT_S, DEFAULT_TIMEOUT_S
from rise_jax.batch.uncertainty import UncertaintySpec
from rise_jax.cli import (  # noqa: F401 -- defined with the standard library alone (rise_jax.cli)
    Command,
    UsageError,
    say,
    take_warnings,
    warn,
)
from rise_jax.controllers import (
    CONTROLLERS,  # noqa: F401 -- every command's --controller choices
    ControlSettings,
)
from rise_jax.controllers.gains import theorem2_violations
from rise_jax.loop.problem import check_settings_horizon, resolve_gains, resolve_gains_control
from rise_jax.loop.problem import load_problem as resolve_problem
from rise_jax.loop.realism import load_realism
from rise_jax.loop.rollout import Judging, Numerics, SimSettings, Vehicle

DISTRIBUTIONS = ("uniform", "normal", "scale")


# --- value checks (argparse types: a bad value is a one-line usage error) ------------------


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return value


def finite_float(text: str) -> float:
    return _number(text)


def positive_float(text: str) -> float:
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def nonnegative_float(text: str) -> float:
    value = _number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def positive_or_inf(text: str) -> float:
    """A bound that may be switched off with ``inf``."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0 (inf: no bound), got {text}")
    return value


def time_step(text: str) -> float:
    value = positive_float(text)
    if value > 0.1:
        raise argparse.ArgumentTypeError(f"must be at most 0.1 s (RK4 cannot resolve the attitude loop beyond), got {text}")
    return value


def com_offset(text: str) -> float:
    value = nonnegative_float(text)
    if value > 10.0:
        raise argparse.ArgumentTypeError(f"must be at most 10 m (a CoM offset per axis), got {text}")
    return value


def fraction_open(text: str) -> float:
    value = _number(text)
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"must be strictly between 0 and 1, got {text}")
    return value


def unit_interval(text: str) -> float:
    value = _number(text)
    if not 0 <= value <= 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def _integer(text: str, low: int, high: int, range_text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"must be {range_text}, got {text}")
    return value


def positive_int(text: str) -> int:
    return _integer(text, 1, 10**9, ">= 1 (and at most 1e9)")


def nonnegative_int(text: str) -> int:
    return _integer(text, 0, 2**31 - 1, "in [0, 2^31 - 1]")


# --- flag groups -------------------------------------------------------------------------


def add_problem_flags(p: argparse.ArgumentParser) -> None:
    """What is simulated: scenario, model, disturbance, horizon, precision."""
    p.add_argument("--scenario", default="2", help="1 (regulation), 2 (circle) or a scenario TOML file")
    p.add_argument("--model", default=None, help="model file, TOML or URDF (default: the paper's arm)")
    p.add_argument("--no-disturbance", action="store_true", help="drop the scenario's disturbance")
    p.add_argument("--duration", type=positive_float, default=None, help="s (default: the scenario file's, else 15)")
    precision = p.add_mutually_exclusive_group()
    precision.add_argument("--float32", action="store_true",
                           help="simulate in float32 (default: float64 on CPUs, float32 on GPUs and TPUs)")  # fmt: skip
    precision.add_argument("--float64", action="store_true", help="simulate in float64, also on an accelerator")


def add_rollout_flags(p: argparse.ArgumentParser) -> None:
    """How the closed loop is integrated and judged."""
    p.add_argument("--dt", type=time_step, default=1e-3, help="plant RK4 step, s (<= 0.1)")
    p.add_argument("--control-every", type=positive_int, default=1, help="plant steps per control period")
    p.add_argument(
        "--filter-wn", type=positive_float, default=None,
        help="roll/pitch command filter wn, rad/s (default: the gains file's \"control\" entry, else 100)",
    )  # fmt: skip
    p.add_argument(
        "--attitude-reference", choices=("auto", "filtered", "raw"), default=None,
        help="desired roll/pitch: eq. (9) directly (raw), the command filter's output, or the controller's choice "
        "(default: the gains file's \"control\" entry, else auto)",
    )  # fmt: skip
    p.add_argument(
        "--max-position-error", type=positive_or_inf, default=2.0,
        help="m: a CoM error norm above this ends the rollout with status tracking-lost (inf: no bound)",
    )  # fmt: skip
    add_realism_flag(p)


def add_realism_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--realism", default="ideal",
        help="the vehicle's sensors, estimator and actuators: ideal, lab, harsh, or a realism profile TOML file",
    )  # fmt: skip


def add_saturation_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--saturate", action="store_true",
                   help="clip the applied input to the model's [limits] (tune clips unless --no-saturation)")


def add_sign_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sign", choices=("exact", "smooth"), default="exact", help="sign function of the robust terms")
    p.add_argument("--eps", type=positive_float, default=1e-2, help="width of the smooth sign tanh(x/eps)")


def add_sampling_flags(p: argparse.ArgumentParser, draws_default: int | None) -> None:
    """Uncertainty draws (montecarlo, tune, check-gains)."""
    if draws_default is None:
        p.add_argument("--draws", type=positive_int, required=True, help="number of uncertainty draws")
    else:
        p.add_argument("--draws", type=positive_int, default=draws_default, help="number of uncertainty draws")
    p.add_argument(
        "--uncertainty", type=nonnegative_float, default=0.3,
        help="size x of the relative mass/inertia errors: uniform half-width, normal sigma, "
        "or the fixed error of --distribution scale (0.3 = the paper's x1.3)",
    )  # fmt: skip
    p.add_argument("--distribution", choices=DISTRIBUTIONS, default="uniform", help="how the errors are drawn")
    p.add_argument("--com-offset", type=com_offset, default=0.0, help="m, link CoM offset size per axis (<= 10)")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="draw i uses fold_in(PRNGKey(seed), i)")


def add_output_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output folder (created; locked while the run uses it)")
    p.add_argument("--force", action="store_true", help="overwrite an output folder that holds a previous run")
    p.add_argument(
        "--no-cache", action="store_true",
        help="do not use the persistent compilation cache (also: RISE_JAX_NO_CACHE=1)",
    )  # fmt: skip


def add_process_flags(p: argparse.ArgumentParser) -> None:
    """Several processes on JAX's distributed runtime (rise_jax.batch.processes; docs/cluster.md)."""
    g = p.add_argument_group("several processes (jax.distributed; docs/cluster.md)")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT", help="address of process 0, the same in every process")
    g.add_argument("--num-processes", type=positive_int, default=None, metavar="N", help="processes in the run")
    g.add_argument("--process-id", type=nonnegative_int, default=None, metavar="I", help="this process, 0 .. N-1")
    g.add_argument("--cluster", action="store_true", help="read the processes from the cluster scheduler (e.g. SLURM)")
    g.add_argument("--join-timeout", type=positive_int, default=DEFAULT_TIMEOUT_S, metavar="S",
                   help=f"s to wait for every process to join (default {DEFAULT_TIMEOUT_S})")  # fmt: skip
    g.add_argument("--heartbeat-timeout", type=positive_int, default=DEFAULT_HEARTBEAT_S, metavar="S",
                   help=f"s of silence after which a process counts as dead and the run ends (default {DEFAULT_HEARTBEAT_S})")  # fmt: skip


# --- loading -------------------------------------------------------------------------------


def usage(fn: Callable, *args, **kwargs):
    """Call ``fn``; a ValueError (the library's bad-input error) becomes a UsageError."""
    try:
        return fn(*args, **kwargs)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def uses_float32(float32: bool, float64: bool, backend: str) -> bool:
    """The precision a command runs in: the flag given, else float64 on CPUs and float32 on
    accelerators (where float64 is many times slower; docs/results.md checks float32's errors)."""
    if float32 or float64:
        return bool(float32)
    return backend != "cpu"


def configure_precision(args) -> None:
    """Resolve ``args.float32`` (:func:`uses_float32`) and set JAX's precision to it."""
    args.float32 = uses_float32(args.float32, getattr(args, "float64", False), jax.default_backend())
    jax.config.update("jax_enable_x64", not args.float32)


def load_problem(args):
    """(model, nominal, scenario, duration) from the problem flags; UsageError on bad input."""
    configure_precision(args)
    return usage(resolve_problem, args.model, args.scenario, disturbance=not args.no_disturbance)


def load_gains(args, controller: str, model, nominal, path=None):
    return usage(resolve_gains, controller, path if path is not None else args.gains, model, nominal)


def gains_control(args, paths=None) -> dict:
    """The controller settings the gains files carry ("control" entries; {} for shipped gains).

    ``paths``: the gains files (default: ``--gains``). Files that ask for different
    settings are a UsageError unless the flags choose.
    """
    paths = [getattr(args, "gains", None)] if paths is None else list(paths)
    blocks = {str(path) if path is not None else "shipped gains": usage(resolve_gains_control, path) for path in paths}
    distinct = {tuple(sorted(b.items())) for b in blocks.values()}
    if len(distinct) > 1:
        chosen = getattr(args, "filter_wn", None) is not None and getattr(args, "attitude_reference", None) is not None
        if not chosen:
            raise UsageError(
                f"the gains files ask for different command filters ({'; '.join(f'{p}: {b}' for p, b in blocks.items())}); "
                "choose one with --filter-wn and --attitude-reference"
            )
    return next(iter(blocks.values()), {})


def rollout_settings(args, duration: float, control: dict | None = None, **overrides):
    """SimSettings from the rollout (and, where registered, sign) flags.

    ``control``: the gains file's "control" entry (:func:`gains_control`); a flag given
    on the command line wins over it, and it wins over the defaults.
    """
    from_file = control or {}
    default = ControlSettings()

    def chosen(key: str):  # the flag of the same name, else the file's entry, else the default
        value = getattr(args, key, None)
        return value if value is not None else from_file.get(key, getattr(default, key))

    period = args.dt * args.control_every
    if period > 0.1:
        raise UsageError(
            f"control period --dt x --control-every = {period:g} s is longer than 0.1 s; lower --control-every"
        )

    def build():
        control = ControlSettings(
            sign=getattr(args, "sign", "exact"),
            sign_eps=getattr(args, "eps", 1e-2),
            filter_wn=chosen("filter_wn"),
            filter_zeta=chosen("filter_zeta"),
            attitude_reference=chosen("attitude_reference"),
        )
        realism = load_realism(args.realism)
        settings = SimSettings(
            numerics=Numerics(duration=args.duration or duration, dt=args.dt, control_every=args.control_every),
            vehicle=Vehicle(realism=realism, saturate=getattr(args, "saturate", False)),
            judging=Judging(max_position_error=args.max_position_error),
            control=control,
        ).replace(**overrides)
        check_settings_horizon(settings)
        return settings

    return usage(build)


def uncertainty_spec(args, **extra):
    flags = {"magnitude": "--uncertainty", "com_offset": "--com-offset"}
    values = {"magnitude": args.uncertainty, "com_offset": args.com_offset, **extra}
    for name, value in values.items():
        try:
            UncertaintySpec(args.distribution, **{name: value})
        except ValueError as exc:
            flag = flags.get(name, "--" + name.replace("_", "-"))
            raise UsageError(f"{flag} {value}: {exc}") from None
    return UncertaintySpec(args.distribution, **values)


def warn_theorem2(controller: str, gains: dict, n_joints: int) -> None:
    violations = theorem2_violations(controller, gains, n_joints)
    if violations:
        warn(f"gains violate Theorem 2's 2*Lambda_2 > 1 on {', '.join(violations)}")
