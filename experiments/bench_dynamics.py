"""Forward-dynamics throughput: our jitted ``vmap(forward_dynamics)`` against MuJoCo's mj_forward.

    python -m experiments.bench_dynamics --out results/bench_dynamics.json

Rows:

* ``jax``: ``jax.jit(jax.vmap(forward_dynamics))`` at batch 1 and 1024, float32 (the
  main rows) and float64 (extra rows). Params are traced arguments (as when they are
  batched or differentiated), the model is static. Compile time (trace + XLA compile)
  is reported separately and excluded from the rate. Every call is followed by
  ``block_until_ready``.
* ``mujoco``: ``mujoco.mj_forward`` on the MJCF of the same model (``rise_jax.robot.mjcf``,
  zero principal moments lifted as in the tests), single thread, float64, in a Python loop:
  once writing a preset state (qpos, qvel, qfrc_applied) before every call, once with
  the calls alone. mj_forward also computes things we do not (positions of every frame,
  sensors, energy if enabled...), so it is a reference point, not a like-for-like kernel.

Each rate is the best of ``--repeats`` timed runs of at least ``--min-time`` seconds
(time.perf_counter). The ratio column is our rate / MuJoCo's rate with state writes.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="results/bench_dynamics.json", help="JSON output file")
    parser.add_argument("--model", default="paper", help="'paper' or a model TOML file")
    parser.add_argument("--batches", default="1,1024", help="comma-separated vmap batch sizes")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per row (best is kept)")
    parser.add_argument("--min-time", type=float, default=0.3, help="seconds per timed run, at least")
    parser.add_argument("--states", type=int, default=1024, help="preset MuJoCo states cycled through")
    parser.add_argument("--no-f64", action="store_true", help="skip the float64 JAX rows")
    parser.add_argument(
        "--jax-threads",
        type=int,
        default=0,
        help="1: restrict XLA:CPU to one thread (like MuJoCo); 0: XLA's default",
    )
    parser.add_argument("--seed", type=int, default=0)
    return parser.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    if args.jax_threads == 1:
        # Must be set before jax initialises its CPU client.
        flags = os.environ.get("XLA_FLAGS", "")
        os.environ["XLA_FLAGS"] = f"{flags} --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1".strip()

    import jax

    jax.config.update("jax_enable_x64", True)  # for the float64 rows; float32 rows cast explicitly

    import jax.numpy as jnp
    import mujoco
    import numpy as np

    import rise_jax
    from rise_jax.robot import mjcf

    if args.model == "paper":
        model, params = rise_jax.paper_model()
    else:
        model, params = rise_jax.load_model(args.model)
    params = params._replace(
        base_inertia=jnp.asarray(mjcf.lift_zero_moments(np.asarray(params.base_inertia))),
        link_inertia=jnp.asarray(
            np.array([mjcf.lift_zero_moments(i) for i in np.asarray(params.link_inertia)]).reshape(-1, 3, 3)
        ),
    )
    batches = [int(b) for b in args.batches.split(",")]
    rng = np.random.default_rng(args.seed)
    count = max(max(batches), args.states)
    q, qd, u, delta = random_states(model, params, rng, count)
    load_start = os.getloadavg()

    rows = []
    for dtype in [np.float32] + ([] if args.no_f64 else [np.float64]):
        p = params.astype(dtype)

        def fd(params, q, qd, u, delta):
            return jax.vmap(lambda *a: rise_jax.forward_dynamics(model, params, *a))(q, qd, u, delta)

        for batch in batches:
            inputs = [jnp.asarray(x[:batch], dtype) for x in (q, qd, u, delta)]
            t0 = time.perf_counter()
            compiled = jax.jit(fd).lower(p, *inputs).compile()
            compile_s = time.perf_counter() - t0
            out = compiled(p, *inputs)
            out.block_until_ready()
            assert out.dtype == dtype and out.shape == (batch, model.n_dof)
            assert bool(jnp.all(jnp.isfinite(out)))

            def call(compiled=compiled, inputs=inputs, p=p):
                compiled(p, *inputs).block_until_ready()

            calls_per_s = best_rate(call, args.repeats, args.min_time)
            rows.append(
                dict(
                    engine="jax",
                    dtype=np.dtype(dtype).name,
                    batch=batch,
                    compile_s=compile_s,
                    evals_per_s=calls_per_s * batch,
                    us_per_call=1e6 / calls_per_s,
                )
            )

    # MuJoCo on the same model and states, single thread.
    m = mujoco.MjModel.from_xml_string(mjcf.to_mjcf(model, params))
    d = mujoco.MjData(m)
    B = np.asarray(jax.jit(jax.vmap(lambda x: rise_jax.input_matrix(model, x)))(q))
    qpos, qvel, qfrc = [], [], []
    for k in range(args.states):
        a, b = mjcf.to_mujoco_state(q[k], qd[k])
        qpos.append(a)
        qvel.append(b)
        qfrc.append(mjcf.to_mujoco_force(q[k], B[k] @ u[k] + delta[k]))
    qpos, qvel, qfrc = np.array(qpos), np.array(qvel), np.array(qfrc)
    n_states = args.states
    chunk = 256  # mj_forward calls per timed call (keeps the timer overhead out)

    counter = [0]

    def with_state():
        k0 = counter[0]
        for j in range(chunk):
            k = (k0 + j) % n_states
            d.qpos[:] = qpos[k]
            d.qvel[:] = qvel[k]
            d.qfrc_applied[:] = qfrc[k]
            mujoco.mj_forward(m, d)
        counter[0] = (k0 + chunk) % n_states

    def calls_only():
        for _ in range(chunk):
            mujoco.mj_forward(m, d)

    # Sanity: MuJoCo agrees with us on one state (so both sides compute the same thing).
    d.qpos[:], d.qvel[:], d.qfrc_applied[:] = qpos[0], qvel[0], qfrc[0]
    mujoco.mj_forward(m, d)
    ours = np.asarray(rise_jax.forward_dynamics(model, params, *(jnp.asarray(x[0]) for x in (q, qd, u, delta))))
    ref = mjcf.from_mujoco_acceleration(q[0], qd[0], d.qacc.copy())
    agreement = float(np.max(np.abs(ours - ref)) / np.max(np.abs(ref)))

    mj_rows = []
    for label, fn in [("mj_forward + state write", with_state), ("mj_forward only", calls_only)]:
        rate = best_rate(fn, args.repeats, args.min_time) * chunk
        mj_rows.append(
            dict(engine="mujoco", variant=label, dtype="float64", batch=1, evals_per_s=rate, us_per_call=1e6 / rate)
        )
    reference = mj_rows[0]["evals_per_s"]
    for row in rows:
        row["ratio_to_mujoco"] = row["evals_per_s"] / reference
        row["ratio_to_mujoco_calls_only"] = row["evals_per_s"] / mj_rows[1]["evals_per_s"]
    for row in mj_rows:
        row["ratio_to_mujoco"] = row["evals_per_s"] / reference

    result = dict(
        model=model.name,
        n_joints=model.n_joints,
        repeats=args.repeats,
        min_time_s=args.min_time,
        jax_threads=args.jax_threads or "default",
        jax_version=jax.__version__,
        jax_backend=jax.default_backend(),
        jax_device=str(jax.devices()[0]),
        mujoco_version=mujoco.__version__,
        python=sys.version.split()[0],
        platform=platform.platform(),
        cpu_count=os.cpu_count(),
        loadavg_start=load_start,
        loadavg_end=os.getloadavg(),
        mujoco_agreement_rel=agreement,
        rows=rows + mj_rows,
    )
    print_table(result)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")
    return result


def random_states(model, params, rng, count):
    """Random (q, qd, u, delta), roll/pitch in (-1.3, 1.3), thrust around hover (float64)."""
    import numpy as np

    n = model.n_joints
    weight = float(params.total_mass) * model.gravity
    q = np.concatenate(
        [
            rng.uniform(-2, 2, (count, 3)),
            rng.uniform(-1.3, 1.3, (count, 2)),
            rng.uniform(-np.pi, np.pi, (count, 1 + n)),
        ],
        axis=1,
    )
    qd = rng.normal(0.0, 1.0, (count, 6 + n))
    u = np.concatenate(
        [weight * rng.uniform(0.3, 1.7, (count, 1)), rng.normal(0, 0.3, (count, 3)), rng.normal(0, 0.2, (count, n))],
        axis=1,
    )
    delta = np.concatenate(
        [rng.normal(0, 2.0, (count, 3)), rng.normal(0, 0.1, (count, 3)), rng.normal(0, 0.05, (count, n))], axis=1
    )
    return q, qd, u, delta


def best_rate(fn, repeats, min_time):
    """Calls of ``fn`` per second: best of ``repeats`` runs, each at least ``min_time`` s."""
    fn()  # warm-up
    t0 = time.perf_counter()
    fn()
    once = max(time.perf_counter() - t0, 1e-7)
    calls = max(1, int(min_time / once))
    best = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = max(best, calls / (time.perf_counter() - t0))
    return best


def print_table(result):
    print(
        f"model {result['model']} (n = {result['n_joints']}), jax {result['jax_version']} on "
        f"{result['jax_device']}, mujoco {result['mujoco_version']}, {result['cpu_count']} CPUs, "
        f"load avg {result['loadavg_start'][0]:.2f} -> {result['loadavg_end'][0]:.2f}"
    )
    print(f"ours vs MuJoCo on one state: max-abs rel. difference {result['mujoco_agreement_rel']:.1e}")
    header = (
        f"{'engine':<32} {'dtype':<8} {'batch':>6} {'compile s':>10} {'evals/s':>12} {'us/call':>10} {'vs MuJoCo':>10}"
    )
    print(header)
    print("-" * len(header))
    for row in result["rows"]:
        name = "jax vmap(forward_dynamics)" if row["engine"] == "jax" else f"mujoco {row['variant']}"
        compile_s = f"{row['compile_s']:.2f}" if "compile_s" in row else "-"
        print(
            f"{name:<32} {row['dtype']:<8} {row['batch']:>6} {compile_s:>10} {row['evals_per_s']:>12.4g} "
            f"{row['us_per_call']:>10.1f} {row['ratio_to_mujoco']:>9.3g}x"
        )


if __name__ == "__main__":
    main()
