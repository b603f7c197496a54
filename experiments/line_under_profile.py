"""The log-gain line between a start and a tuned gain set, validated under a realism profile.

``rise-jax tune --validate-draws N --target-success p`` backs off along the straight line in
log-gain space from the tuned gains towards the start, under the profile it tuned on
(:func:`tuning.validate.validate_and_back_off`). This runs the same back-off under any
profile: tune on one vehicle, then find how much of the tuning holds on a worse one. Each
point of the line flies the same fresh draws of the tuner's validation stream for ``--seed``
(per-body ±30 %, the paper's disturbance, the profile's numbers drawn per draw, scenario 2,
15 s, exact sign, actuator limits on); a point stops once its failures exceed what the
target allows. The tuned file's ``control`` entry (its command filter) applies to every
point. Writes ``validation.json`` (every point tried) and, where a point reaches the
target, its gains as ``gains.json``. ``--at A`` only writes the gains of the point a = A
(a starting point for another tune), without flying it.

    python -m experiments.line_under_profile --start experiments/outputs/lab_start/rise_lab_start.json \\
        --tuned rise_jax/data/gains/rise_lab_tuned.json --realism harsh --draws 500 --target 0.99 --out DIR
    python -m experiments.line_under_profile --start ... --tuned ... --at 0.7 --out DIR
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

from experiments.family_under_profile import profile_tuner
from rise_jax.controllers.gains import load_gains, load_gains_control, save_gains
from rise_jax.robot.model import paper_model
from tuning.parametrize import GainParametrization
from tuning.validate import line_point, validate_and_back_off


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--start", required=True, help="gains file at a = 0")
    p.add_argument("--tuned", required=True, help="gains file at a = 1 (its control entry applies)")
    p.add_argument("--realism", default=None, help="profile name or file (required unless --at)")
    p.add_argument("--at", type=float, default=None, help="only write the gains at a = AT (0: start, 1: tuned)")
    p.add_argument("--draws", type=int, default=500, help="validation draws per point")
    p.add_argument("--target", type=float, default=0.99, help="target success rate (one-sided 95 %% lower bound)")
    p.add_argument("--steps", type=int, default=10, help="points after a = 1: a = 1, 1 - 1/steps, ..., 0")
    p.add_argument("--chunk", type=int, default=100, help="draws per compiled batch")
    p.add_argument("--seed", type=int, default=0, help="the tuner seed whose validation stream is drawn")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    model, nominal = paper_model()
    start = load_gains(args.start, model.n_joints, "rise", warn=False)[1]
    tuned = load_gains(args.tuned, model.n_joints, "rise", warn=False)[1]
    control = load_gains_control(args.tuned)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.at is not None:
        point = line_point(GainParametrization("rise", start), start, tuned, args.at)
        save_gains(out / "gains.json", "rise", {k: np.asarray(v) for k, v in point.items()}, control)
        print(f"a = {args.at:g} -> {out / 'gains.json'}")
        return 0
    if args.realism is None:
        p.error("--realism is required unless --at is given")
    tuner = profile_tuner(model, nominal, start, control, args.realism, args.chunk, args.seed)
    validation = validate_and_back_off(tuner, start, tuned, args.draws, args.target, steps=args.steps)
    gains = validation.pop("gains")
    if validation["reached"]:
        save_gains(out / "gains.json", "rise", {k: np.asarray(v) for k, v in gains.items()}, control)
    record = {"start": args.start, "tuned": args.tuned, "realism": args.realism, "seed": args.seed, **validation}
    (out / "validation.json").write_text(json.dumps(record, indent=2) + "\n")
    verdict = f"a = {validation['fraction']:.2f} reaches it" if validation["reached"] else "no point reaches it"
    print(f"target {args.target:g} under {args.realism}: {verdict} ({validation['wall_time_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
