"""``rise-jax montecarlo``: robustness of one or more controllers over uncertainty draws.

Writes summary.json, draws.csv and final_rms_error.png (one histogram panel per
controller). Every controller sees the same draws (same seed -> same plants). Progress:
one line per chunk on stderr.

The run streams: each finished chunk goes to chunks/ (and its rows to draws.csv) at once,
and only a few numbers per draw stay in memory. A run stopped in any way continues with
--resume, skipping the chunks on disk; its files then equal an uninterrupted run's
(rise_jax.reports.montecarlo_stream). --first-draw splits one run over several: draws
0..N-1 and N..2N-1 of a seed are the two halves of the 2N-draw run.

With --keep-worst K, the K worst draws of each controller (failures first, the earliest
first; then the largest final-window RMS true-CoM error) are run again alone with their
trajectory recorded: worst/draw_<i>/ (worst/<controller>/draw_<i>/ for several
controllers) holds trajectory.npz and metrics.json as ``rise-jax simulate`` writes them,
and worst/worst.json the ranking. ``rise-jax view`` and ``rise_jax.reports.animation.animate``
replay them.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np

from rise_jax.batch.chunk_store import FOLDER as CHUNKS_FOLDER
from rise_jax.batch.chunk_store import ChunkStore, StoreMismatch, digest
from rise_jax.batch.montecarlo import (
    check_draw_range, chunk_size, draw_mesh, estimate_seconds, make_draw_simulator, rank_worst,
)  # fmt: skip
from rise_jax.cli import common
from rise_jax.files.output_files import write_json, write_npz
from rise_jax.loop import metrics as schema
from rise_jax.reports.montecarlo_report import settings_dict, summarize_draws, write_summary
from rise_jax.reports.montecarlo_stream import ControllerRun, rebuild_csv, run_chunks, stream_controller

MAX_SECONDS_WITHOUT_YES = 86400.0  # a day
# tolerance flag -> per-draw metric (rise_jax.loop.metrics.SCALAR_METRICS)
TOLERANCES = {
    "tol_position": "final_rms_position_error_norm_m",
    "tol_estimate": "final_rms_com_estimate_error_norm_m",
    "tol_max_position": "max_abs_position_error_any_axis_m",
    "tol_attitude": "final_rms_attitude_error_norm_rad",
    "tol_joint": "final_rms_joint_error_norm_rad",
}


def add_arguments(p) -> None:
    common.add_problem_flags(p)
    common.add_rollout_flags(p)
    common.add_sign_flags(p)
    common.add_saturation_flag(p)
    common.add_sampling_flags(p, draws_default=None)
    p.add_argument("--controller", default="rise", help="rise, dob, asmc or a comma list (rise,dob,asmc)")
    p.add_argument("--gains", default=None, help="gains JSON, one per controller (comma list, same order)")
    p.add_argument("--chunk", type=common.positive_int, default=64, help="draws per compiled batch (memory bound)")
    p.add_argument("--disturbance-amplitude", type=common.nonnegative_float, default=0.0,
                   help="relative disturbance amplitude error")  # fmt: skip
    p.add_argument("--disturbance-phase", type=common.nonnegative_float, default=0.0,
                   help="rad, disturbance phase shift size")  # fmt: skip
    p.add_argument("--tol-position", type=common.nonnegative_float, default=None,
                   help="m, tolerance on the final-window RMS true-CoM error norm")  # fmt: skip
    p.add_argument("--tol-estimate", type=common.nonnegative_float, default=None,
                   help="m, tolerance on the final-window RMS estimated-CoM error norm")  # fmt: skip
    p.add_argument("--tol-max-position", type=common.nonnegative_float, default=None,
                   help="m, tolerance on the max |CoM error| over axes and time")  # fmt: skip
    p.add_argument("--tol-attitude", type=common.nonnegative_float, default=None,
                   help="rad, tolerance on the final-window RMS attitude error norm")  # fmt: skip
    p.add_argument("--tol-joint", type=common.nonnegative_float, default=None,
                   help="rad, tolerance on the final-window RMS joint error norm")  # fmt: skip
    p.add_argument("--confidence", type=common.fraction_open, default=0.95,
                   help="level of the Clopper-Pearson intervals")  # fmt: skip
    p.add_argument("--yes", action="store_true", help="run even when the estimated time is beyond a day")
    p.add_argument(
        "--keep-worst", type=common.nonnegative_int, default=0, metavar="K",
        help="run the K worst draws of each controller again with recording -> worst/draw_<i>/trajectory.npz",
    )  # fmt: skip
    p.add_argument("--first-draw", type=common.nonnegative_int, default=0, metavar="I",
                   help="index of the first draw (default 0): runs draws I .. I+draws-1 of the seed")  # fmt: skip
    p.add_argument("--target-failure-rate", type=common.fraction_open, default=None, metavar="R",
                   help="report how many clean draws show a failure rate below R, and whether this run does")  # fmt: skip
    p.add_argument("--resume", action="store_true", help="continue the run in --out, skipping the chunks on disk")
    common.add_output_flags(p)
    common.add_process_flags(p)


def _controllers(text: str) -> list[str]:
    names = [c.strip() for c in text.split(",")]
    for c in names:
        if c not in common.CONTROLLERS:
            raise common.UsageError(f"unknown controller {c!r} in --controller; choose from {', '.join(common.CONTROLLERS)}")
    if len(set(names)) != len(names):
        raise common.UsageError(f"--controller lists a controller twice: {text}")
    return names


def _gains_files(text, controllers) -> list:
    if text is None:
        return [None] * len(controllers)
    files = [f.strip() for f in text.split(",")]
    if len(files) != len(controllers):
        raise common.UsageError(
            f"--gains gives {len(files)} file(s) for {len(controllers)} controller(s); give one per controller, "
            "comma-separated in --controller order"
        )
    return files


def prepare(args):
    if args.resume and args.force:
        raise common.UsageError("--resume and --force contradict each other; give one")
    controllers = _controllers(args.controller)
    files = _gains_files(args.gains, controllers)
    spec = common.uncertainty_spec(
        args, disturbance_amplitude=args.disturbance_amplitude, disturbance_phase=args.disturbance_phase
    )
    common.usage(check_draw_range, args.first_draw, args.draws)
    tolerances = {m: getattr(args, a) for a, m in TOLERANCES.items() if getattr(args, a) is not None}
    model, nominal, scenario, duration = common.load_problem(args)
    settings = common.rollout_settings(args, duration, control=common.gains_control(args, files), record=False)
    gains = {}
    for controller, path in zip(controllers, files):  # every input resolved before any compile
        gains[controller] = common.load_gains(args, controller, model, nominal, path=path)
        common.warn_theorem2(controller, gains[controller], model.n_joints)
    _check_run_time(args, settings, len(controllers))
    mesh = _mesh(min(args.chunk, args.draws))
    size = chunk_size(args.chunk, args.draws, mesh.devices.size)
    fingerprint = _fingerprint(args, spec, settings, gains, model, nominal, scenario, controllers, size)
    if args.resume:  # before the run starts, so that the error comes alone
        common.usage(ChunkStore(Path(args.out) / CHUNKS_FOLDER, fingerprint).check)

    def work(out: Path) -> int:
        key = jax.random.PRNGKey(args.seed)
        writer = jax.process_index() == 0
        store = common.usage(ChunkStore.open, out / CHUNKS_FOLDER, fingerprint, resume=args.resume, writer=writer)
        csv_path = out / "draws.csv"
        try:
            runs = _stream(store, csv_path, writer, key)
        except StoreMismatch as exc:  # a chunk file damaged outside this program
            raise common.UsageError(str(exc)) from None
        summary = build_summary(args, spec, tolerances, runs, settings, gains)
        if writer:
            title = f"scenario {args.scenario}, {spec.distribution} {spec.magnitude:g}, {args.draws} draws"
            write_summary(out, summary, {r.controller: r.values for r in runs}, {r.controller: r.ok for r in runs},
                          settings, tolerance=tolerances.get(schema.TRUE_ERROR), title=title)  # fmt: skip
        if args.keep_worst:
            keep_worst(args, out, runs, model, nominal, gains, scenario, spec, settings, key)
        if writer:
            for name, block in summary["controllers"].items():
                print(_result_line(name, block))
            print(f"-> {out}")
        return 0

    def _stream(store, csv_path, writer, key):
        """Every controller's chunks run or loaded, draws.csv rebuilt in order (a damaged chunk: DamagedChunk)."""
        rebuild_csv(csv_path, store, {c: store.done(c) for c in controllers})
        runs = []
        for controller in controllers:
            if writer:
                common.say(f"{controller}: compiling…" if not store.done(controller) else f"{controller}: resuming…")
            runs.append(stream_controller(
                store, csv_path, model, controller, nominal, gains[controller], scenario, spec, key, args.draws,
                settings, args.chunk, mesh, first_draw=args.first_draw, disturbance=spec.randomises_disturbance,
                on_chunk=_progress(controller),
            ))  # fmt: skip
        rebuild_csv(csv_path, store, {run.controller: run_chunks(run) for run in runs})
        return runs

    return work


