"""Rotations, ZYX Euler angles and the arm's forward kinematics.

Conventions (seed section II):
  * world frame z up, gravity along -z;
  * base attitude phi = (roll, pitch, yaw), R = Rz(yaw) Ry(pitch) Rx(roll);
  * body angular velocity omega_b = Q(phi) phi_dot;
  * link frame i = parent frame * Translate(origin_xyz) * RPY(origin_rpy) * Rot(axis, theta_i),
    exactly as in URDF.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


def rot_x(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[o, z, z], [z, c, -s], [z, s, c]])


def rot_y(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[c, z, s], [z, o, z], [-s, z, c]])


def rot_z(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.array([[c, -s, z], [s, c, z], [z, z, o]])


def euler_zyx_matrix(phi):
    """R = Rz(phi[2]) Ry(phi[1]) Rx(phi[0]); phi: (3,) rad -> (3, 3)."""
    return rot_z(phi[2]) @ rot_y(phi[1]) @ rot_x(phi[0])


def euler_rate_matrix(phi):
    """Q(phi), the Jacobian of eq. (1)'s B: omega_body = Q(phi) phi_dot, (3, 3).

    Singular at |pitch| = pi/2 (Assumption 1 keeps us away from it).
    """
    sr, cr = jnp.sin(phi[0]), jnp.cos(phi[0])
    sp, cp = jnp.sin(phi[1]), jnp.cos(phi[1])
    o, z = jnp.ones_like(sr), jnp.zeros_like(sr)
    return jnp.array([[o, z, -sp], [z, cr, sr * cp], [z, -sr, cr * cp]])


def axis_angle_matrix(axis, angle):
    """Rodrigues' formula for a unit axis (3,) and an angle (scalar) -> (3, 3)."""
    k = skew(axis)
    return jnp.eye(3, dtype=k.dtype) + jnp.sin(angle) * k + (1.0 - jnp.cos(angle)) * (k @ k)


def skew(v):
    """The cross-product matrix: skew(a) @ b == cross(a, b)."""
    z = jnp.zeros_like(v[0])
    return jnp.array([[z, -v[2], v[1]], [v[2], z, -v[0]], [-v[1], v[0], z]])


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
    p, phi, theta = q[:3], q[3:6], q[6:]
    rotation = euler_zyx_matrix(phi)
    base_rotation = rotation
    origin = p
    origins, axes, rotations, coms = [], [], [], []
    for i in range(model.n_joints):
        origin = origin + rotation @ jnp.asarray(model.origin_xyz[i], dtype=q.dtype)
        fixed = rotation @ jnp.asarray(model.origin_rotation[i], dtype=q.dtype)
        axis_local = jnp.asarray(model.axis[i], dtype=q.dtype)
        rotation = fixed @ axis_angle_matrix(axis_local, theta[i])
        origins.append(origin)
        axes.append(fixed @ axis_local)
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


def system_com(model, params, q):
    """p_c, the CoM of the whole system in the world frame, (3,) m."""
    frames = link_frames(model, params, q)
    total = params.base_mass + jnp.sum(params.link_mass)
    weighted = params.base_mass * q[:3] + jnp.sum(params.link_mass[:, None] * frames.link_com, axis=0)
    return weighted / total
