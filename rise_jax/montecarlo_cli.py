"""``rise-jax montecarlo``: robustness of one or more controllers over uncertainty draws.

    rise-jax montecarlo --scenario {1,2,FILE} --controller rise[,dob,asmc] [--gains FILE[,FILE...]] \\
        --draws N --uncertainty 0.3 [--distribution uniform|normal|scale] [--seed S] [--chunk K] \\
        [--tol-position 0.05] [--confidence 0.95] --out DIR

Writes ``DIR/summary.json``, ``DIR/draws.csv`` and ``DIR/final_rms_position_error.png``
(one histogram per controller, side by side). Every controller sees the same draws
(same seed -> same plants). Progress: one line per chunk on stderr. Bad input exits with
code 2 and one line. Wired into ``rise_jax.cli`` via :func:`add_parser` / :func:`run`;
``python -m rise_jax.montecarlo_cli ...`` runs it standalone.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

# rise_jax.cli is imported inside the functions: rise_jax.cli imports this module to wire
# the subcommand, so a top-level import here would be circular.

CONTROLLERS = ("rise", "dob", "asmc")
DISTRIBUTIONS = ("uniform", "normal", "scale")
# CLI tolerance flag -> metric of rise_jax.montecarlo.SCALAR_METRICS
TOLERANCES = {
    "tol_position": "final_rms_position_error_m",
    "tol_max_position": "max_abs_position_error_m",
    "tol_attitude": "final_rms_attitude_error_rad",
    "tol_joint": "final_rms_joint_error_rad",
}
HISTOGRAM = "final_rms_position_error.png"


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``montecarlo`` subcommand to ``rise-jax``'s subparsers; returns it."""
    from rise_jax.cli import _add_common

    p = subparsers.add_parser(
        "montecarlo", help="uncertainty draws -> summary.json, draws.csv, histogram", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    _add_common(p)
    for action in p._actions:  # same flag as `simulate`, different meaning here
        if action.dest == "uncertainty":
            action.help = (
                "size x of the relative mass/inertia errors: uniform half-width, normal sigma, "
                "or the fixed error of --distribution scale (0.3 = the paper's x1.3)"
            )
    p.add_argument("--controller", default="rise", help="rise, dob, asmc or a comma list (rise,dob,asmc)")
    p.add_argument("--gains", default=None, help="gains JSON, one per controller (comma list, same order)")
    p.add_argument("--draws", type=int, required=True, help="number of uncertainty draws (> 0)")
    p.add_argument("--distribution", choices=DISTRIBUTIONS, default="uniform")
    p.add_argument("--seed", type=int, default=0, help="draw i uses fold_in(PRNGKey(seed), i)")
    p.add_argument("--chunk", type=int, default=64, help="draws per compiled batch (memory bound)")
    p.add_argument("--com-offset", type=float, default=0.0, help="m, link CoM offset size per axis (0: none)")
    p.add_argument("--disturbance-amplitude", type=float, default=0.0, help="relative disturbance amplitude error")
    p.add_argument("--disturbance-phase", type=float, default=0.0, help="rad, disturbance phase shift size")
    p.add_argument("--tol-position", type=float, default=None, help="m, final-window RMS CoM error tolerance")
    p.add_argument("--tol-max-position", type=float, default=None, help="m, max |CoM error| tolerance")
    p.add_argument("--tol-attitude", type=float, default=None, help="rad, final-window RMS attitude tolerance")
    p.add_argument("--tol-joint", type=float, default=None, help="rad, final-window RMS joint tolerance")
    p.add_argument("--confidence", type=float, default=0.95, help="level of the Clopper-Pearson intervals")
    p.add_argument("--out", required=True, help="output folder")
    return p


def _usage_error(message: str) -> Exception:
    from rise_jax.cli import UsageError

    return UsageError(message)


def _controllers(text: str) -> list[str]:
    names = [c.strip() for c in text.split(",")]
    for c in names:
        if c not in CONTROLLERS:
            raise _usage_error(f"unknown controller {c!r} in --controller; choose from {', '.join(CONTROLLERS)}")
    if len(set(names)) != len(names):
        raise _usage_error(f"--controller lists a controller twice: {text}")
    return names


def _gains_files(text, controllers) -> list:
    if text is None:
        return [None] * len(controllers)
    files = [f.strip() for f in text.split(",")]
    if len(files) != len(controllers):
        raise _usage_error(
            f"--gains gives {len(files)} file(s) for {len(controllers)} controller(s); give one per controller, "
            "comma-separated in --controller order"
        )
    return files


def _validate(args):
    """Everything checkable before JAX starts; returns (controllers, gains files, spec, tolerances)."""
    from rise_jax.uncertainty import UncertaintySpec

    controllers = _controllers(args.controller)
    files = _gains_files(args.gains, controllers)
    if args.draws <= 0:
        raise _usage_error(f"--draws must be a positive integer, got {args.draws}")
    if args.chunk <= 0:
        raise _usage_error(f"--chunk must be a positive integer, got {args.chunk}")
    if args.seed < 0:
        raise _usage_error(f"--seed must be >= 0, got {args.seed}")
    if not 0 < args.confidence < 1:
        raise _usage_error(f"--confidence must be strictly between 0 and 1 (e.g. 0.95), got {args.confidence}")
    flags = {"magnitude": "--uncertainty", "com_offset": "--com-offset"}
    flags.update(disturbance_amplitude="--disturbance-amplitude", disturbance_phase="--disturbance-phase")
    values = {k: getattr(args, "uncertainty" if k == "magnitude" else k) for k in flags}
    for name, flag in flags.items():
        try:
            UncertaintySpec(args.distribution, **{name: values[name]})
        except ValueError as exc:
            raise _usage_error(f"{flag} {values[name]}: {exc}") from None
    spec = UncertaintySpec(args.distribution, **values)
    tolerances = {}
    for attr, metric in TOLERANCES.items():
        value = getattr(args, attr)
        if value is not None:
            if not value >= 0 or value == float("inf"):
                raise _usage_error(f"--{attr.replace('_', '-')} must be a finite number >= 0, got {value}")
            tolerances[metric] = value
    return controllers, files, spec, tolerances


def run(args) -> int:
    """Run ``rise-jax montecarlo`` from parsed args; bad input -> one line on stderr, 2."""
    from rise_jax.cli import UsageError

    try:
        return _run(args)
    except UsageError as exc:
        print(f"rise-jax montecarlo: error: {exc}", file=sys.stderr)
        return 2


def _progress(controller):
    import jax

    if jax.process_index() != 0:  # multi-host: one progress line per chunk, not one per process
        return None

    def show(p):
        rate = p.done / max(p.elapsed_s - p.compile_s, 1e-9)
        eta = (p.total - p.done) / rate if rate > 0 else float("nan")
        print(
            f"{controller}: chunk {p.chunk}/{p.n_chunks}, {p.done}/{p.total} draws, {p.ok} ok, "
            f"{rate:.2f} draws/s, elapsed {p.elapsed_s:.0f} s (compile {p.compile_s:.0f} s), ETA {eta:.0f} s",
            file=sys.stderr,
            flush=True,
        )

    return show


def _run(args) -> int:
    from rise_jax.cli import load_problem

    controllers, files, spec, tolerances = _validate(args)
    problems = []
    for controller, gains_file in zip(controllers, files):  # resolve all inputs before any compile
        problems.append(load_problem(argparse.Namespace(**{**vars(args), "gains": gains_file}), controller))
    import jax

    from rise_jax.montecarlo import draw_mesh, run_montecarlo

    key = jax.random.PRNGKey(args.seed)
    mesh = draw_mesh()
    results = []
    for controller, (model, nominal, scenario, gains, settings) in zip(controllers, problems):
        result = run_montecarlo(
            model, controller, nominal, gains, scenario, spec, key, args.draws, settings,
            chunk=args.chunk, mesh=mesh, on_chunk=_progress(controller),
        )  # fmt: skip
        results.append(result)
    model, _, _, _, settings = problems[0]
    gains = {c: problem[3] for c, problem in zip(controllers, problems)}
    summary = build_summary(args, spec, tolerances, results, settings, gains)
    if jax.process_index() == 0:
        write_outputs(Path(args.out), summary, results, model, settings, spec, tolerances)
    for name, block in summary["controllers"].items():
        final = block["metrics"]["final_rms_position_error_m"]
        med = "n/a" if final["median"] is None else f"{1e3 * final['median']:.3f} mm"
        p95 = "n/a" if final["p95"] is None else f"{1e3 * final['p95']:.3f} mm"
        low, high = block["success_ci"]
        print(
            f"{name}: {block['successes']}/{block['draws']} ok ({100 * block['success_rate']:.1f} %, "
            f"{100 * block['confidence']:.0f} % CI [{100 * low:.1f}, {100 * high:.1f}] %), final RMS CoM error "
            f"median {med}, p95 {p95}; {block['draws_per_second']:.2f} draws/s, wall {block['wall_time_s']:.0f} s"
        )
    print(f"-> {args.out}")
    return 0


def build_summary(args, spec, tolerances, results, settings, gains=None) -> dict:
    """summary.json: shared settings, one block per controller (a single one also at top level).

    Every block records the gains it ran with, and the settings the control settings
    (attitude reference, sign, command filter), so a summary can be reproduced after the
    shipped gains files or defaults change.
    """
    import dataclasses

    import jax
    import numpy as np

    from rise_jax.montecarlo import summarize_result

    blocks = {r.controller: summarize_result(r, settings, tolerances, args.confidence) for r in results}
    for name, values in (gains or {}).items():
        blocks[name]["gains"] = {k: np.asarray(v, np.float64).tolist() for k, v in values.items()}
    summary = {
        "draws": args.draws,
        "confidence": args.confidence,
        "settings": {
            "scenario": args.scenario,
            "model": args.model or "paper",
            "controllers": [r.controller for r in results],
            "gains": args.gains,
            "uncertainty": dataclasses.asdict(spec),
            "seed": args.seed,
            "key": f"fold_in(PRNGKey({args.seed}), draw)",
            "chunk": args.chunk,
            "duration_s": settings.duration,
            "dt_s": settings.dt,
            "control_every": settings.control_every,
            "final_window_s": settings.final_window,
            "control": dataclasses.asdict(settings.control),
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


def write_outputs(out: Path, summary, results, model, settings, spec, tolerances) -> None:
    """summary.json, draws.csv (rows of every controller) and the histogram PNG."""
    from rise_jax.montecarlo import draws_table, scalar_metrics

    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    with open(out / "draws.csv", "w", newline="") as f:
        writer = csv.writer(f)
        for i, result in enumerate(results):
            header, rows = draws_table(result, model, settings, disturbance=spec.randomises_disturbance)
            if i == 0:
                writer.writerow(header)
            writer.writerows(rows)
    values = {r.controller: scalar_metrics(r.metrics)["final_rms_position_error_m"] for r in results}
    ok = {r.controller: r.metrics.status == 0 for r in results}
    plot_histograms(values, ok, out / HISTOGRAM, tolerance=tolerances.get("final_rms_position_error_m"),
                    title=f"scenario {summary['settings']['scenario']}, {spec.distribution} "
                          f"{spec.magnitude:g}, {summary['draws']} draws")  # fmt: skip


def plot_histograms(values: dict, ok: dict, path, tolerance=None, title: str = "") -> None:
    """Histograms of the final-window RMS CoM error, one panel per controller, shared log axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    good = {c: np.asarray(v)[np.asarray(ok[c])] for c, v in values.items()}
    pooled = np.concatenate([g[np.isfinite(g) & (g > 0)] for g in good.values()] + [np.zeros(0)])
    lo, hi = (pooled.min(), pooled.max()) if pooled.size else (1e-4, 1e-1)
    if hi <= lo * 1.01:
        lo, hi = lo / 1.5, hi * 1.5
    bins = np.geomspace(lo, hi, 31)
    fig, axes = plt.subplots(1, len(values), figsize=(4.2 * len(values), 3.6), sharex=True, sharey=True, squeeze=False)
    for ax, (controller, g) in zip(axes[0], good.items()):
        n, k = len(values[controller]), len(g)
        g = np.clip(g[np.isfinite(g)], lo, hi)
        ax.hist(g, bins=bins, color="tab:blue", alpha=0.8)
        if k:
            ax.axvline(np.median(g), color="k", lw=1, label=f"median {1e3 * np.median(g):.3g} mm")
            ax.axvline(np.percentile(g, 95), color="k", lw=1, ls="--", label=f"p95 {1e3 * np.percentile(g, 95):.3g} mm")
        if tolerance is not None:
            ax.axvline(tolerance, color="tab:red", lw=1.2, label=f"tolerance {1e3 * tolerance:.3g} mm")
        ax.set_xscale("log")
        ax.set_title(f"{controller}: {k}/{n} ok" + (f", {n - k} failed" if n > k else ""))
        ax.set_xlabel("final RMS CoM error [m]")
        ax.legend(fontsize=8)
    axes[0, 0].set_ylabel("draws")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    """A ``rise-jax``-like parser with only this subcommand (standalone use and tests)."""
    from rise_jax.cli import _Parser

    parser = _Parser(prog="rise-jax")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    add_parser(sub)
    return parser


def main(argv=None) -> int:
    """``python -m rise_jax.montecarlo_cli ARGS`` == ``rise-jax montecarlo ARGS``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] != "montecarlo":
        argv = ["montecarlo"] + argv
    args = build_parser().parse_args(argv)
    from rise_jax.devices import use_cpu_cores

    use_cpu_cores()  # one JAX device per core; before any JAX work
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
