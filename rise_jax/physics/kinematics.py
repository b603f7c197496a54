"""Rotations, ZYX Euler angles and the arm's forward kinematics.

Conventions (seed section II):
  * world frame z up, gravity along -z;
  * base attitude phi = (roll, pitch, yaw), R = Rz(yaw) Ry(pitch) Rx(roll);
  * body angular velocity omega_b = Q(phi) phi_dot;
  * link frame i = parent frame * Translate(origin_xyz) * RPY(origin_rpy) * Rot(axis, theta_i),
    exactly as in URDF.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


# Small elementwise functions of a few inputs are recomputed in reverse mode instead of
# storing their scalar intermediates: a differentiated scan stores every residual of its
# body in a buffer of its own (one store kernel per residual per step), and recomputing
# these costs a fused elementwise kernel. prevent_cse=False: where the forward values are
# still at hand (no scan boundary between them), XLA may reuse them.
_recomputed = partial(jax.checkpoint, prevent_cse=False)


@_recomputed
def euler_zyx_matrix(phi):
    """R = Rz(phi[2]) Ry(phi[1]) Rx(phi[0]); phi: (3,) rad -> (3, 3).

    Written out entry by entry (elementwise code XLA fuses) rather than as two 3x3 products,
    which under vmap are two batched dot kernels each (and twice that in reverse mode).
    """
    roll, pitch, yaw = components(phi)
    sr, cr = jnp.sin(roll), jnp.cos(roll)
    sp, cp = jnp.sin(pitch), jnp.cos(pitch)
    sy, cy = jnp.sin(yaw), jnp.cos(yaw)
    return jnp.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def components(x, axis=0):
    """The slices of x along ``axis`` as a tuple, by one ``lax.unstack``.

    Why not ``x[0], x[1], ...``: reverse mode transposes every slice into its own
    zero-padded copy of x, summed afterwards (one kernel each on CPU, ~600 per closed-loop
    step); the transpose of one unstack is one stack.
    """
    return jax.lax.unstack(x, axis=axis)


@_recomputed
def cross(a, b):
    """a x b over the last axis (size 3), broadcasting like ``jnp.cross`` (see :func:`components`)."""
    a0, a1, a2 = components(a, -1)
    b0, b1, b2 = components(b, -1)
    return jnp.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def times_constant(a, c):
    """a @ c for a constant c (NumPy, known while tracing), as a sum of scaled columns of a.

    Zero entries of c are skipped and the rest is elementwise code that XLA fuses with its
    neighbours, instead of one batched dot kernel per product under vmap: the joint
    placements and axes of a model file are constants, mostly 0 and 1.
    """
    c = np.asarray(c)
    columns = c[:, None] if c.ndim == 1 else c
    a_columns = components(a, 1)
    out = []
    for j in range(columns.shape[1]):
        terms = [
            a_columns[k] if columns[k, j] == 1 else a_columns[k] * float(columns[k, j])
            for k in range(columns.shape[0])
            if columns[k, j] != 0
        ]
        out.append(sum(terms[1:], terms[0]) if terms else jnp.zeros(a.shape[0], a.dtype))
    return out[0] if c.ndim == 1 else jnp.stack(out, axis=1)


@_recomputed
def euler_rate_matrix(phi):
    """Q(phi), the Jacobian of eq. (1)'s B: omega_body = Q(phi) phi_dot, (3, 3).

    Singular at |pitch| = pi/2 (Assumption 1 keeps us away from it).
    """
    roll, pitch, _ = components(phi)
    sr, cr = jnp.sin(roll), jnp.cos(roll)
    sp, cp = jnp.sin(pitch), jnp.cos(pitch)
    o, z = jnp.ones_like(sr), jnp.zeros_like(sr)
    return jnp.array([[o, z, -sp], [z, cr, sr * cp], [z, -sr, cr * cp]])


@_recomputed
def euler_rate_matrix_inverse(phi):
    """Q(phi)^{-1} in closed form: phi_dot = Q^{-1} omega_body, (3, 3) (tan and 1/cos of the pitch).

    Written out so that solving with Q costs a few elementwise operations, in either direction
    of autodiff, instead of an elimination (tested against the inverse).
    """
    roll, pitch, _ = components(phi)
    sr, cr = jnp.sin(roll), jnp.cos(roll)
    secant = 1.0 / jnp.cos(pitch)
    tp = jnp.sin(pitch) * secant
    o, z = jnp.ones_like(sr), jnp.zeros_like(sr)
    return jnp.array([[o, sr * tp, cr * tp], [z, cr, -sr], [z, sr * secant, cr * secant]])


@_recomputed
def skew(v):
    """The cross-product matrix: skew(a) @ b == cross(a, b)."""
    v0, v1, v2 = components(v)
    z = jnp.zeros_like(v0)
    return jnp.array([[z, -v2, v1], [v2, z, -v0], [-v1, v0, z]])


class LinkFrames(NamedTuple):
    """World-frame placement of every link of one configuration (n = number of joints)."""

    base_rotation: jnp.ndarray  # (3, 3), R of the base
    joint_origin: jnp.ndarray  # (n, 3) m, o_i: position of joint i (= origin of link frame i)
    joint_axis: jnp.ndarray  # (n, 3), z_i: unit rotation axis of joint i, world frame
    link_rotation: jnp.ndarray  # (n, 3, 3), R_i: link frame i -> world
    link_com: jnp.ndarray  # (n, 3) m, c_i: CoM of link i


def link_frames(model, params, q) -> LinkFrames:
    """Forward kinematics of the serial chain for q = [p; phi; theta].

    The loop over joints is a Python loop: the number of joints is static and
    small, and XLA fuses the unrolled chain better than a scan of 3x3 products.
    """
    p, phi, theta = jnp.split(q, [3, 6])
    angles = components(theta)
    rotation = euler_zyx_matrix(phi)
    base_rotation = rotation
    origin = p
    origins, axes, rotations, coms = [], [], [], []
    for i in range(model.n_joints):
        origin = origin + times_constant(rotation, model.origin_xyz[i])
        fixed = times_constant(rotation, model.origin_rotation[i])
        # Rodrigues with a constant axis: fixed @ (I + sin K + (1 - cos) K^2).
        k = np.cross(np.asarray(model.axis[i], np.float64), -np.eye(3))  # skew(axis), constant
        angle = angles[i]
        rotation = (
            fixed + jnp.sin(angle) * times_constant(fixed, k) + (1.0 - jnp.cos(angle)) * times_constant(fixed, k @ k)
        )
        origins.append(origin)
        axes.append(times_constant(fixed, model.axis[i]))
        rotations.append(rotation)
        coms.append(origin + rotation @ params.link_com[i])
    if model.n_joints == 0:
        empty = jnp.zeros((0, 3), q.dtype)
        return LinkFrames(base_rotation, empty, empty, jnp.zeros((0, 3, 3), q.dtype), empty)
    return LinkFrames(
        base_rotation,
        jnp.stack(origins),
        jnp.stack(axes),
        jnp.stack(rotations),
        jnp.stack(coms),
    )


def tool_position(model, params, q):
    """World position of the tool point (the model's ``[tool]``), (3,) m.

    The point ``tool_offset`` fixed in link frame ``tool_link`` (the link frames of the
    dynamics, :func:`link_frames`; link 0 is the base CoM frame, at p). Defaults: the
    origin of the last link frame.
    """
    n = model.n_joints
    link = n if model.tool_link is None else int(model.tool_link)
    offset = np.zeros(3) if model.tool_offset is None else np.asarray(model.tool_offset, np.float64)
    if link == 0:
        return q[:3] + times_constant(euler_zyx_matrix(q[3:6]), offset)
    frames = link_frames(model, params, q)
    return frames.joint_origin[link - 1] + times_constant(frames.link_rotation[link - 1], offset)


def system_com(model, params, q):
    """p_c, the CoM of the whole system in the world frame, (3,) m."""
    frames = link_frames(model, params, q)
    total = params.base_mass + jnp.sum(params.link_mass)
    weighted = params.base_mass * q[:3] + jnp.sum(params.link_mass[:, None] * frames.link_com, axis=0)
    return weighted / total
