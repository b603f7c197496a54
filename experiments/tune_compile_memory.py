"""Which of a tune's first programs needs the memory while it compiles, under a realism profile.

A ``rise-jax tune`` compiles its first programs (training loss, sampled-loop stability
check, control-rate check, held-out evaluation: ``tuning.tuner.Tuner.first_programs``)
side by side before its first iteration. This measures each one alone, in a fresh
subprocess (VmHWM never goes down within a process), on the RISE tune's problem:
scenario 2, per-body ±30 % draws, limits on, the profile's draws, float64, an empty
compilation cache (none is used). Per program it reports

    ops            StableHLO operations of the lowered module (its text's ``=`` lines)
    lower_s        trace + lower
    compile_s      XLA's compile
    rss_before_mb  resident before lowering
    peak_mb        VmHWM after compiling (the high-water mark the compile set)
    run_s          one call of the compiled program on the tuner's first inputs
    run_peak_mb    VmHWM after that call

    python -m experiments.tune_compile_memory --realism harsh --out DIR

writes ``DIR/compile_memory.json``. The program list and inputs are the tuner's own, so
what is measured is what ``tune`` compiles (``--draws``, ``--heldout-draws``,
``--duration``, ``--stability-every`` as ``tune``'s flags).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import jax

from rise_jax.batch.devices import use_cpu_cores
from rise_jax.controllers import ControlSettings
from rise_jax.controllers.gains import load_gains, load_gains_control
from rise_jax.loop.realism import load_realism
from rise_jax.loop.rollout import SimSettings
from rise_jax.robot.model import paper_model
from rise_jax.scenarios.references import paper_scenario
from tuning.loss import LossConfig, default_stability_weight
from tuning.optimize import Problem, TuneConfig, Tuner
from tuning.parametrize import GainParametrization


def _status_mb(field: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"{field} not in /proc/self/status")


def build_tuner(args):
    model, nominal = paper_model()
    gains = load_gains(args.gains, model.n_joints, "rise", warn=False)[1]
    control = load_gains_control(args.gains)
    settings = SimSettings(duration=args.duration, checkpoint_every=500, saturate=True, record=False,
                           realism=load_realism(args.realism),
                           control=ControlSettings(**control))  # fmt: skip
    loss = LossConfig(stability_weight=default_stability_weight(settings), stability_every=args.stability_every)
    problem = Problem(model, nominal, paper_scenario(2), "rise", gains, settings, loss=loss)
    config = TuneConfig(draws=args.draws, heldout_draws=args.heldout_draws, seed=0)
    return Tuner(problem, config, GainParametrization("rise", gains, enforce_theorem2=True))


def measure_one(args) -> dict:
    """Lower and compile program ``args.program`` (its index in the flattened first-program list) here."""
    use_cpu_cores()  # the draws sharded over one device per core, as the CLI has them
    jax.config.update("jax_enable_x64", True)
    tuner = build_tuner(args)
    calls = [(label, fn, inputs) for label, _, entry in reversed(tuner.first_programs(0)) for fn, inputs in entry]
    label, fn, inputs = calls[args.program]
    rss = _status_mb("VmRSS")
    t0 = time.perf_counter()
    lowered = fn.lower(*inputs)
    ops = sum(1 for line in lowered.as_text().splitlines() if " = " in line)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    peak_compile = _status_mb("VmHWM")
    jax.block_until_ready(compiled(*inputs))
    t3 = time.perf_counter()
    return {"program": args.program, "label": label, "ops": ops, "lower_s": round(t1 - t0, 2),
            "compile_s": round(t2 - t1, 2), "rss_before_mb": round(rss), "peak_mb": round(peak_compile),
            "run_s": round(t3 - t2, 2), "run_peak_mb": round(_status_mb("VmHWM")),
            "count": len(calls)}  # fmt: skip


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--realism", default="harsh")
    p.add_argument("--gains", default="rise_jax/data/gains/rise_lab_tuned.json")
    p.add_argument("--draws", type=int, default=8)
    p.add_argument("--heldout-draws", type=int, default=16)
    p.add_argument("--duration", type=float, default=6.0)
    p.add_argument("--stability-every", type=float, default=2.0)
    p.add_argument("--program", type=int, default=None, help="(internal) measure this one here")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    if args.program is not None:
        print(json.dumps(measure_one(args)), flush=True)
        return 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    records, index, count = [], 0, 1
    base = list(argv if argv is not None else sys.argv[1:])
    while index < count:
        # No persistent cache here: every program compiles.
        done = subprocess.run([sys.executable, "-m", "experiments.tune_compile_memory", *base, "--program", str(index)],
                              capture_output=True, text=True)  # fmt: skip
        if done.returncode:
            sys.stderr.write(done.stderr[-3000:])
            return done.returncode
        record = json.loads(done.stdout.strip().splitlines()[-1])
        count = record.pop("count")
        print(json.dumps(record), flush=True)
        records.append(record)
        index += 1
    doc = {"realism": args.realism, "gains": args.gains, "draws": args.draws, "heldout_draws": args.heldout_draws,
           "duration_s": args.duration, "stability_every_s": args.stability_every, "programs": records}  # fmt: skip
    (out / "compile_memory.json").write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
