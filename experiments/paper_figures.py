"""Reproduce section V of the paper: Figs. 2-4 and a metrics table for RISE, DOB and ASMC.

Both paper scenarios (1: regulation at the origin, 2: unit circle), each with the paper's
uncertainty (every mass and inertia of the TRUE plant x1.3; the controllers use the
nominal Table I parameters) and the paper's time-varying disturbance.

    python -m experiments.paper_figures --out DIR [--duration 15] [--dt 0.001]
        [--controllers rise,dob,asmc] [--rise-gains FILE ...]

Writes into DIR:
  fig2_scenario1_errors.png, fig3_scenario2_errors.png  -- e_p (CoM) and e_phi vs time
  fig4_trajectories.png                                   -- x-y path of the CoM
  metrics_table.md, metrics_table.csv                     -- one row per (scenario, run)
  metrics.json                                            -- rise_jax.loop.metrics.rollout_dict per run, keyed "scenario2/rise"

Each controller's rollout is jitted once and reused for both scenarios (and for every
extra RISE gain set): the scenario and the gains are pytree arguments of the same shape.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

UNCERTAINTY = 1.3  # section V: m_j = 1.3 m_hat_j, I_j = 1.3 I_hat_j
SCENARIOS = (1, 2)
SCENARIO_TITLES = {1: "scenario 1 (regulation, $p_d = 0$)", 2: "scenario 2 (unit circle)"}
FIGURE_FILES = {1: "fig2_scenario1_errors.png", 2: "fig3_scenario2_errors.png"}
TRAJECTORY_FILE = "fig4_trajectories.png"
DISPLAY_NAMES = {"rise": "RISE", "dob": "DOB", "asmc": "ASMC"}


@dataclass
class RunSpec:
    key: str  # metrics.json key part, e.g. "rise" or "rise-tuned"
    label: str  # legend / table label, e.g. "RISE (tuned)"
    controller: str
    gains: dict
    style: dict


@dataclass
class RunResult:
    scenario: int
    spec: RunSpec
    metrics: dict  # rise_jax.loop.metrics.rollout_dict
    trajectory: object  # Trajectory of numpy arrays, cut at the failure step
    wall_s: float


def parse_args(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m experiments.paper_figures",
        description="Section V comparison (RISE vs DOB vs ASMC): Figs. 2-4 and a metrics table.",
    )
    parser.add_argument("--out", required=True, type=Path, help="output folder (created if missing)")
    parser.add_argument("--duration", type=float, default=15.0, help="simulated time per run, s (default 15)")
    parser.add_argument("--dt", type=float, default=1e-3, help="RK4 plant step = control period, s (default 0.001)")
    parser.add_argument(
        "--controllers", default="rise,dob,asmc", help="comma-separated controllers with default gains (default rise,dob,asmc)"
    )
    parser.add_argument(
        "--rise-gains",
        action="append",
        default=[],
        type=Path,
        metavar="FILE",
        help="extra RISE gains file to compare (repeatable); labelled 'RISE (<file stem>)'",
    )
    args = parser.parse_args(argv)
    from rise_jax.controllers.gains import CONTROLLERS

    names = [c.strip().lower() for c in args.controllers.split(",") if c.strip()]
    unknown = [c for c in names if c not in CONTROLLERS]
    if unknown:
        parser.error(f"unknown controller(s) {', '.join(unknown)}; choose from {', '.join(CONTROLLERS)}")
    args.controllers = list(dict.fromkeys(names))
    if not args.controllers and not args.rise_gains:
        parser.error("nothing to run: give --controllers and/or --rise-gains")
    if not (args.duration > 0 and args.dt > 0 and math.isfinite(args.duration) and math.isfinite(args.dt)):
        parser.error("--duration and --dt must be positive")
    if args.duration < args.dt:
        parser.error(f"--duration {args.duration} is shorter than one step --dt {args.dt}")
    args.parser = parser
    return args


def build_specs(controllers, rise_gain_files, n_joints, error=None) -> list[RunSpec]:
    from experiments.plotting import controller_style, extra_style
    from rise_jax.controllers.gains import GainsError, default_gains, load_gains

    specs = [
        RunSpec(c, DISPLAY_NAMES.get(c, c.upper()), c, default_gains(c, n_joints), controller_style(c)) for c in controllers
    ]
    used = {s.key for s in specs}
    for i, path in enumerate(rise_gain_files):
        try:
            _, gains = load_gains(path, n_joints, controller="rise")
        except GainsError as exc:
            if error is None:
                raise
            error(str(exc))
        stem = Path(path).stem
        key, suffix = f"rise-{stem}", 2
        while key in used:
            key, suffix = f"rise-{stem}-{suffix}", suffix + 1
        used.add(key)
        label = f"RISE ({stem})" if key == f"rise-{stem}" else f"RISE ({key[5:]})"
        specs.append(RunSpec(key, label, "rise", gains, extra_style(i)))
    return specs


def run_all(specs, settings, model, true_params, nominal_params, n_joints, log=print) -> list[RunResult]:
    """Every spec on both scenarios; one jit per controller, shared by scenarios and gain sets."""
    import jax

    from rise_jax.scenarios.references import paper_scenario
    from rise_jax.loop.metrics import rollout_dict
    from rise_jax.loop.rollout import OK, make_rollout

    compiled = {}
    results = []
    for number in SCENARIOS:
        scenario = paper_scenario(number, n_joints=n_joints, disturbance=True)
        for spec in specs:
            first = spec.controller not in compiled
            if first:
                compiled[spec.controller] = jax.jit(make_rollout(model, spec.controller, settings))
            start = time.perf_counter()
            out = compiled[spec.controller](true_params, nominal_params, spec.gains, scenario)
            out = jax.device_get(jax.block_until_ready(out))
            wall = time.perf_counter() - start
            metrics = rollout_dict(out.metrics, settings)
            trajectory = out.trajectory
            if int(out.metrics.status) != OK:  # the state freezes after the failure: cut it there
                stop = int(out.metrics.failure_step) + 1
                trajectory = type(trajectory)(*(x[:stop] for x in trajectory))
            results.append(RunResult(number, spec, metrics, trajectory, wall))
            status = metrics["status"]
            if status != "ok":
                status += f" at t = {failure_time(metrics, settings):.3f} s"
            log(
                f"scenario {number}  {spec.label:<16s} {status:<10s} {wall:7.1f} s wall"
                + ("  (includes jit compile)" if first else "")
            )
    return results


def failure_time(metrics: dict, settings) -> float:
    return metrics["failure_step"] * settings.control_period if metrics["failure_step"] >= 0 else float("nan")


# --------------------------------------------------------------------------- figures


def _plot_run(result: RunResult, settings):
    import numpy as np

    from experiments.plotting import Run

    tr = result.trajectory
    note = ""
    if result.metrics["status"] != "ok":
        note = f"{result.metrics['status']} at {failure_time(result.metrics, settings):.2f} s"
    return Run(
        label=result.spec.label,
        style=result.spec.style,
        t=np.asarray(tr.t),
        position_error=np.asarray(tr.com) - np.asarray(tr.com_desired),
        attitude_error=np.asarray(tr.q)[:, 3:6] - np.asarray(tr.q_f_desired)[:, 1:4],
        xy=np.asarray(tr.com)[:, :2],
        note=note,
    )


def write_figures(results: list[RunResult], out: Path, settings) -> list[Path]:
    import numpy as np

    from experiments.plotting import TrajectoryPanel, error_figure, trajectory_figure

    paths = []
    panels = []
    for fig_number, number in zip((2, 3), SCENARIOS):
        chosen = [r for r in results if r.scenario == number]
        runs = [_plot_run(r, settings) for r in chosen]
        title = (
            f"Fig. {fig_number}: tracking errors, {SCENARIO_TITLES[number]}; masses and inertias x{UNCERTAINTY:g}, "
            "time-varying disturbance\n"
            r"$e_p := p - p_d$ with $p$ the whole-system CoM;  $e_\phi := \phi - \phi_d$ "
            r"(multirotor roll, pitch, yaw; $\phi_d$ from each controller)"
        )
        path = out / FIGURE_FILES[number]
        error_figure(runs, path, title)
        paths.append(path)
        # The desired CoM path is the same for every run: take the longest record.
        longest = max(chosen, key=lambda r: len(r.trajectory.t))
        desired = np.asarray(longest.trajectory.com_desired)[:, :2]
        panels.append(TrajectoryPanel(SCENARIO_TITLES[number].capitalize(), desired, runs))
    path = out / TRAJECTORY_FILE
    trajectory_figure(
        panels,
        path,
        f"Fig. 4: x-y trajectory of the whole-system CoM over {settings.duration:g} s "
        "(desired: thin grey; start: dot)",
    )
    paths.append(path)
    return paths


# --------------------------------------------------------------------------- tables


def table_rows(results: list[RunResult], settings, n_joints) -> list[dict]:
    """One flat row per run; lengths in mm, angles in mrad, thrust in N."""
    rows = []
    for r in results:
        m = r.metrics
        row = {
            "scenario": r.scenario,
            "controller": r.spec.key,
            "label": r.spec.label,
            "status": m["status"],
            "failure_time_s": failure_time(m, settings) if m["status"] != "ok" else None,  # blank in the CSV
        }
        for axis, v in zip("xyz", m["final_rms_position_error_m"]):
            row[f"final_rms_com_error_{axis}_mm"] = 1e3 * v
        for axis, v in zip(("roll", "pitch", "yaw"), m["rms_attitude_error_rad"]):
            row[f"rms_attitude_error_{axis}_mrad"] = 1e3 * v
        for axis, v in zip(("roll", "pitch", "yaw"), m["final_rms_attitude_error_rad"]):
            row[f"final_rms_attitude_error_{axis}_mrad"] = 1e3 * v
        for j, v in enumerate(m["final_rms_joint_error_rad"]):
            row[f"final_rms_joint{j + 1}_error_mrad"] = 1e3 * v
        row["min_thrust_N"] = m["min_thrust_N"]
        row["max_thrust_N"] = m["max_thrust_N"]
        row["wall_s"] = r.wall_s
        rows.append(row)
    return rows


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return str(v)
    a = abs(v)
    if a >= 100:
        return f"{v:.0f}"
    if a >= 10:
        return f"{v:.1f}"
    if a >= 0.01 or a == 0:
        return f"{v:.2f}"
    return f"{v:.1e}"


def markdown_table(rows: list[dict], settings, n_joints) -> str:
    window = min(settings.final_window, settings.duration)
    joints = "/".join(f"θ{j + 1}" for j in range(n_joints))
    header = [
        "scenario",
        "controller",
        "status",
        f"final-{window:g}-s RMS e_p x/y/z [mm]",
        "RMS e_φ roll/pitch/yaw [mrad]",
        f"final-{window:g}-s RMS e_φ roll/pitch/yaw [mrad]",
        f"final-{window:g}-s RMS e_θ {joints} [mrad]",
        "T min/max [N]",
    ]

    def group(row, prefix, names, suffix):
        return " / ".join(_fmt(row[f"{prefix}{n}{suffix}"]) for n in names)

    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for row in rows:
        status = row["status"]
        if status != "ok":
            status += f" @ {row['failure_time_s']:.2f} s"
        cells = [
            str(row["scenario"]),
            row["label"],
            status,
            group(row, "final_rms_com_error_", "xyz", "_mm"),
            group(row, "rms_attitude_error_", ("roll", "pitch", "yaw"), "_mrad"),
            group(row, "final_rms_attitude_error_", ("roll", "pitch", "yaw"), "_mrad"),
            group(row, "final_rms_joint", [str(j + 1) for j in range(n_joints)], "_error_mrad"),
            f"{row['min_thrust_N']:.2f} / {row['max_thrust_N']:.2f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_tables(results, out: Path, settings, n_joints) -> str:
    rows = table_rows(results, settings, n_joints)
    with open(out / "metrics_table.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    table = markdown_table(rows, settings, n_joints)
    window = min(settings.final_window, settings.duration)
    preamble = (
        "# Section V comparison: RISE vs DOB vs ASMC\n\n"
        f"True plant: every mass and inertia x{UNCERTAINTY:g} (controllers use the nominal Table I model); "
        f"paper disturbance; {settings.duration:g} s at dt = {settings.dt:g} s (RK4). "
        f"e_p is the whole-system CoM error p - p_d; 'final' = last {window:g} s; "
        "a failed run's metrics cover the time before its failure.\n\n"
    )
    (out / "metrics_table.md").write_text(preamble + table)
    metrics = {f"scenario{r.scenario}/{r.spec.key}": r.metrics for r in results}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return table


# --------------------------------------------------------------------------- main


def main(argv=None) -> int:
    args = parse_args(argv)
    from rise_jax.batch.devices import use_cpu_cores

    use_cpu_cores()  # one JAX device per core; before any JAX work
    import jax

    jax.config.update("jax_enable_x64", True)

    import rise_jax
    from rise_jax.loop.rollout import SimSettings
    from rise_jax.batch.uncertainty import scale_params

    try:
        settings = SimSettings(duration=args.duration, dt=args.dt)
    except ValueError as exc:
        args.parser.error(str(exc))
    model, nominal = rise_jax.paper_model()
    nominal = nominal.astype("float64")
    true = scale_params(nominal, UNCERTAINTY)
    n_joints = model.n_joints
    specs = build_specs(args.controllers, args.rise_gains, n_joints, error=args.parser.error)

    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    print(
        f"paper_figures: {len(specs)} gain set(s) x {len(SCENARIOS)} scenarios, {settings.duration:g} s at "
        f"dt = {settings.dt:g} s, true masses/inertias x{UNCERTAINTY:g}, with disturbance -> {out}",
        flush=True,
    )
    start = time.perf_counter()
    results = run_all(specs, settings, model, true, nominal, n_joints, log=lambda s: print(s, flush=True))
    table = write_tables(results, out, settings, n_joints)
    for path in write_figures(results, out, settings):
        print(f"wrote {path}")
    print(f"wrote {out / 'metrics_table.md'}, {out / 'metrics_table.csv'}, {out / 'metrics.json'}")
    print(f"total {time.perf_counter() - start:.1f} s\n")
    print(table, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