def _result_line(name: str, block: dict) -> str:
    """The line a controller's result prints: success, the errors' medians, the rare-event view, speed."""
    stats = block["metrics"]
    low, high = block["success_ci"]
    rare = block["rare_events"]
    rate = block["draws_per_second"]
    speed = f"{rate:.2f} draws/s" if rate is not None else "no draw run here"
    line = (
        f"{name}: {block['successes']}/{block['draws']} ok ({100 * block['success_rate']:.1f} %, "
        f"{100 * block['confidence']:.0f} % CI [{100 * low:.1f}, {100 * high:.1f}] %); failure rate <= "
        f"{100 * rare['failure_upper_bound']:.3g} % (one-sided {100 * block['confidence']:.0f} %); final-window RMS "
        f"CoM error median: estimated (controllable) {schema.format_mm(stats[schema.HEADLINE]['median'])}, "
        f"true {schema.format_mm(stats[schema.TRUE_ERROR]['median'])}, offset floor "
        f"{schema.format_mm(stats[schema.FLOOR]['median'])}; {speed}, wall {block['wall_time_s']:.0f} s"
    )
    target = rare.get("target")
    if target is not None:
        verdict = "shown" if target["shown"] else "not shown"
        line += (f"; failure rate < {target['failure_rate']:g}: {verdict} (needs {target['clean_draws_needed']} "
                 "clean draws)")  # fmt: skip
    return line


