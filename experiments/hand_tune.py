"""Equal-effort hand tuning of every controller's shipped gains (one procedure for all, for a fair comparison).

The same procedure for RISE, DOB and ASMC: one pass of coordinate search over the gain
entries, each entry scaled by a fixed set of factors, on the paper's scenarios 1 and 2
with 30 % uncertainty and the disturbance; a candidate is kept when every rollout ends
ok and the cost drops. Each candidate set is one vmapped call (factors x scenarios).

    python -m experiments.hand_tune --controller dob --out DIR

The gradient tuner (``tuning/``) is the general tool; this script is how the shipped
baseline gains were chosen.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from rise_jax.controllers import CONTROLLERS

FACTORS = (0.5, 2.0, 4.0)


def cost_of(metrics) -> np.ndarray:
    """Per rollout: final-5-s RMS CoM error norm (m) + 0.05 x final-5-s RMS attitude and joint error norm (rad)."""
    pos = np.linalg.norm(np.asarray(metrics.final_rms_position_error), axis=-1)
    att = np.linalg.norm(np.asarray(metrics.final_rms_attitude_error), axis=-1)
    joint = np.linalg.norm(np.asarray(metrics.final_rms_joint_error), axis=-1)
    return pos + 0.05 * (att + joint)


def main(argv=None) -> int:
    from rise_jax.batch.devices import use_cpu_cores

    use_cpu_cores()  # one JAX device per core; before any JAX work
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", choices=CONTROLLERS, required=True)
    parser.add_argument("--init", default=None, help="initial gains file (default: shipped)")
    parser.add_argument("--out", required=True)
    parser.add_argument("--duration", type=float, default=15.0)
    args = parser.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import rise_jax
    from rise_jax.batch.uncertainty import scale_params
    from rise_jax.controllers.gains import default_gains, load_gains, save_gains
    from rise_jax.loop.rollout import OK, SimSettings, make_rollout
    from rise_jax.scenarios.references import paper_scenario

    model, nominal = rise_jax.paper_model()
    true = scale_params(nominal, 1.3)
    scenarios = [paper_scenario(1), paper_scenario(2)]
    gains = default_gains(args.controller) if args.init is None else load_gains(args.init, model.n_joints)[1]
    rollout = make_rollout(model, args.controller, SimSettings(duration=args.duration, record=False))
    over_scenarios = jax.vmap(rollout, in_axes=(None, None, None, 0))
    batch = jax.jit(jax.vmap(over_scenarios, in_axes=(None, None, 0, None)))
    stacked_scenarios = jax.tree.map(lambda *x: jnp.stack(x), *scenarios)

    def evaluate(candidates):
        stacked = jax.tree.map(lambda *x: jnp.stack(x), *candidates)
        m = batch(true, nominal, stacked, stacked_scenarios).metrics
        ok = np.all(np.asarray(m.status) == OK, axis=1)
        return np.where(ok, cost_of(m).sum(axis=1), np.inf)

    start = time.perf_counter()
    best = float(evaluate([gains])[0])
    log = [{"step": "initial", "cost": best}]
    print(f"{args.controller}: initial cost {best:.6g}", flush=True)
    for name in gains:
        candidates = [{**gains, name: gains[name] * f} for f in FACTORS]
        costs = evaluate(candidates)
        i = int(np.argmin(costs))
        if costs[i] < best:
            best, gains = float(costs[i]), candidates[i]
            log.append({"step": f"{name} x{FACTORS[i]}", "cost": best})
        print(f"  {name}: costs {np.round(costs, 6).tolist()} -> best {best:.6g}", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    save_gains(out / f"{args.controller}.json", args.controller, gains)
    summary = {"controller": args.controller, "log": log, "rollouts": 2 * (1 + len(FACTORS) * len(gains))}
    summary["wall_time_s"] = time.perf_counter() - start
    (out / f"{args.controller}_log.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"{args.controller}: final cost {best:.6g} in {summary['wall_time_s']:.0f} s -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
