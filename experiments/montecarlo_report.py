"""Monte Carlo robustness of RISE, DOB and ASMC, as a report.

    python -m experiments.montecarlo_report --draws 1000 --out results/montecarlo

1. (``--check-precision K``, default 16) K draws in float64 and in float32, each in its
   own process: are statuses and failure steps identical, how close are the metrics?
   -> ``OUT/precision_check.json``.
2. The main run -- ``rise-jax montecarlo`` for every controller on the same draws
   (scenario 2, uniform +-30 % on every mass and second moment, the shipped gains) ->
   ``OUT/run/summary.json``, ``draws.csv``, ``final_rms_position_error.png``.
3. ``OUT/report.md``: success rates with Clopper-Pearson intervals, median and p95
   final-5-s RMS CoM error, wall time and draws/s per controller, and the precision check.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

COMPARED = ("final_rms_position_error_norm_m", "rms_position_error_norm_m", "max_abs_position_error_any_axis_m",
            "final_rms_attitude_error_norm_rad", "final_rms_joint_error_norm_rad")  # fmt: skip


def _cli_args(args, draws, out, precision) -> list[str]:
    argv = [
        "montecarlo", "--scenario", args.scenario, "--controller", args.controllers, "--draws", str(draws),
        "--uncertainty", str(args.uncertainty), "--distribution", args.distribution, "--seed", str(args.seed),
        "--chunk", str(args.chunk), "--tol-position", str(args.tol_position), "--out", str(out), "--force",
    ]  # fmt: skip
    if args.duration is not None:
        argv += ["--duration", str(args.duration)]
    if precision == "f32":
        argv.append("--float32")
    return argv


def _run_cli(argv) -> None:
    """``rise-jax montecarlo`` in a fresh process (x64 is a process-wide switch)."""
    cmd = [sys.executable, "-m", "rise_jax.cli.main"] + argv
    proc = subprocess.run(cmd, check=False, cwd=Path(__file__).resolve().parents[1], env=os.environ.copy())
    if proc.returncode != 0:
        raise SystemExit(f"montecarlo_report: {' '.join(cmd)} failed with code {proc.returncode}")


def compare_precisions(dir64: Path, dir32: Path) -> dict:
    """Per controller: status / failure-step agreement and max relative metric difference."""
    with open(dir64 / "draws.csv", newline="") as f64, open(dir32 / "draws.csv", newline="") as f32:
        rows64, rows32 = list(csv.DictReader(f64)), list(csv.DictReader(f32))
    if [(r["controller"], r["draw"]) for r in rows64] != [(r["controller"], r["draw"]) for r in rows32]:
        raise ValueError("float32 and float64 runs have different draws")
    out = {}
    for a, b in zip(rows64, rows32):
        c = out.setdefault(a["controller"], {"draws": 0, "same_status": 0, "same_failure_step": 0,
                                             "max_relative_difference": {k: 0.0 for k in COMPARED}})  # fmt: skip
        c["draws"] += 1
        c["same_status"] += a["status"] == b["status"]
        c["same_failure_step"] += a["failure_step"] == b["failure_step"]
        for k in COMPARED:
            if a[k] and b[k] and float(a[k]) != 0:
                rel = abs(float(a[k]) - float(b[k])) / abs(float(a[k]))
                c["max_relative_difference"][k] = max(c["max_relative_difference"][k], rel)
    return out


def _mm(x) -> str:
    return "n/a" if x is None else f"{1e3 * x:.2f}"


def report_markdown(summary: dict, precision: dict | None, args, total_wall: float) -> str:
    s = summary["settings"]
    conf = round(100 * summary["confidence"])
    lines = [
        "# Monte Carlo robustness",
        "",
        (
            f"Scenario {s['scenario']}, {s['uncertainty']['distribution']} +-{100 * s['uncertainty']['magnitude']:.0f} % "
            f"relative error on every mass and principal second moment (independent), the scenario's disturbance, "
            f"{summary['draws']} draws (seed {s['seed']}, the same plants for every controller), "
            f"{s['duration_s']:g} s at dt = {1e3 * s['dt_s']:g} ms, {s['dtype']}, shipped gains; "
            f"{len(s['devices'])} device(s): {', '.join(s['devices'])}; {os.cpu_count()} CPU cores "
            f"({platform.processor() or platform.machine()})."
        ),
        "",
        (
            f"| controller | ok / draws | success rate | {conf} % CI (Clopper-Pearson) | median final RMS CoM error | "
            f"p95 | within {1e3 * args.tol_position:g} mm (CI) | wall time | draws/s |"
        ),
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, b in summary["controllers"].items():
        final = b["metrics"]["final_rms_position_error_norm_m"]
        tol = b["tolerances"]["final_rms_position_error_norm_m"]
        lines.append(
            f"| {name} | {b['successes']} / {b['draws']} | {100 * b['success_rate']:.1f} % | "
            f"[{100 * b['success_ci'][0]:.1f}, {100 * b['success_ci'][1]:.1f}] % | {_mm(final['median'])} mm | "
            f"{_mm(final['p95'])} mm | {100 * tol['rate']:.1f} % [{100 * tol['ci'][0]:.1f}, {100 * tol['ci'][1]:.1f}] | "
            f"{b['wall_time_s']:.0f} s (compile {b['compile_time_s']:.0f} s) | {b['draws_per_second']:.2f} |"
        )
    failures = []
    for name, b in summary["controllers"].items():
        counts = ", ".join(f"{k} {v}" for k, v in b["status_counts"].items() if v and k != "ok")
        failures.append(f"{name}: {counts or 'none'}")
    lines += ["", "Failures by status: " + "; ".join(failures) + "."]
    lines += ["", "Final RMS CoM error: the RMS over the last 5 s of |p_c - p_d| (whole-system CoM), over successful draws.",
              f"Total wall time of this report: {total_wall / 60:.1f} min."]  # fmt: skip
    if precision:
        lines += ["", "## float32 vs float64 (same draws)", "",
                  "| controller | draws | same status | same failure step | max rel. diff. final RMS CoM | max rel. diff. RMS CoM |",
                  "| --- | --- | --- | --- | --- | --- |"]  # fmt: skip
        for name, c in precision.items():
            d = c["max_relative_difference"]
            lines.append(f"| {name} | {c['draws']} | {c['same_status']} | {c['same_failure_step']} | "
                         f"{d['final_rms_position_error_norm_m']:.1e} | {d['rms_position_error_norm_m']:.1e} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    from rise_jax.batch.devices import use_cpu_cores

    use_cpu_cores()  # one JAX device per core; before any JAX work
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--draws", type=int, default=1000)
    p.add_argument("--controllers", default="rise,dob,asmc")
    p.add_argument("--scenario", default="2")
    p.add_argument("--uncertainty", type=float, default=0.3)
    p.add_argument("--distribution", default="uniform")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, default=64)
    p.add_argument("--tol-position", type=float, default=0.01, help="m, reported fraction within")
    p.add_argument("--precision", choices=("f32", "f64"), default="f32", help="of the main run")
    p.add_argument("--check-precision", type=int, default=16, help="draws of the f32-vs-f64 check (0: skip)")
    p.add_argument("--duration", type=float, default=None, help="s (default: 15, the paper's)")
    p.add_argument("--out", default="results/montecarlo")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    precision = None
    if args.check_precision > 0:
        dirs = {prec: out / f"precision_check_{prec}" for prec in ("f64", "f32")}
        for prec, d in dirs.items():
            _run_cli(_cli_args(args, args.check_precision, d, prec))
        precision = compare_precisions(dirs["f64"], dirs["f32"])
        (out / "precision_check.json").write_text(json.dumps(precision, indent=2) + "\n")
    _run_cli(_cli_args(args, args.draws, out / "run", args.precision))
    summary = json.loads((out / "run" / "summary.json").read_text())
    text = report_markdown(summary, precision, args, time.perf_counter() - start)
    (out / "report.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