def _fingerprint(args, spec, settings, gains, model, nominal, scenario, controllers, size) -> dict:
    """What a resumed run must share with the run whose chunks it continues."""
    return {
        "controllers": controllers,
        "gains": digest({c: gains[c] for c in controllers}),
        "model": digest(tuple(nominal), model.n_joints),
        "scenario": digest(tuple(scenario.reference), tuple(scenario.disturbance)),
        "uncertainty": dataclasses.asdict(spec),
        "seed": args.seed,
        "first_draw": args.first_draw,
        "draws": args.draws,
        "chunk": size,
        "dtype": "float32" if args.float32 else "float64",
        "settings": settings.as_dict(without=("memory",)),
    }


def keep_worst(args, out: Path, results: list[ControllerRun], model, nominal, gains, scenario, spec, settings, key) -> dict:
    """Run each controller's ``--keep-worst`` worst draws again alone, recorded, into out/worst/.

    Returns worst.json's document: per controller, the ranked draws with their folder,
    status, failure time and final-window RMS true-CoM error (the batch's and the re-run's).
    """
    several = len(results) > 1
    ranking = {}
    for result in results:
        simulate = make_draw_simulator(model, result.controller, nominal, scenario, spec, settings)
        errors = result.values[schema.TRUE_ERROR]
        rows = []
        positions = rank_worst(result.status, result.failure_step, errors, args.keep_worst)
        common.say(f"{result.controller}: recording the {len(positions)} worst draw(s)…")
        for rank, pos in enumerate(positions, start=1):
            index = int(result.indices[pos])
            rerun = simulate(gains[result.controller], key, index)
            folder = out / "worst" / (result.controller if several else "") / f"draw_{index}"
            metrics = schema.rollout_dict(jax.tree.map(np.asarray, rerun.metrics), settings)
            metrics.update(
                controller=result.controller, draw=index, rank=rank, seed=args.seed, key=f"fold_in(PRNGKey({args.seed}), {index})",
                scenario=args.scenario, model=_model_record(args.model),
            )  # fmt: skip
            if jax.process_index() == 0:
                folder.mkdir(parents=True, exist_ok=True)
                write_json(folder / "metrics.json", metrics)
                write_npz(folder / "trajectory.npz", {k: np.asarray(v) for k, v in rerun.trajectory._asdict().items()})
            rows.append({
                "rank": rank, "draw": index, "folder": str(folder.relative_to(out)), "status": metrics["status"],
                "failure_time_s": metrics["failure_time_s"], schema.TRUE_ERROR: _finite(errors[pos]),
                f"rerun_{schema.TRUE_ERROR}": metrics[schema.TRUE_ERROR],
            })  # fmt: skip
        ranking[result.controller] = rows
    doc = {"order": "failures first (earliest failure first), then the largest " + schema.TRUE_ERROR,
           "controllers": ranking}  # fmt: skip
    if jax.process_index() == 0:
        write_json(out / "worst" / "worst.json", doc)
        for controller, rows in ranking.items():
            shown = ", ".join(f"draw {r['draw']} ({r['status']})" for r in rows)
            print(f"{controller}: worst draws recorded: {shown} -> {out / 'worst'}")
    return doc


