"""Export a model to MuJoCo's MJCF, the independent engine our dynamics are checked against.

The base is a free body whose frame is the base CoM frame; each joint is a hinge in a
child body placed at origin_xyz with orientation RPY(origin_rpy), its inertia given
as a full matrix about the link CoM. Contacts are disabled. MuJoCo rejects inertias
with a zero principal moment (the paper's link 2), so ``min_moment`` lifts zero
eigenvalues to a tiny positive value; tests apply the same lift to our parameters.

MuJoCo's free joint uses qvel = [p_dot (world); omega (body)], and qfrc_applied is the
matching dual: [force (world); torque (body); joint torques].
"""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

import jax
import numpy as np

from rise_jax.physics.kinematics import euler_rate_matrix, euler_zyx_matrix


def _quat_wxyz(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion of a rotation matrix in MuJoCo's order (w, x, y, z).

    scipy returns (x, y, z, w); the reorder is written out because ``scalar_first`` needs
    scipy >= 1.14 and the project supports older versions. scipy is imported here, where
    it is used, so importing this module (``rise-jax view``) does not load it.
    """
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(rotation).as_quat()[[3, 0, 1, 2]]


def _full_inertia(inertia) -> str:
    i = np.asarray(inertia, dtype=np.float64)
    return " ".join(repr(float(v)) for v in (i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]))


def _vec(v) -> str:
    return " ".join(repr(float(x)) for x in np.asarray(v, dtype=np.float64))


def lift_zero_moments(inertia, min_moment: float = 1e-9) -> np.ndarray:
    """Raise principal moments below ``min_moment`` to it (MuJoCo needs them positive)."""
    inertia = np.asarray(inertia, dtype=np.float64)
    moments, axes = np.linalg.eigh(inertia)
    return (axes * np.maximum(moments, min_moment)) @ axes.T


def to_mjcf(model, params) -> str:
    """An MJCF document of (model, params); params must have positive principal moments."""
    base_mass = float(params.base_mass)
    lines = [
        f"<mujoco model={quoteattr(model.name)}>",
        f'  <option gravity="0 0 {-model.gravity!r}" timestep="0.001" integrator="RK4">',
        '    <flag contact="disable"/>',
        "  </option>",
        "  <worldbody>",
        '    <body name="base" pos="0 0 0">',
        '      <freejoint name="base"/>',
        f'      <inertial pos="0 0 0" mass="{base_mass!r}" fullinertia="{_full_inertia(params.base_inertia)}"/>',
    ]
    indent = "      "
    for i in range(model.n_joints):
        quat = _quat_wxyz(model.origin_rotation[i])
        lines.append(f'{indent}<body name="link{i + 1}" pos="{_vec(model.origin_xyz[i])}" quat="{_vec(quat)}">')
        indent += "  "
        lines.append(f'{indent}<joint name="joint{i + 1}" type="hinge" axis="{_vec(model.axis[i])}"/>')
        lines.append(
            f'{indent}<inertial pos="{_vec(params.link_com[i])}" mass="{float(params.link_mass[i])!r}" '
            f'fullinertia="{_full_inertia(params.link_inertia[i])}"/>'
        )
    for _ in range(model.n_joints):
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    lines += ["    </body>", "  </worldbody>", "</mujoco>"]
    return "\n".join(lines) + "\n"


def to_mujoco_state(q, qd):
    """(qpos, qvel) of the MJCF model for our (q, qd): Euler rates become body rates."""
    q, qd = np.asarray(q, np.float64), np.asarray(qd, np.float64)
    quat = _quat_wxyz(np.asarray(euler_zyx_matrix(q[3:6])))
    omega_body = np.asarray(euler_rate_matrix(q[3:6])) @ qd[3:6]
    qpos = np.concatenate([q[:3], quat, q[6:]])
    qvel = np.concatenate([qd[:3], omega_body, qd[6:]])
    return qpos, qvel


def to_mujoco_force(q, generalized_force):
    """qfrc for MuJoCo from a generalised force in our q coordinates.

    Power is coordinate-free: F_q . qd = F_mj . qvel with qvel = blkdiag(I, Q, I) qd,
    so F_mj = blkdiag(I, Q^{-T}, I) F_q.
    """
    force = np.array(generalized_force, np.float64)
    force[3:6] = np.linalg.solve(np.asarray(euler_rate_matrix(q[3:6])).T, force[3:6])
    return force


def from_mujoco_acceleration(q, qd, qacc):
    """Our qdd from MuJoCo's qacc: phi_dd = Q^{-1} (omega_dot - Q_dot phi_dot)."""
    q, qd = np.asarray(q, np.float64), np.asarray(qd, np.float64)
    Q, Q_dot = jax.jvp(euler_rate_matrix, (q[3:6],), (qd[3:6],))
    qdd = np.array(qacc, np.float64)
    qdd[3:6] = np.linalg.solve(np.asarray(Q), qacc[3:6] - np.asarray(Q_dot) @ qd[3:6])
    return qdd
