"""Closed-loop throughput against MuJoCo, measured side by side in one process.

    python -m experiments.bench --out DIR [--batches 1,64,256,1024,4096] [--steps 1000]

(a) MuJoCo: open-loop RK4 steps/s of the same model (MJCF built from our model file),
    one thread, a Python loop of mj_step with a fixed input;
(b) ours: open-loop RK4 plant steps/s (vmap over the batch, lax.scan over steps);
(c) ours: closed-loop RISE Monte Carlo steps/s = steps x draws / wall time (compile
    excluded, reported separately), per batch size and dtype;
    (b) and (c) run on one JAX device and, where the batch divides, with the batch split
    over one device per core (rise_jax.batch.devices), as ``rise-jax montecarlo`` runs it;
(d) ours: value_and_grad of the tuning batch loss (tuning.loss, smooth sign) against the
    same batch's forward evaluation, with XLA's temporary-buffer size of each program, for
    three checkpointing variants (``GRADIENT_VARIANTS``);
(e) ours: one 15 s closed-loop rollout at batch 1 (wall time after compile, and compile).
With ``--realism PROFILE`` (c)-(e) run the profile's loop, and (c) also times the ideal
loop beside it (``closed_loop_over_ideal``).
Prints a table with the ratios to (a) and writes DIR/bench.json, whose top-level
``closed_loop_ratio_to_mujoco`` is the best closed-loop f32 rate at batch >= 256 over (a)
(``closed_loop_ratio_to_mujoco_one_device``: the same on one device, a per-core figure).
Bad options exit with status 2 and one line on stderr, before any measurement.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import rise_jax
from rise_jax.batch.devices import host_core_count, use_cpu_cores
from rise_jax.batch.engine import shard_draws
from rise_jax.batch.uncertainty import UncertaintySpec, make_batch_sampler, scale_params
from rise_jax.cli.common import positive_float, positive_int
from rise_jax.cli.main import Parser
from rise_jax.controllers import ControlSettings
from rise_jax.controllers.gains import default_gains
from rise_jax.files.output_files import FolderError, OutputFolder, write_json
from rise_jax.loop.realism import IDEAL, load_realism
from rise_jax.loop.rollout import SimSettings, make_rollout
from rise_jax.physics.dynamics import forward_dynamics
from rise_jax.robot.mjcf import lift_zero_moments, to_mjcf
from rise_jax.scenarios.references import paper_scenario
from tuning.loss import LossConfig, make_batch_evaluation, make_batch_loss
from tuning.parametrize import GainParametrization

try:
    import mujoco
except ImportError:  # the reference engine is an optional dependency (the "test" extra)
    mujoco = None

RESULT_FILE = "bench.json"
DT = 1e-3  # s, plant step = control period of every measured rollout
DTYPES = ("float32", "float64")


def mujoco_rk4_rate(model, params, steps: int) -> float:
    lifted = params._replace(link_inertia=np.stack([lift_zero_moments(i) for i in np.asarray(params.link_inertia)]))
    m = mujoco.MjModel.from_xml_string(to_mjcf(model, lifted))
    d = mujoco.MjData(m)
    hover = float(np.asarray(params.total_mass)) * model.gravity
    best = 0.0
    for _ in range(3):
        mujoco.mj_resetData(m, d)
        d.qfrc_applied[2] = hover
        start = time.perf_counter()
        for _ in range(steps):
            mujoco.mj_step(m, d)
        best = max(best, steps / (time.perf_counter() - start))
    return best


def _timed(fn, *args, repeats: int = 3):
    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - start
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return compile_s, best


# (d)'s reverse-mode variants: what the rollout stores for the backward pass.
GRADIENT_VARIANTS = {
    "plain": {},  # every step's residuals
    "chunks_500": {"checkpoint_every": 500},  # one carry per 500 steps (the tuner's default)
    "chunks_100_remat_step": {"checkpoint_every": 100, "remat_step": True},  # tune --checkpoint-every 100 --remat-step
}


def gradient_cost(model, nominal, draws: int, duration: float, dtype, realism=IDEAL) -> dict:
    """(d): value_and_grad of the tuning batch loss vs the forward batch evaluation."""
    nom = nominal.astype(dtype)
    gains = {k: v.astype(dtype) for k, v in default_gains("rise", model, nominal).items()}
    scenario = jax.tree.map(lambda x: x.astype(dtype), paper_scenario(2, model.n_joints))
    settings = SimSettings(duration=duration, record=False, control=ControlSettings(sign="smooth", sign_eps=0.05),
                           realism=realism)  # fmt: skip
    param = GainParametrization("rise", gains)
    sampler = make_batch_sampler(nom, scenario.disturbance, UncertaintySpec())
    batch = sampler(jax.random.key(0), jnp.arange(draws))
    keys = jax.random.split(jax.random.key(1), draws)
    forward = make_batch_evaluation(model, "rise", settings, LossConfig())
    z = param.initial_z.astype(dtype)
    grad_args = (z, nom, batch.params, scenario, batch.disturbance, keys)
    fwd_args = (param.to_gains(z), nom, batch.params, scenario, batch.disturbance, keys)

    def compiled(fn, args):
        """(executable, compile seconds, XLA temp bytes): one compile serves timing and memory."""
        start = time.perf_counter()
        exe = fn.lower(*args).compile()
        compile_s = time.perf_counter() - start
        analysis = exe.memory_analysis()
        return exe, compile_s, None if analysis is None else int(analysis.temp_size_in_bytes)

    forward_exe, c_fwd, fwd_temp = compiled(forward, fwd_args)
    _, t_fwd = _timed(forward_exe, *fwd_args, repeats=2)
    result = {
        "draws": draws,
        "duration_s": duration,
        "dtype": str(jnp.dtype(dtype)),
        "forward_compile_s": c_fwd,
        "forward_temp_bytes": fwd_temp,
        "variants": {},
    }
    for name, changes in GRADIENT_VARIANTS.items():
        loss = make_batch_loss(model, "rise", param, settings.replace(**changes), LossConfig())
        loss_exe, c_grad, grad_temp = compiled(loss, grad_args)
        _, t_grad = _timed(loss_exe, *grad_args, repeats=2)
        result["variants"][name] = {
            "settings": changes,
            "value_and_grad_s": t_grad,
            "value_and_grad_compile_s": c_grad,
            "value_and_grad_temp_bytes": grad_temp,
        }
    # The forward pass is timed again at the end (the machine's speed drifts); the ratios
    # use the faster of the two timings, so a slow phase cannot flatter them.
    t_fwd = min(t_fwd, _timed(forward_exe, *fwd_args, repeats=2)[1])
    result["forward_s"] = t_fwd
    for v in result["variants"].values():
        v["value_and_grad_over_forward"] = v["value_and_grad_s"] / t_fwd
    best = min(result["variants"].items(), key=lambda kv: kv[1]["value_and_grad_s"])
    result["best_variant"], result["value_and_grad_over_forward"] = best[0], best[1]["value_and_grad_over_forward"]
    return result


def single_rollout(model, nominal, duration: float, dtype, realism=IDEAL) -> dict:
    """(e): one closed-loop RISE rollout of ``duration`` s at batch 1, metrics only."""
    nom = nominal.astype(dtype)
    gains = {k: v.astype(dtype) for k, v in default_gains("rise", model, nominal).items()}
    scenario = jax.tree.map(lambda x: x.astype(dtype), paper_scenario(2, model.n_joints))
    rollout = make_rollout(model, "rise", SimSettings(duration=duration, record=False, realism=realism))
    key = jax.random.PRNGKey(0)  # the sensors' noise, where the profile has sensors
    run = jax.jit(lambda p: rollout(p, nom, gains, scenario, key=key).metrics.tracking_cost)
    true = nom._replace(link_mass=1.3 * nom.link_mass)
    first, best = _timed(run, true, repeats=2)
    return {"duration_s": duration, "dtype": str(jnp.dtype(dtype)), "wall_s": best, "compile_s": first - best}


def _positive_ints(text: str) -> list[int]:
    try:
        return [positive_int(part) for part in text.split(",")]
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be positive integers separated by commas, got {text!r}") from None


def _dtypes(text: str) -> list[str]:
    names = text.split(",")
    unknown = [n for n in names if n not in DTYPES]
    if unknown:
        listed = ", ".join(map(repr, unknown))
        raise argparse.ArgumentTypeError(f"unknown dtype(s) {listed}; choose from {', '.join(DTYPES)}")
    return list(dict.fromkeys(names))


def _check_rollout(duration: float) -> None:
    """The horizon must make a valid rollout (SimSettings' own checks, run at parse time)."""
    try:
        SimSettings(duration=duration, record=False)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _steps(text: str) -> int:
    value = positive_int(text)
    _check_rollout(value * DT)
    return value


def _horizon(text: str) -> float:
    value = positive_float(text)
    _check_rollout(value)
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="python -m experiments.bench",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--out", required=True, type=Path, help=f"output folder for {RESULT_FILE} (created if missing)")
    parser.add_argument(
        "--batches", type=_positive_ints, default="1,64,256,1024,4096", help="comma-separated batch sizes of (b), (c)"
    )
    parser.add_argument("--steps", type=_steps, default=1000, help="control steps per measured rollout of (b) and (c)")
    parser.add_argument("--dtypes", type=_dtypes, default="float32,float64", help="comma-separated dtypes of (b), (c)")
    parser.add_argument("--grad-draws", type=positive_int, default=16, help="(d): draws of the gradient batch")
    parser.add_argument("--grad-duration", type=_horizon, default=2.0, help="(d): horizon of the gradient batch, s")
    parser.add_argument("--skip-extras", action="store_true", help="measure only (a)-(c), not (d) and (e)")
    parser.add_argument("--realism", default="ideal", help="realism profile of (c)-(e): ideal, lab, harsh or a file")
    return parser


def main(argv=None) -> int:
    """Parse and check every option, claim the output folder, then measure; 2 on bad input."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if mujoco is None:
        parser.error("the benchmark's reference is MuJoCo, not installed; install it: pip install 'mujoco>=3.1'")
    try:
        load_realism(args.realism)
    except ValueError as exc:
        parser.error(f"--realism: {exc}")
    folder = OutputFolder(args.out, "bench", overwrite=True)
    try:
        folder.claim()
    except FolderError as exc:
        parser.error(str(exc))
    try:
        use_cpu_cores()  # one JAX device per core; before any JAX work
        jax.config.update("jax_enable_x64", True)
        result = run(args)
        path = write_json(args.out / RESULT_FILE, result)
    finally:
        folder.release()
    print(f"wrote {path}")
    return 0


def run(args) -> dict:
    """Measure (a)-(c), and (d), (e) unless ``args.skip_extras``; the bench.json document."""
    model, nominal = rise_jax.paper_model()
    realism = load_realism(args.realism)
    dt = DT
    n_dof = model.n_dof
    n_devices = jax.device_count()
    mujoco_rate = mujoco_rk4_rate(model, nominal, 5 * args.steps)
    rows = []
    for dtype_name in args.dtypes:
        dtype = jnp.dtype(dtype_name)
        nom = nominal.astype(dtype)
        gains = {k: v.astype(dtype) for k, v in default_gains("rise", model, nominal).items()}
        scenario = jax.tree.map(lambda x: x.astype(dtype), paper_scenario(2, model.n_joints))
        hover = jnp.zeros(model.n_inputs, dtype).at[0].set(nom.total_mass * model.gravity)

        def open_loop(q0):
            def step(x, _):
                def f(y):
                    return jnp.concatenate([y[n_dof:], forward_dynamics(model, nom, y[:n_dof], y[n_dof:], hover)])

                k1 = f(x)
                k2 = f(x + 0.5 * dt * k1)
                k3 = f(x + 0.5 * dt * k2)
                k4 = f(x + dt * k3)
                return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

            return jax.lax.scan(step, jnp.concatenate([q0, jnp.zeros_like(q0)]), None, length=args.steps)[0]

        rollout = make_rollout(model, "rise", SimSettings(duration=args.steps * dt, record=False, realism=realism))
        plant = jax.jit(jax.vmap(open_loop))
        key = jax.random.PRNGKey(0)  # the sensors' noise, where the profile has sensors
        closed = jax.jit(jax.vmap(lambda p: rollout(p, nom, gains, scenario, key=key).metrics.tracking_cost))
        # Under a profile, the ideal loop is timed beside it: the profile's cost as a ratio
        # measured in the same run.
        ideal_rollout = make_rollout(model, "rise", SimSettings(duration=args.steps * dt, record=False))
        closed_ideal = None if realism.ideal else jax.jit(
            jax.vmap(lambda p: ideal_rollout(p, nom, gains, scenario).metrics.tracking_cost)
        )
        for batch in args.batches:
            factors = jnp.linspace(1.0, 1.3, batch, dtype=dtype)
            params = jax.vmap(lambda f: scale_params(nom, f))(factors)
            q0 = jnp.zeros((batch, model.n_dof), dtype)
            # One device (as XLA:CPU runs a program: ~1 core), then the draw axis split over
            # every device (one per core, rise_jax.batch.devices) as the Monte Carlo runs it.
            placements = [(1, q0, params)]
            if n_devices > 1 and batch % n_devices == 0:
                placements.append((n_devices, shard_draws(q0), shard_draws(params)))
            repeats = 3 if batch * args.steps <= 1024 * 1000 else 1  # big batches: long enough to time once
            for devices, q0_placed, params_placed in placements:
                c_open, t_open = _timed(plant, q0_placed, repeats=repeats)
                c_closed, t_closed = _timed(closed, params_placed, repeats=repeats)
                row = {
                    "dtype": dtype_name,
                    "batch": batch,
                    "devices": devices,
                    "open_loop_steps_per_s": batch * args.steps / t_open,
                    "closed_loop_steps_per_s": batch * args.steps / t_closed,
                    "open_loop_compile_s": c_open - t_open,
                    "closed_loop_compile_s": c_closed - t_closed,
                }
                row["open_loop_ratio_to_mujoco"] = row["open_loop_steps_per_s"] / mujoco_rate
                row["closed_loop_ratio_to_mujoco"] = row["closed_loop_steps_per_s"] / mujoco_rate
                if closed_ideal is not None:
                    _, t_ideal = _timed(closed_ideal, params_placed, repeats=repeats)
                    row["ideal_closed_loop_steps_per_s"] = batch * args.steps / t_ideal
                    row["closed_loop_over_ideal"] = t_ideal / t_closed
                    print(f"         ideal loop {row['ideal_closed_loop_steps_per_s']:9.3g} steps/s: the "
                          f"{realism.name} loop runs at {row['closed_loop_over_ideal']:.2f}x its rate", flush=True)  # fmt: skip
                rows.append(row)
                print(
                    f"{dtype_name:8s} batch {batch:5d} on {devices} device(s): open loop {row['open_loop_steps_per_s']:9.3g} "
                    f"steps/s ({row['open_loop_ratio_to_mujoco']:.2f}x MuJoCo before), closed loop "
                    f"{row['closed_loop_steps_per_s']:9.3g} ({row['closed_loop_ratio_to_mujoco']:.2f}x), "
                    f"compile {row['closed_loop_compile_s']:.1f} s",
                    flush=True,
                )
    # The machine is shared: MuJoCo is timed again after our runs and the faster of the two
    # is the reference, so a slow phase during its first timing cannot flatter our ratios.
    mujoco_before, mujoco_after = mujoco_rate, mujoco_rk4_rate(model, nominal, 5 * args.steps)
    mujoco_rate = max(mujoco_before, mujoco_after)
    for row in rows:
        row["open_loop_ratio_to_mujoco"] = row["open_loop_steps_per_s"] / mujoco_rate
        row["closed_loop_ratio_to_mujoco"] = row["closed_loop_steps_per_s"] / mujoco_rate

    def best_ratio(devices=None):
        rates = [
            r["closed_loop_steps_per_s"]
            for r in rows
            if r["dtype"] == "float32" and r["batch"] >= 256 and (devices is None or r["devices"] == devices)
        ]
        return max(rates) / mujoco_rate if rates else None

    result = {
        "closed_loop_ratio_to_mujoco": best_ratio(),
        # The same on one JAX device (about one core), for a per-core comparison with
        # MuJoCo's single thread.
        "closed_loop_ratio_to_mujoco_one_device": best_ratio(1),
        "host_cores": host_core_count(),
        "mujoco_rk4_steps_per_s": mujoco_rate,
        "mujoco_rk4_steps_per_s_before_after": [mujoco_before, mujoco_after],
        "rows": rows,
        "steps": args.steps,
        "realism": realism.name,
        "devices": [str(d) for d in jax.devices()],
    }
    print(
        f"MuJoCo open-loop RK4 (1 thread): {mujoco_before:.3g} steps/s before, {mujoco_after:.3g} after our runs; "
        f"ratios use {mujoco_rate:.3g}; closed_loop_ratio_to_mujoco = {result['closed_loop_ratio_to_mujoco']} "
        f"({n_devices} device(s) on {result['host_cores']} cores; on one device "
        f"{result['closed_loop_ratio_to_mujoco_one_device']})"
    )
    if not args.skip_extras:
        result["gradient"] = gradient_cost(model, nominal, args.grad_draws, args.grad_duration, jnp.float32, realism)
        g = result["gradient"]
        print(f"value_and_grad, {g['draws']} draws x {g['duration_s']} s f32, forward {g['forward_s']:.2f} s "
              f"(XLA temp {(g['forward_temp_bytes'] or 0) / 2**20:.1f} MiB):", flush=True)  # fmt: skip
        for name, v in g["variants"].items():
            print(
                f"  {name:24s} {v['value_and_grad_s']:.2f} s = {v['value_and_grad_over_forward']:.2f}x forward, "
                f"XLA temp {(v['value_and_grad_temp_bytes'] or 0) / 2**20:.0f} MiB, compile {v['value_and_grad_compile_s']:.1f} s",
                flush=True,
            )
        result["single_rollout_15s"] = [single_rollout(model, nominal, 15.0, d, realism) for d in (jnp.float32, jnp.float64)]
        for r in result["single_rollout_15s"]:
            print(f"one 15 s rollout, batch 1, {r['dtype']}: {r['wall_s']:.2f} s (compile {r['compile_s']:.1f} s)", flush=True)
    return result


if __name__ == "__main__":
    raise SystemExit(main())
