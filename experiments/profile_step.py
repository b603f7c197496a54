"""Where does a closed-loop step's time go?

    python -m experiments.profile_step --out results/profile_step.json [--batch 256] [--dtype float32]

Times each piece of one closed-loop step on its own, vmapped over a batch of parameter
draws and looped by ``lax.scan`` (so dispatch overhead is excluded), and reports
microseconds per instance: the plant's forward dynamics (one of the four RK4 stages),
the nominal model the controller evaluates (``decoupled_form``), the reference and its
derivatives, the whole controller step, the plant's RK4 step and the full rollout step
(``make_rollout``, metrics only). Compile time of each piece is reported beside it.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def _loop_timer(fn, carry, length: int, repeats: int = 3):
    """Seconds per iteration of ``carry = fn(carry)`` inside one jitted scan; and compile seconds."""
    import jax

    def many(c):
        return jax.lax.scan(lambda c, _: (fn(c), None), c, None, length=length)[0]

    jitted = jax.jit(many)
    start = time.perf_counter()
    jax.block_until_ready(jitted(carry))
    first = time.perf_counter() - start
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(jitted(carry))
        best = min(best, time.perf_counter() - start)
    return best / length, max(first - best, 0.0)


def profile(batch: int, dtype_name: str, length: int) -> list[dict]:
    import jax
    import jax.numpy as jnp

    import rise_jax
    from rise_jax.batch.uncertainty import scale_params
    from rise_jax.controllers import ControlSettings, make_controller
    from rise_jax.controllers.gains import default_gains
    from rise_jax.loop.rollout import SimSettings, initial_state, make_rollout
    from rise_jax.physics.decoupled import decoupled_form
    from rise_jax.physics.dynamics import forward_dynamics
    from rise_jax.scenarios.references import paper_scenario

    dtype = jnp.dtype(dtype_name)
    model, nominal = rise_jax.paper_model()
    nom = nominal.astype(dtype)
    gains = {k: v.astype(dtype) for k, v in default_gains("rise").items()}
    scenario = jax.tree.map(lambda x: x.astype(dtype), paper_scenario(2))
    params = jax.vmap(lambda f: scale_params(nom, f))(jnp.linspace(1.0, 1.3, batch, dtype=dtype))
    q0, qd0 = jax.vmap(lambda p: initial_state(model, p, scenario))(params)
    u0 = jnp.tile(jnp.zeros(model.n_inputs, dtype).at[0].set(nom.total_mass * model.gravity), (batch, 1))
    ctrl = make_controller("rise", model, ControlSettings())
    cstate = jax.vmap(lambda q, qd: ctrl.init(gains, nom, jnp.zeros((), dtype), q, qd, scenario.reference))(q0, qd0)
    tiny = jnp.asarray(1e-9, dtype)
    rows = []

    def record(name, fn, carry, note=""):
        per_iter, compile_s = _loop_timer(fn, carry, length)
        rows.append({"piece": name, "us_per_instance": 1e6 * per_iter / batch, "compile_s": compile_s, "note": note})
        print(f"{name:28s} {1e6 * per_iter / batch:8.3f} us/instance   compile {compile_s:5.1f} s  {note}", flush=True)

    def nudge(q, out):
        """Feed a scalar of the output back into q so XLA cannot hoist the work out of the loop."""
        return q + tiny * sum(jnp.sum(x, axis=tuple(range(1, x.ndim))) for x in jax.tree.leaves(out))[:, None]

    fd = jax.vmap(lambda p, q, qd, u: forward_dynamics(model, p, q, qd, u))
    record("plant forward dynamics", lambda q: nudge(q, fd(params, q, qd0, u0)), q0, "x4 per RK4 step")
    form = jax.vmap(lambda q, qd: decoupled_form(model, nom, q, qd))
    record("nominal decoupled_form", lambda q: nudge(q, form(q, qd0)), q0, "controller's model, once per step")
    ref = jax.vmap(lambda t: scenario.reference.derivatives(t, order=2))
    record("reference + 2 derivatives", lambda q: nudge(q, ref(q[:, 0])), q0)
    step = jax.vmap(lambda s, q, qd: ctrl.step(gains, nom, s, jnp.zeros((), dtype), q, qd, scenario.reference)[:2])
    record("controller step", lambda q: nudge(q, step(cstate, q, qd0)), q0, "RISE, incl. nominal model")

    def rk4(q):
        def deriv(x):
            return jnp.concatenate([x[:, model.n_dof :], fd(params, x[:, : model.n_dof], x[:, model.n_dof :], u0)], axis=1)

        x = jnp.concatenate([q, qd0], axis=1)
        h = jnp.asarray(1e-3, dtype)
        k1 = deriv(x)
        k2 = deriv(x + 0.5 * h * k1)
        k3 = deriv(x + 0.5 * h * k2)
        k4 = deriv(x + h * k3)
        return nudge(q, x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4))

    record("plant RK4 step", rk4, q0)
    steps = max(length, 200)
    rollout = make_rollout(model, "rise", SimSettings(duration=steps * 1e-3, record=False))
    closed = jax.jit(jax.vmap(lambda p: rollout(p, nom, gains, scenario).metrics.tracking_cost))
    start = time.perf_counter()
    jax.block_until_ready(closed(params))
    first = time.perf_counter() - start
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        jax.block_until_ready(closed(params))
        best = min(best, time.perf_counter() - start)
    per = 1e6 * best / steps / batch
    rows.append({"piece": "full closed-loop step", "us_per_instance": per, "compile_s": first - best, "note": "make_rollout"})
    print(f"{'full closed-loop step':28s} {per:8.3f} us/instance   compile {first - best:5.1f} s", flush=True)
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/profile_step.json")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--dtype", default="float32")
    parser.add_argument("--length", type=int, default=200, help="loop iterations per timing")
    args = parser.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    rows = profile(args.batch, args.dtype, args.length)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    result = {"batch": args.batch, "dtype": args.dtype, "devices": [str(d) for d in jax.devices()], "rows": rows}
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