def _model_record(model) -> str:
    """The model as a run records it: "paper", or the file's absolute path."""
    return "paper" if model is None else str(Path(model).resolve())


def _finite(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def _mesh(chunk: int):
    """The draw mesh, on no more devices than a chunk has draws (more would only run padding)."""
    devices = jax.devices()
    if jax.process_count() == 1 and len(devices) > chunk:
        devices = devices[:chunk]
    return draw_mesh(devices)


def _check_run_time(args, settings, n_controllers: int) -> None:
    """Refuse a run estimated beyond a day (a lower bound, rise_jax.batch.montecarlo) without --yes."""
    if args.yes:
        return
    n_devices = min(jax.device_count(), args.chunk, args.draws)
    seconds = estimate_seconds(args.draws * n_controllers, settings, n_devices, jax.default_backend())
    if seconds is not None and seconds > MAX_SECONDS_WITHOUT_YES:
        raise common.UsageError(
            f"--draws {args.draws}: this run would take at least {seconds / 86400:.3g} days ({seconds:.3g} s) on "
            f"{n_devices} CPU device(s); use fewer --draws or a shorter --duration, or pass --yes to run it anyway"
        )


def _progress(controller):
    if jax.process_index() != 0:  # multi-host: one progress line per chunk, not one per process
        return None

    def show(p):
        rate = p.done / max(p.elapsed_s - p.compile_s, 1e-9)
        eta = (p.total - p.done) / rate if rate > 0 else float("nan")
        common.say(
            f"{controller}: chunk {p.chunk}/{p.n_chunks}, {p.done}/{p.total} draws, {p.ok} ok, "
            f"{rate:.2f} draws/s, elapsed {p.elapsed_s:.0f} s (compile {p.compile_s:.0f} s), ETA {eta:.0f} s"
        )

    return show


def build_summary(args, spec, tolerances, results, settings, gains) -> dict:
    """summary.json: shared settings, one block per controller (a single one also at top level).

    Every block records the gains it ran with, so a summary can be reproduced after the
    shipped gains files or defaults change.
    """
    blocks = {}
    for r in results:
        blocks[r.controller] = summarize_draws(r.controller, r.status, r.failure_step, r.values, settings, tolerances,
                                               args.confidence, args.target_failure_rate)  # fmt: skip
        blocks[r.controller].update(r.timing())
    for name, values in gains.items():
        blocks[name]["gains"] = {k: np.asarray(v, np.float64).tolist() for k, v in values.items()}
    summary = {
        "draws": args.draws,
        "first_draw": args.first_draw,
        "confidence": args.confidence,
        "settings": {
            "scenario": args.scenario,
            "model": args.model or "paper",
            "controllers": [r.controller for r in results],
            "gains": args.gains,
            "uncertainty": dataclasses.asdict(spec),
            "seed": args.seed,
            "key": f"fold_in(PRNGKey({args.seed}), draw)",
            "chunk": min(args.chunk, args.draws),
            **settings_dict(settings),
            "disturbance": not args.no_disturbance,
            "dtype": "float32" if args.float32 else "float64",
            "devices": [str(d) for d in jax.devices()],
            "tolerances": tolerances,
        },
        "controllers": blocks,
    }
    if len(blocks) == 1:
        summary.update(next(iter(blocks.values())))
    return summary


COMMAND = common.Command(
    name="montecarlo",
    help="uncertainty draws -> summary.json, draws.csv, histogram",
    description=__doc__,
    add_arguments=add_arguments,
    prepare=prepare,
)
