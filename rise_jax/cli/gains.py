"""``rise-jax gains``: a complete gains file for a model, any number of joints.

Each channel takes the shipped gains of the paper's matching channel (extra joints: the
paper's last joint); bandwidth gains are copied and force-level gains are scaled by the
channel's nominal effective inertia relative to the paper's (rise_jax.gains.gains_for_model).
A starting point to simulate, check and tune -- not a tuned result.
"""

from __future__ import annotations

from pathlib import Path

from rise_jax.cli import common
from rise_jax.gains import default_gains, gains_to_json, theorem2_violations
from rise_jax.output_files import write_text


def add_arguments(p) -> None:
    p.add_argument("--controller", choices=common.CONTROLLERS, default="rise", help="which controller")
    p.add_argument("--model", default=None, help="model file, TOML or URDF (default: the paper's arm)")
    p.add_argument("--out", required=True, help="gains JSON file to write")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    p.add_argument("--no-cache", action="store_true", help="do not use the persistent compilation cache")


def prepare(args):
    args.scenario, args.no_disturbance, args.float32 = "2", False, False
    model, nominal, _, _ = common.load_problem(args)
    gains = common.usage(default_gains, args.controller, model, nominal)

    def work(out: Path) -> int:
        write_text(out, gains_to_json(args.controller, gains))
        violations = theorem2_violations(args.controller, gains, model.n_joints)
        note = f"; note: Theorem 2's 2*Lambda_2 > 1 fails on {', '.join(violations)}" if violations else ""
        print(f"{args.controller} gains for {model.n_joints} joint(s) -> {out}{note}")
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
