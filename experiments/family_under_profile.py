"""Gain sets on held-out trajectories of the default scenario family, under a realism profile.

Each draw is a trajectory of the family (circles and figure-eights at the paper's speeds)
with its own per-body ±30 % plant and its own profile numbers (sensor noise, motor
constants), flown for 15 s with the exact sign and the actuator limits on: the tuner's
held-out report (``tuning.tuner.heldout_report``), so the statistics are over each set's
successful draws. Every set flies the same draws. A gains file's ``control`` entry (its
command filter) applies; ``--filter-wn`` and ``--attitude-reference`` set the filter of a
set without one (Table I).

    python -m experiments.family_under_profile --realism lab --draws 500 --out DIR \\
        --gains rise_jax/data/gains/rise_lab_tuned.json --gains table1 --filter-wn 20 --attitude-reference filtered
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax

from rise_jax.controllers import ControlSettings
from rise_jax.controllers.gains import default_gains, load_gains, load_gains_control
from rise_jax.loop.realism import load_realism
from rise_jax.loop.rollout import SimSettings
from rise_jax.robot.model import paper_model
from rise_jax.scenarios.references import paper_scenario
from rise_jax.scenarios.scenario_family import default_family
from tuning.optimize import Problem, TuneConfig, Tuner
from tuning.parametrize import GainParametrization

TABLE_I = "table1"


def profile_tuner(model, nominal, gains, control: dict, realism: str, draws: int, seed: int, family=None) -> Tuner:
    """A tuner that only evaluates: RISE ``gains`` on scenario 2 (or ``family``) under the
    profile ``realism``, 15 s, limits on, with the command filter ``control``, ``draws``
    rollouts per batch of the streams of ``seed``."""
    settings = SimSettings(saturate=True, record=False, realism=load_realism(realism),
                           control=ControlSettings(**control))  # fmt: skip
    problem = Problem(model, nominal, paper_scenario(2), "rise", gains, settings, family=family)
    return Tuner(problem, TuneConfig(draws=1, heldout_draws=draws, seed=seed), GainParametrization("rise", gains))


def evaluate(gains_arg: str, realism: str, draws: int, seed: int, filter_control: dict) -> dict:
    """The held-out report of one gain set (a file, or ``table1``) on ``draws`` family trajectories."""
    model, nominal = paper_model()
    if gains_arg == TABLE_I:
        gains, control = default_gains("rise"), filter_control
    else:
        gains, control = load_gains(gains_arg, model.n_joints, "rise", warn=False)[1], load_gains_control(gains_arg)
    tuner = profile_tuner(model, nominal, gains, control, realism, draws, seed, family=default_family(model.n_joints))
    report = tuner.evaluate_heldout(gains)
    report["control"] = control
    return report


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gains", action="append", required=True, help=f"a gains file, or {TABLE_I!r} (repeatable)")
    p.add_argument("--realism", default="lab", help="profile name or file")
    p.add_argument("--draws", type=int, default=500)
    p.add_argument("--seed", type=int, default=7, help="the tuner seed whose held-out stream is drawn")
    p.add_argument("--filter-wn", type=float, default=None, help="command filter of a set without a control entry")
    p.add_argument("--attitude-reference", choices=("auto", "filtered", "raw"), default=None)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    filter_control = {k: v for k, v in (("filter_wn", args.filter_wn), ("attitude_reference", args.attitude_reference))
                      if v is not None}  # fmt: skip
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for gains_arg in args.gains:
        report = evaluate(gains_arg, args.realism, args.draws, args.seed, filter_control)
        name = TABLE_I if gains_arg == TABLE_I else Path(gains_arg).stem
        (out / f"{name}.json").write_text(json.dumps(report, indent=2) + "\n")
        tool = report["median_final_rms_ee_error_norm_m"]
        print(f"{name}: {report['status_counts']['ok']}/{report['draws']} ok, median tool error "
              f"{'n/a' if tool is None else f'{1e3 * tool:.2f} mm'}", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
