"""A gains file with chosen channels made slower by time scaling, as a start for a vehicle
whose motors lag and whose sensors sample slowly (for example the ``lab`` realism profile).

Slowing a channel's loop by a factor s (its bandwidth times s) scales each gain by s to
the power of its time dimension, so that the slowed loop on a slowed reference is the
original loop in slowed time:

- RISE: the position gain K_p by s^2, the velocity gain K_d, the error filter Lambda_1
  and the feedback gain K + rho of eq. (12) by s (K is lowered so that K + rho scales,
  rho being one scalar per subsystem). Lambda_2 and Lambda_3 are kept, so Theorem 2
  holds as before.
- DOB: K_p by s^2, K_d by s, the Q-filter time constant eps by 1/s, the clip of the
  disturbance estimate (a force) by s^2.
- ASMC: the sliding-surface slope Lambda and the linear reaching gain A by s, the
  switching gain K (a force) and the adaptation rate Gamma by s^2.

    python -m experiments.slow_gains --attitude 0.7 --yaw 0.15 --z 0.5 --filter-wn 20 \
        --attitude-reference filtered --out rise_lab_start.json

starts from Table I (``--gains FILE`` for another gains file of any controller).
``--filter-wn`` and ``--attitude-reference`` go into the file's "control" entry: the
roll/pitch command filter the gains are to be flown with (a slower, filtered attitude
reference for motion capture at 120 Hz).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

from rise_jax.controllers import gain_spec
from rise_jax.controllers.gains import load_gains, save_gains

FLOOR = 1e-3  # K must stay positive (validate_gains); where K + rho would go below rho, K is this


# The power of s each gain of the law scales with (by its role in rise_jax.controllers' gain specs).
TIME_ORDERS = {
    "dob": {"kp": 2, "kd": 1, "eps": -1, "limit": 2},
    "asmc": {"lambda": 1, "a": 1, "k": 2, "gamma": 2},
}


def slowed(gains: dict, attitude: float = 1.0, z: float = 1.0, joints: float = 1.0, xy: float = 1.0,
           yaw: float = 1.0, controller: str = "rise") -> dict:  # fmt: skip
    """``gains`` of ``controller`` with q_f = [z; roll; pitch; yaw; joints] and q_u = [x; y]
    slowed by the factors; yaw by ``attitude`` x ``yaw``."""
    g = {k: np.asarray(v, float) for k, v in gains.items()}
    spec = gain_spec(controller)
    factor = np.ones(len(next(v for k, v in g.items() if spec.groups[k] == "f")))  # z, roll, pitch, yaw, joints
    factor[0], factor[1:4], factor[4:] = z, attitude, joints
    factor[3] *= yaw
    factors = {"f": factor, "u": np.full(2, float(xy))}
    out = dict(g)
    if controller == "rise":
        for sub, s in factors.items():
            rho = float(g[f"rho_{sub}"])
            out[f"K_{sub}p"] = g[f"K_{sub}p"] * s**2
            out[f"K_{sub}d"] = g[f"K_{sub}d"] * s
            out[f"Lambda_{sub}1"] = g[f"Lambda_{sub}1"] * s
            out[f"K_{sub}"] = np.maximum(s * (g[f"K_{sub}"] + rho) - rho, FLOOR)
        return out
    for sub, s in factors.items():
        for role, name in spec.law_names(sub).items():
            out[name] = g[name] * s ** TIME_ORDERS[controller][role]
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gains", type=Path, help="gains file to start from, of any controller (default: Table I)")
    for name in ("attitude", "z", "joints", "xy"):
        p.add_argument(f"--{name}", type=float, default=1.0, help=f"bandwidth factor of the {name} channels")
    p.add_argument("--yaw", type=float, default=1.0,
                   help="further factor of the yaw channel (a multirotor's yaw authority, rotor drag, is small)")
    p.add_argument("--filter-wn", type=float, help="rad/s: the command filter to fly the gains with")
    p.add_argument("--attitude-reference", choices=("auto", "filtered", "raw"))
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)  # the file's numbers as written, not rounded to float32
    source = args.gains or Path(__file__).resolve().parents[1] / "rise_jax" / "data" / "gains" / "rise_table1.json"
    raw = json.loads(source.read_text())
    spec = gain_spec(raw.get("controller", "rise"))
    n_joints = len(next(raw[name] for name in spec.names if spec.groups[name] == "f")) - 4
    controller, gains = load_gains(source, n_joints, warn=False)
    control = {k: v for k, v in (("filter_wn", args.filter_wn), ("attitude_reference", args.attitude_reference))
               if v is not None}  # fmt: skip
    out = slowed(gains, args.attitude, args.z, args.joints, args.xy, args.yaw, controller)
    save_gains(args.out, controller, out, control)
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
