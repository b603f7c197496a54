"""Does a gain set tuned on the ideal plant survive a real one? Table I, the hand-tuned and
the tuned RISE gains under the ideal, lab and harsh realism profiles, and under each half
of the lab profile (its sensors and estimator alone; its rotors and joint motors alone).

Every cell is one ``rise-jax montecarlo`` command (printed before it runs; a cell whose
folder already holds a summary.json is not run again, so the script resumes):

    python -m experiments.realism_table --out results/realism

scenario 2, per-body uniform +-30 % masses and inertias, the paper's disturbance, exact
sign, 15 s, actuator limits on (--saturate), seed 5; 500 draws per cell of the shipped
profiles, 200 per cell of the halves of lab. Writes ``table.md`` and
``table.json``: success with its 95 % Clopper-Pearson interval, the median final-window
RMS errors over the successful draws (the controller's CoM estimate against p_d: the
controllable error; the tool point), the median time a rotor spends at a limit, and the
failure statuses.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import tomllib
from pathlib import Path

GAINS = {
    "Table I": None,
    "rise_hand_tuned": "rise_jax/data/gains/rise_hand_tuned.json",
    "rise_tuned": "rise_jax/data/gains/rise_tuned.json",
}
SHIPPED = ("ideal", "lab", "harsh")
REALISM = Path(__file__).resolve().parents[1] / "rise_jax" / "data" / "realism"


def halves_of_lab(folder: Path) -> dict[str, Path]:
    """Two profile files made from lab.toml: its sensors and estimator alone, its actuators alone."""
    lab = tomllib.loads((REALISM / "lab.toml").read_text())
    folder.mkdir(parents=True, exist_ok=True)
    sensors = folder / "lab_sensors.toml"
    actuators = folder / "lab_actuators.toml"
    sensors.write_text(_toml({"name": "lab_sensors", "sensors": lab["sensors"], "estimator": lab["estimator"]}))
    actuators.write_text(_toml({"name": "lab_actuators", "actuator": lab["actuator"]}))
    return {"lab_sensors": sensors, "lab_actuators": actuators}


def _toml(doc: dict, prefix: str = "") -> str:
    """A small TOML writer for the profile documents (strings, numbers, nested tables)."""
    plain = [f"{k} = {json.dumps(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    tables = [(k, v) for k, v in doc.items() if isinstance(v, dict)]
    text = "\n".join(plain) + ("\n" if plain else "")
    for key, table in tables:
        name = f"{prefix}{key}"
        if any(not isinstance(v, dict) for v in table.values()):
            text += f"\n[{name}]\n"
        text += _toml(table, prefix=f"{name}.")
    return text


def run_cell(out: Path, realism: str, gains: str | None, args, draws: int) -> dict:
    summary = out / "summary.json"
    argv = ["montecarlo", "--realism", str(realism), "--scenario", "2", "--draws", str(draws),
            "--uncertainty", "0.3", "--saturate", "--seed", str(args.seed), "--duration", str(args.duration),
            "--chunk", str(args.chunk), "--out", str(out)]  # fmt: skip
    if gains is not None:
        argv[1:1] = ["--gains", gains]
    line = "rise-jax " + " ".join(argv)
    if summary.exists():
        print(f"[have] {line}", flush=True)
    else:
        if out.exists():
            argv.append("--force")
        print(f"[run]  {line}", flush=True)
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "rise_jax.cli.main", *argv], check=True)
        print(f"       {time.perf_counter() - start:.0f} s", flush=True)
    return json.loads(summary.read_text())


def cell_row(doc: dict) -> dict:
    result = next(iter(doc["controllers"].values()))
    metrics = result["metrics"]
    median = lambda key: metrics.get(key, {}).get("median")  # noqa: E731
    return {
        "successes": result["successes"],
        "draws": result["draws"],
        "success_ci": result["success_ci"],
        "controllable_mm": None if median("final_rms_com_estimate_error_norm_m") is None
        else 1e3 * median("final_rms_com_estimate_error_norm_m"),
        "tool_mm": None if median("final_rms_ee_error_norm_m") is None else 1e3 * median("final_rms_ee_error_norm_m"),
        "rotor_limit_time_s": median("rotor_limit_time_s"),
        "status_counts": result.get("status_counts", {}),
        "wall_time_s": result.get("wall_time_s"),
    }


def markdown(rows: dict) -> str:
    fmt = lambda x, spec=".3g": "n/a" if x is None else format(x, spec)  # noqa: E731
    lines = [
        "| profile | gains | success (95 % CI) | controllable mm | tool mm | rotor at limit s | failures |",
        "|---|---|---|---|---|---|---|",
    ]
    for (profile, gains), r in rows.items():
        lo, hi = r["success_ci"]
        fails = ", ".join(f"{k} {v}" for k, v in r["status_counts"].items() if k != "ok" and v) or "-"
        lines.append(
            f"| {profile} | {gains} | {r['successes']}/{r['draws']} ({100 * lo:.1f}–{100 * hi:.1f} %) | "
            f"{fmt(r['controllable_mm'])} | {fmt(r['tool_mm'])} | {fmt(r['rotor_limit_time_s'])} | {fails} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--draws", type=int, default=500, help="draws per cell of the shipped profiles")
    p.add_argument("--half-draws", type=int, default=200, help="draws per cell of the two halves of lab")
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--duration", type=float, default=15.0)
    p.add_argument("--chunk", type=int, default=100)
    args = p.parse_args(argv)
    profiles = {name: name for name in SHIPPED} | halves_of_lab(args.out / "profiles")
    rows = {}
    for profile, realism in profiles.items():
        for label, gains in GAINS.items():
            draws = args.draws if profile in SHIPPED else args.half_draws
            doc = run_cell(args.out / profile / label.replace(" ", "_"), realism, gains, args, draws)
            rows[(profile, label)] = cell_row(doc)
            (args.out / "table.md").write_text(markdown(rows))
    (args.out / "table.json").write_text(json.dumps([{"profile": p, "gains": g, **r} for (p, g), r in rows.items()],
                                                    indent=1))  # fmt: skip
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
