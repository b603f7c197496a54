"""Does the sampled loop's growth rate predict the flight? Gain sets on the paper's vehicle
under hexarotor motor lags and the shipped profiles: the growth rate of the closed loop's
slowest mode at t = 0 (rise_jax.analysis.sampled_loop) beside the outcome of the rollout.

    python -m experiments.sampled_loop_table --out results/sampled_loop

Scenario 2, the nominal plant (the controller's own parameters), the paper's disturbance,
exact sign, rollouts of 4 s, sensor noise seed 0. Writes ``table.md`` and ``table.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

from rise_jax.analysis.sampled_loop import make_loop_spectrum
from rise_jax.controllers.gains import load_gains
from rise_jax.loop.realism import Realism, load_realism
from rise_jax.loop.rollout import STATUS_NAMES, SimSettings, make_rollout
from rise_jax.robot.model import paper_model
from rise_jax.scenarios.references import paper_scenario

GAINS = {
    "Table I": "rise_jax/data/gains/rise_table1.json",
    "rise_hand_tuned": "rise_jax/data/gains/rise_hand_tuned.json",
    "rise_tuned": "rise_jax/data/gains/rise_tuned.json",
}


def vehicles() -> dict[str, Realism]:
    lags = {f"hex {int(up * 1e3)}/{int(down * 1e3)} ms": (up, down)
            for up, down in ((0.005, 0.010), (0.010, 0.020), (0.020, 0.020), (0.020, 0.040), (0.040, 0.040))}  # fmt: skip
    found = {"ideal": load_realism("ideal")}
    found.update({name: Realism(name=name, rotors="hex_x", time_constants=lag) for name, lag in lags.items()})
    found.update({name: load_realism(name) for name in ("lab", "harsh")})
    return found


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--duration", type=float, default=4.0)
    parser.add_argument("--gains", action="append", default=None, help="NAME=FILE (repeatable; default: three shipped sets)")
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    gains_files = dict(g.split("=", 1) for g in args.gains) if args.gains else GAINS
    model, nominal = paper_model()
    scenario = paper_scenario(2, model.n_joints)
    key = jax.random.key(0)
    rows = []
    for vehicle, realism in vehicles().items():
        settings = SimSettings(duration=args.duration, record=False, realism=realism)
        spectrum = jax.jit(make_loop_spectrum(model, "rise", settings))
        rollout = jax.jit(make_rollout(model, "rise", settings))
        for name, path in gains_files.items():
            gains = load_gains(path, model.n_joints, "rise", warn=False)[1]
            start = time.perf_counter()
            s = spectrum(nominal, nominal, gains, scenario, key)
            m = rollout(nominal, nominal, gains, scenario, key).metrics
            status = STATUS_NAMES[int(m.status)]
            failed_at = None if status == "ok" else float(int(m.failure_step) * settings.control_period)
            rows.append({"vehicle": vehicle, "gains": name, "growth_rate": float(s.growth_rate),
                         "window": int(s.window), "status": status, "failure_time_s": failed_at})  # fmt: skip
            print(f"{vehicle:<16} {name:<16} sigma {float(s.growth_rate):+8.3f} /s  {status:<15} "
                  f"{'' if failed_at is None else f'at {failed_at:.2f} s'}  ({time.perf_counter() - start:.0f} s)",
                  flush=True)  # fmt: skip
    (out / "table.json").write_text(json.dumps({"duration_s": args.duration, "rows": rows}, indent=1))
    lines = ["| vehicle | gains | growth rate σ (1/s) | window (periods) | rollout |", "|---|---|---|---|---|"]
    for r in rows:
        outcome = r["status"] if r["failure_time_s"] is None else f"{r['status']} at {r['failure_time_s']:.2f} s"
        lines.append(f"| {r['vehicle']} | {r['gains']} | {r['growth_rate']:+.3g} | {r['window']} | {outcome} |")
    (out / "table.md").write_text("\n".join(lines) + "\n")
    agree = sum((r["growth_rate"] < 0) == (r["status"] == "ok") for r in rows)
    print(f"sign of sigma agrees with the {args.duration:g} s rollout on {agree}/{len(rows)} rows -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
