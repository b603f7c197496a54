"""``rise-jax simulate``: one closed-loop rollout -> metrics.json, trajectory.npz, errors.png, tool.png
(and rotors.png when the realism profile has rotors; with --animate FILE a 3-D animation
of the flight, FILE.gif or FILE.mp4, or with --frame T its still at T s, FILE.png).

The true plant is the nominal one with masses and inertias scaled by (1 + --scale);
the controller always uses the nominal parameters.
"""

from __future__ import annotations

import contextlib
import threading
import time
from pathlib import Path, PurePath

import jax
import numpy as np

from rise_jax.batch.uncertainty import scale_params
from rise_jax.cli import common
from rise_jax.files.output_files import write_json, write_npz
from rise_jax.files.programs import compile_program
from rise_jax.loop.metrics import format_mm, rollout_dict
from rise_jax.loop.realism import profile_summary
from rise_jax.loop.rollout import make_rollout
from rise_jax.reports.animation import animate, check_video_path, save_frame
from rise_jax.reports.plots import plot_rotors, plot_tool_path, plot_tracking_errors


def add_arguments(p) -> None:
    common.add_problem_flags(p)
    common.add_rollout_flags(p)
    common.add_sign_flags(p)
    common.add_saturation_flag(p)
    p.add_argument("--controller", choices=common.CONTROLLERS, default="rise", help="which controller")
    p.add_argument("--gains", default=None, help="gains JSON (default: the controller's shipped gains)")
    p.add_argument(
        "--scale", type=common.finite_float, default=0.0,
        help="true masses and inertias = (1 + x) x nominal (0.3: the paper's x1.3 plant)",
    )  # fmt: skip
    p.add_argument("--seed", type=common.nonnegative_int, default=0, help="seeds the sensor noise of a realism profile")
    p.add_argument(
        "--animate", default=None, metavar="FILE",
        help="also write a 3-D animation of the flight, FILE.gif or FILE.mp4 (a file name in the --out folder)",
    )  # fmt: skip
    p.add_argument("--animate-fps", type=common.positive_float, default=20.0, help="frames per second of --animate")
    p.add_argument("--animate-speed", type=common.positive_float, default=1.0,
                   help="simulated seconds per second of --animate")  # fmt: skip
    p.add_argument(
        "--frame", type=common.nonnegative_float, default=None, metavar="T",
        help="with --animate FILE.png: write the animation's still at T s instead",
    )  # fmt: skip
    common.add_output_flags(p)


def _animation_target(args, duration: float) -> str | None:
    """The checked --animate file name (None: no animation); UsageError on a bad one."""
    if args.animate is None:
        if args.frame is not None:
            raise common.UsageError("--frame T needs --animate FILE.png")
        return None
    name = PurePath(args.animate)
    if len(name.parts) != 1 or name.name in (".", ".."):
        raise common.UsageError(f"--animate {args.animate}: give a file name, written in the --out folder")
    if args.frame is not None:
        if name.suffix.lower() != ".png":
            raise common.UsageError(f"--animate {args.animate}: with --frame the still is a .png file")
        if args.frame > duration:
            raise common.UsageError(f"--frame {args.frame:g} is after the end of the {duration:g} s flight")
        return args.animate

    common.usage(check_video_path, args.animate)
    return args.animate


def _import_matplotlib() -> None:
    """Import what the figures use (matplotlib's Figure and Agg canvas, most of a second).

    Run in a thread while the rollout computes: XLA leaves the interpreter free, so on a
    second core the import costs the command no time. A failed import is left for the
    figures to report.
    """
    with contextlib.suppress(Exception):
        import matplotlib.backends.backend_agg
        import matplotlib.figure  # noqa: F401


def _write_animation(args, target: str, out: Path, result, model, nominal, rotors, metrics) -> None:
    common.say("drawing the animation…" if args.frame is None else "drawing the frame…")
    start = time.perf_counter()
    title = f"{args.controller}, scenario {args.scenario}"
    if args.frame is None:
        path = common.usage(animate, result.trajectory, model, nominal, out / target, fps=args.animate_fps,
                            speed=args.animate_speed, rotors=rotors, metrics=metrics, title=title)  # fmt: skip
        what = f"animation at {args.animate_fps:g} fps"
    else:
        path = common.usage(save_frame, result.trajectory, model, nominal, args.frame, out / target,
                            rotors=rotors, metrics=metrics, title=title)  # fmt: skip
        what = f"frame at t = {args.frame:g} s"
    print(f"{what}: {time.perf_counter() - start:.1f} s -> {path}")


