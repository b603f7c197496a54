"""Peak memory of the tuner's gradient: value_and_grad of the batch loss, 15 s x B draws.

The target is 15 s x 64 draws in 8 GB with checkpointed scans (SimSettings.
checkpoint_every: one carry stored per chunk, a chunk's residuals recomputed in the
backward pass). Peak RSS is monotone within a process, so every configuration runs in
a FRESH subprocess, which reports

    rss_after_import_mb    the interpreter + jax + rise_jax (before any compile)
    hwm_after_compile_mb   peak after lowering + compiling (AOT, no execution)
    hwm_mb                 peak after one value_and_grad execution (the number to compare)

from /proc/self/status (VmRSS, VmHWM), and, because compiling alone can set a high-water
mark the execution never reaches, the peak OF THE EXECUTION itself:

    rss_before_run_mb      resident after compiling, inputs on the device
    run_peak_mb            VmHWM after the run with the mark reset to the current RSS just
                           before it (``echo 5 > /proc/self/clear_refs``, Linux >= 4.0)
    run_increment_mb       run_peak_mb - rss_before_run_mb: what the gradient itself needs

Setup: scenario 2, RISE Table I, saturation on,
smooth sign (eps 0.05), float64, per-body uniform +-30 % draws, dt = 1 ms (15 000 steps).

    python -m experiments.tuning_memory --out results/memory --draws 4,8,16 --checkpoint-every 250

writes memory.json (one record per configuration, plus least-squares lines
peak = a + b * draws for hwm_mb and run_peak_mb over the measured points and their values
at 64 draws, labelled as an extrapolation when 64 was not measured).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def _status_mb(field: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024.0  # kB -> MiB
    raise RuntimeError(f"{field} not in /proc/self/status")


def _reset_peak() -> bool:
    """Reset VmHWM to the current RSS (Linux >= 4.0); False where that is not allowed."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def measure(draws: int, duration: float, checkpoint_every: int) -> dict:
    """One configuration, in this process (run it in a fresh one: VmHWM never goes down)."""
    rss_import = _status_mb("VmRSS")
    import jax

    jax.config.update("jax_enable_x64", True)
    import rise_jax
    from rise_jax.batch.uncertainty import UncertaintySpec
    from rise_jax.controllers import ControlSettings
    from rise_jax.controllers.gains import default_gains
    from rise_jax.loop.rollout import SimSettings
    from rise_jax.scenarios.references import paper_scenario
    from tuning.loss import LossConfig
    from tuning.optimize import Problem, TuneConfig, Tuner
    from tuning.parametrize import GainParametrization

    rss_import = max(rss_import, _status_mb("VmRSS"))
    model, nominal = rise_jax.paper_model()
    settings = SimSettings(
        duration=duration, saturate=True, record=False, checkpoint_every=checkpoint_every,
        control=ControlSettings(sign="exact"),
    )  # fmt: skip
    problem = Problem(model, nominal, paper_scenario(2), "rise", default_gains("rise"), settings,
                      UncertaintySpec("uniform", 0.3), LossConfig())  # fmt: skip
    tuner = Tuner(problem, TuneConfig(draws=draws, heldout_draws=1), GainParametrization("rise", problem.initial_gains))
    fn = tuner.train_fn(0)
    d, keys, _ = tuner.training_draws(0)
    args = (tuner.param.initial_z, nominal, d.params, problem.scenario, d.disturbance, keys)
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    hwm_compile = _status_mb("VmHWM")
    rss_before = _status_mb("VmRSS")
    reset = _reset_peak()
    t0 = time.perf_counter()
    loss, grad, info = jax.block_until_ready(compiled(*args))
    run_s = time.perf_counter() - t0
    run_peak = _status_mb("VmHWM")
    return {
        "draws": draws,
        "duration_s": duration,
        "steps": settings.n_steps,
        "checkpoint_every": checkpoint_every,
        "rss_after_import_mb": rss_import,
        "hwm_after_compile_mb": hwm_compile,
        "hwm_mb": max(hwm_compile, run_peak),
        "rss_before_run_mb": rss_before,
        "run_peak_mb": run_peak if reset else None,
        "run_increment_mb": run_peak - rss_before if reset else None,
        "compile_s": compile_s,
        "run_s": run_s,
        "loss": float(loss),
        "grad_finite": bool(np.all(np.isfinite(np.asarray(grad)))),
        "draws_ok": int(np.sum(np.asarray(info.ok))),
        "jax_version": jax.__version__,
    }


def fit(records: list[dict], target: int) -> dict | None:
    """hwm = a + b * draws (least squares) over records with the same horizon and chunk."""
    if len({r["draws"] for r in records}) < 2:
        return None
    x = np.asarray([r["draws"] for r in records], float)
    measured = target in set(int(v) for v in x)
    out = {"kind": "measured point in the fit" if measured else f"EXTRAPOLATION from {sorted(set(int(v) for v in x))} draws"}
    for key in ("hwm_mb", "run_peak_mb"):
        if any(r.get(key) is None for r in records):
            continue
        b, a = np.polyfit(x, np.asarray([r[key] for r in records], float), 1)
        out[key] = {"intercept_mb": float(a), "per_draw_mb": float(b), f"at_{target}_draws_mb": float(a + b * target)}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True)
    p.add_argument("--draws", default="4,8,16")
    p.add_argument("--duration", type=float, default=15.0)
    p.add_argument("--checkpoint-every", default="250", help="comma-separated chunk sizes (0: no checkpointing)")
    p.add_argument("--target-draws", type=int, default=64)
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(measure(int(args.draws), args.duration, int(args.checkpoint_every))))
        return 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    records = []
    for ck in (int(c) for c in args.checkpoint_every.split(",")):
        for n in (int(v) for v in args.draws.split(",")):
            cmd = [sys.executable, "-m", "experiments.tuning_memory", "--out", str(out), "--child",
                   "--draws", str(n), "--duration", str(args.duration), "--checkpoint-every", str(ck)]  # fmt: skip
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                records.append({"draws": n, "checkpoint_every": ck, "error": proc.stderr.strip().splitlines()[-1:]})
            else:
                records.append(json.loads(proc.stdout.strip().splitlines()[-1]) | {"wall_s": time.perf_counter() - t0})
            print(json.dumps(records[-1]), flush=True)
            result = {"records": records, "fits": {}}
            for c in {r["checkpoint_every"] for r in records}:
                good = [r for r in records if r["checkpoint_every"] == c and "hwm_mb" in r]
                result["fits"][str(c)] = fit(good, args.target_draws)
            (out / "memory.json").write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
