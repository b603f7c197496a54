"""``rise-jax gains``: a complete gains file for a model, any number of joints.

Each channel takes the shipped gains of the paper's matching channel (extra joints: the
paper's last joint); bandwidth gains are copied and force-level gains are scaled by the
channel's nominal effective inertia relative to the paper's (rise_jax.controllers.gains.gains_for_model).
The effective inertia is the mass-matrix diagonal taken over the poses the arm is used at:
by default the median over the scenario's joint reference (--inertia-statistic), or at
one pose (--pose). A starting point to simulate, check and tune -- not a tuned result.
"""

from __future__ import annotations

import math
from pathlib import Path

from rise_jax.cli import common
from rise_jax.controllers.gains import (
    DEFAULT_INERTIA_STATISTIC,
    INERTIA_STATISTICS,
    channel_inertia,
    default_gains,
    gains_to_json,
    joint_range_rule,
    pose_rule,
    theorem2_violations,
)
from rise_jax.controllers.spec import channel_names
from rise_jax.files.output_files import write_text


def add_arguments(p) -> None:
    p.add_argument("--controller", choices=common.CONTROLLERS, default="rise", help="which controller")
    p.add_argument("--model", default=None, help="model file, TOML or URDF (default: the paper's arm)")
    p.add_argument(
        "--scenario", default="2",
        help="1 (regulation), 2 (circle) or a scenario TOML file: its joint reference is the range of poses",
    )  # fmt: skip
    p.add_argument(
        "--inertia-statistic", choices=INERTIA_STATISTICS, default=DEFAULT_INERTIA_STATISTIC,
        help="per channel, the statistic of the mass-matrix diagonal over the scenario's joint range",
    )  # fmt: skip
    p.add_argument(
        "--pose", default=None,
        help="joint angles in rad, comma-separated (e.g. 0,0,0): take the inertias at this one pose instead",
    )  # fmt: skip
    p.add_argument("--out", required=True, help="gains JSON file to write")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    p.add_argument("--no-cache", action="store_true", help="do not use the persistent compilation cache")


def parse_pose(text: str, n_joints: int) -> list[float]:
    """``--pose`` text -> n_joints finite angles (rad); UsageError naming the option otherwise."""
    fix = f"give {n_joints} joint angle(s) in rad, comma-separated, e.g. --pose {','.join(['0'] * n_joints)}"
    parts = [part.strip() for part in text.split(",")]
    values = []
    for part in parts:
        try:
            value = float(part)
        except ValueError:
            raise common.UsageError(f"--pose {text}: {part!r} is not a number; {fix}") from None
        if not math.isfinite(value):
            raise common.UsageError(f"--pose {text}: {part} is not finite; {fix}")
        values.append(value)
    if len(values) != n_joints:
        raise common.UsageError(f"--pose {text}: {len(values)} angle(s) for a {n_joints}-joint arm; {fix}")
    return values


def prepare(args):
    args.no_disturbance, args.float32 = False, False
    model, nominal, scenario, duration = common.load_problem(args)
    if args.pose is not None:
        rule = pose_rule(parse_pose(args.pose, model.n_joints))
    else:
        name = f"scenario {args.scenario}" if args.scenario in ("1", "2") else f"scenario {Path(args.scenario).name}"
        rule = common.usage(joint_range_rule, scenario.reference, model.n_joints, duration,
                            args.inertia_statistic, name)  # fmt: skip
    gains = common.usage(default_gains, args.controller, model, nominal, rule=rule)
    inertia = channel_inertia(model, nominal, rule.poses, rule.statistic)

    def work(out: Path) -> int:
        write_text(out, gains_to_json(args.controller, gains))
        violations = theorem2_violations(args.controller, gains, model.n_joints)
        note = f"; note: Theorem 2's 2*Lambda_2 > 1 fails on {', '.join(violations)}" if violations else ""
        print(f"{args.controller} gains for {model.n_joints} joint(s) -> {out}{note}")
        print(f"effective inertias: {rule.description}")
        names = channel_names(model.n_joints)
        units = {"x": "kg", "y": "kg", "z": "kg"}
        for group in ("u", "f"):
            for channel, value in zip(names[group], inertia[group]):
                print(f"  {channel}: {value:.6g} {units.get(channel, 'kg m^2')}")
        return 0

    return work


COMMAND = common.Command(
    name="gains",
    help="write a complete gains file for a model (any joint count) -> gains.json",
    description=__doc__,
    add_arguments=add_arguments,
    prepare=prepare,
    output="file",
)