def prepare(args):
    if not 1.0 + args.scale > 0:
        raise common.UsageError(f"--scale {args.scale} makes masses non-positive; use a value > -1")
    model, nominal, scenario, duration = common.load_problem(args)
    gains = common.load_gains(args, args.controller, model, nominal)
    settings = common.rollout_settings(args, duration, control=common.gains_control(args))
    target = _animation_target(args, settings.duration)
    common.warn_theorem2(args.controller, gains, model.n_joints)
    true_params = scale_params(nominal, 1.0 + args.scale)
    if not all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(true_params)):
        raise common.UsageError(f"--scale {args.scale} makes masses or inertias overflow; use a smaller value")

    def work(out: Path) -> int:
        run = jax.jit(make_rollout(model, args.controller, settings))
        if not settings.realism.ideal:
            common.say(profile_summary(settings.realism, model))
        common.say("compiling…")
        start = time.perf_counter()
        key = jax.random.PRNGKey(args.seed)
        # Traced once per model, controller and settings; a repeated run loads the program (rise_jax.files.programs).
        compiled = compile_program(run, (true_params, nominal, gains, scenario, key), (model, args.controller, settings))
        compile_s = time.perf_counter() - start
        preload = threading.Thread(target=_import_matplotlib, name="rise-jax-import-matplotlib", daemon=True)
        preload.start()
        start = time.perf_counter()
        result = jax.block_until_ready(compiled(true_params, nominal, gains, scenario, key))
        wall = time.perf_counter() - start
        metrics = rollout_dict(result.metrics, settings)
        metrics.update(controller=args.controller, scale=args.scale, compile_time_s=compile_s, wall_time_s=wall)
        write_json(out / "metrics.json", metrics)
        # Uncompressed: the traces are 15 % smaller compressed, at half a second of a 15 s run.
        write_npz(out / "trajectory.npz", {k: np.asarray(v) for k, v in result.trajectory._asdict().items()},
                  compress=False)  # fmt: skip
        rotors = settings.realism.rotor_set(model)
        window = min(settings.final_window, settings.duration)
        if metrics["status"] != "ok":
            print(f"simulation failed: {metrics['status']} at control step {metrics['failure_step']} "
                  f"(t = {metrics['failure_time_s']:.3f} s)")  # fmt: skip
        def shown(key):  # a failed rollout's errors describe its last good steps only
            return format_mm(metrics[key]) if metrics["status"] == "ok" else "n/a"

        print(
            f"{args.controller}: status {metrics['status']}; RMS error over the final {window:g} s: "
            f"estimated CoM (controllable) {shown('final_rms_com_estimate_error_m')}, "
            f"true CoM {shown('final_rms_position_error_m')}, tool {shown('final_rms_ee_error_m')}; "
            f"compile {compile_s:.1f} s, run {wall:.2f} s -> {out}",
            flush=rotors is None,  # seen before the figures are drawn
        )
        if rotors is not None:
            print(f"rotors: {metrics['rotor_limit_time_s']:.3f} s at a limit, peak setpoint "
                  f"{metrics['peak_rotor_command_N']:.2f} N of {float(max(rotors.thrust_max)):.2f} N, largest "
                  f"undelivered thrust {metrics['max_undelivered_thrust_N']:.3g} N, torque "
                  f"{metrics['max_undelivered_torque_Nm']:.3g} N m", flush=True)  # fmt: skip
        # The figures come after the printed results: drawing them is the slowest step left.
        preload.join()
        plot_tracking_errors({args.controller: result.trajectory}, out / "errors.png",
                             title=f"{args.controller}, scenario {args.scenario}")  # fmt: skip
        plot_tool_path({args.controller: result.trajectory}, out / "tool.png",
                       title=f"{args.controller}, scenario {args.scenario}: tool point")  # fmt: skip
        if rotors is not None:
            plot_rotors(result.trajectory, rotors, out / "rotors.png",
                        title=f"{args.controller}, scenario {args.scenario}, realism {settings.realism.name}: rotors")  # fmt: skip
        if target is not None:
            _write_animation(args, target, out, result, model, nominal, rotors, metrics)
        return 0

    return work


COMMAND = common.Command(
    name="simulate",
    help="one closed-loop rollout -> metrics.json, trajectory.npz, errors.png, tool.png",
    description=__doc__,
    add_arguments=add_arguments,
    prepare=prepare,
)
