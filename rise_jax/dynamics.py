"""Equations of motion (1): M(q) qdd + C(q, qd) qd + G(q) = B(q) u + Delta.

q = [p; phi; theta] (6 + n): base CoM position (world), ZYX Euler angles, joint angles.
u = [T; tau_phi; tau_theta] (4 + n): thrust along body z, body torque, joint torques.

The mass matrix is assembled from geometric Jacobians of every link (no hand-typed
formula for one arm); the Coriolis/centrifugal term comes from the same Jacobians and
their time derivative (one forward-mode jvp), and is checked against autodiff of the
Lagrangian, C qd = d/dt(M) qd - d/dq (1/2 qd^T M qd). Single-instance; batch with vmap.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from rise_jax import unrolled as ur
from rise_jax.kinematics import euler_rate_matrix, euler_zyx_matrix, link_frames, skew


class Jacobians(NamedTuple):
    """Per-body Jacobians of CoM velocity and angular velocity (world frame), N = 6 + n."""

    linear: jnp.ndarray  # (n + 1, 3, N): base first, then links
    angular: jnp.ndarray  # (n + 1, 3, N)
    world_inertia: jnp.ndarray  # (n + 1, 3, 3) kg m^2: R_i I_i R_i^T
    mass: jnp.ndarray  # (n + 1,) kg
    com: jnp.ndarray  # (n + 1, 3) m, world position of each body's CoM


def body_jacobians(model, params, q) -> Jacobians:
    """Geometric Jacobians: v_ci = J_v,i(q) qd and omega_i = J_w,i(q) qd for every body."""
    n = model.n_joints
    dtype = q.dtype
    frames = link_frames(model, params, q)
    rotation = frames.base_rotation
    euler_to_world = rotation @ euler_rate_matrix(q[3:6])  # omega_world = R Q phi_dot
    eye3 = jnp.eye(3, dtype=dtype)

    # Base (link 0): v = p_dot, omega = R Q phi_dot.
    base_lin = jnp.concatenate([eye3, jnp.zeros((3, 3 + n), dtype)], axis=1)
    base_ang = jnp.concatenate([jnp.zeros((3, 3), dtype), euler_to_world, jnp.zeros((3, n), dtype)], axis=1)

    # Links: v_ci = p_dot + omega_b x (c_i - p) + sum_{j<=i} z_j x (c_i - o_j) theta_dot_j.
    lever = frames.link_com - q[:3]  # (n, 3)
    lin_euler = -jax.vmap(skew)(lever) @ euler_to_world  # (n, 3, 3)
    arm = frames.link_com[:, None, :] - frames.joint_origin[None, :, :]  # (i, j, 3)
    chain = jnp.tril(jnp.ones((n, n), dtype))  # joint j moves link i iff j <= i
    lin_theta = jnp.cross(frames.joint_axis[None, :, :], arm) * chain[:, :, None]  # (i, j, 3)
    link_lin = jnp.concatenate(
        [jnp.broadcast_to(eye3, (n, 3, 3)), lin_euler, jnp.swapaxes(lin_theta, 1, 2)], axis=2
    )
    ang_theta = frames.joint_axis[None, :, :] * chain[:, :, None]  # (i, j, 3)
    link_ang = jnp.concatenate(
        [jnp.zeros((n, 3, 3), dtype), jnp.broadcast_to(euler_to_world, (n, 3, 3)), jnp.swapaxes(ang_theta, 1, 2)],
        axis=2,
    )

    world_inertia = jnp.concatenate(
        [
            (rotation @ params.base_inertia @ rotation.T)[None],
            frames.link_rotation @ params.link_inertia @ jnp.swapaxes(frames.link_rotation, 1, 2),
        ]
    )
    return Jacobians(
        linear=jnp.concatenate([base_lin[None], link_lin]),
        angular=jnp.concatenate([base_ang[None], link_ang]),
        world_inertia=world_inertia,
        mass=jnp.concatenate([params.base_mass[None], params.link_mass]),
        com=jnp.concatenate([q[None, :3], frames.link_com]),
    )


class DynamicsTerms(NamedTuple):
    """M, C qd and G of eq. (1) at one state, from one Jacobian evaluation."""

    mass_matrix: jnp.ndarray  # (6 + n, 6 + n)
    coriolis: jnp.ndarray  # (6 + n,), C(q, qd) qd
    gravity: jnp.ndarray  # (6 + n,), G(q)
    jacobians: Jacobians


def _mass_matrix_from(jac: Jacobians):
    translational = jnp.einsum("b,bki,bkj->ij", jac.mass, jac.linear, jac.linear)
    rotational = jnp.einsum("bki,bkl,blj->ij", jac.angular, jac.world_inertia, jac.angular)
    return translational + rotational


def dynamics_terms(model, params, q, qd) -> DynamicsTerms:
    """M, C qd, G from the body Jacobians and their time derivative (Kane / projected Newton-Euler).

    With v_i = J_v,i qd, w_i = J_w,i qd and I_i = R_i I_i R_i^T (world frame),
        C qd = sum_i m_i J_v,i^T (J_v,i' qd) + J_w,i^T (I_i J_w,i' qd + w_i x I_i w_i),
    which is the Euler-Lagrange C qd of the kinetic energy 1/2 qd^T M qd (the tests check
    it against autodiff of that Lagrangian and against MuJoCo). J' qd is one forward-mode
    jvp of the Jacobians along qd -- far cheaper than differentiating M itself.
    """
    jac, jac_dot = jax.jvp(lambda x: body_jacobians(model, params, x), (q,), (qd,))
    lin_bias = jac_dot.linear @ qd  # (b, 3): J_v' qd
    ang_bias = jac_dot.angular @ qd  # (b, 3): J_w' qd
    omega = jac.angular @ qd  # (b, 3)
    spin = jnp.einsum("bkl,bl->bk", jac.world_inertia, omega)
    moment = jnp.einsum("bkl,bl->bk", jac.world_inertia, ang_bias) + jnp.cross(omega, spin)
    coriolis = jnp.einsum("b,bkj,bk->j", jac.mass, jac.linear, lin_bias) + jnp.einsum("bkj,bk->j", jac.angular, moment)
    gravity = model.gravity * jnp.einsum("b,bj->j", jac.mass, jac.linear[:, 2, :])
    return DynamicsTerms(_mass_matrix_from(jac), coriolis, gravity, jac)


def mass_matrix(model, params, q):
    """M(q) of eq. (1), (6 + n, 6 + n), symmetric positive definite."""
    return _mass_matrix_from(body_jacobians(model, params, q))


def gravity_vector(model, params, q):
    """G(q) = dV/dq with V = g sum_i m_i z_ci, (6 + n,)."""
    jac = body_jacobians(model, params, q)
    return model.gravity * jnp.einsum("b,bj->j", jac.mass, jac.linear[:, 2, :])


def coriolis_term(model, params, q, qd):
    """C(q, qd) qd of eq. (1), (6 + n,)."""
    return dynamics_terms(model, params, q, qd).coriolis


def coriolis_term_lagrangian(model, params, q, qd):
    """C qd = d/dt(M) qd - d/dq(1/2 qd^T M(q) qd) by autodiff of M: an independent check."""
    _, mdot_qd = jax.jvp(lambda x: mass_matrix(model, params, x) @ qd, (q,), (qd,))
    dkinetic_dq = jax.grad(lambda x: 0.5 * qd @ mass_matrix(model, params, x) @ qd)(q)
    return mdot_qd - dkinetic_dq


def input_matrix(model, q):
    """B(q) = blkdiag(R b3, Q^T, I_n) of eq. (1), (6 + n, 4 + n)."""
    n = model.n_joints
    dtype = q.dtype
    thrust_dir = euler_zyx_matrix(q[3:6])[:, 2]
    top = jnp.concatenate([thrust_dir[:, None], jnp.zeros((3, 3 + n), dtype)], axis=1)
    mid = jnp.concatenate([jnp.zeros((3, 1), dtype), euler_rate_matrix(q[3:6]).T, jnp.zeros((3, n), dtype)], axis=1)
    bottom = jnp.concatenate([jnp.zeros((n, 4), dtype), jnp.eye(n, dtype=dtype)], axis=1)
    return jnp.concatenate([top, mid, bottom], axis=0)


def generalized_force(model, q, u, delta=None):
    """B(q) u + Delta, the right-hand side of eq. (1), (6 + n,)."""
    force = input_matrix(model, q) @ u
    return force if delta is None else force + delta


def forward_dynamics(model, params, q, qd, u, delta=None):
    """qdd from eq. (1): solve M qdd = B u + Delta - C qd - G."""
    terms = dynamics_terms(model, params, q, qd)
    rhs = generalized_force(model, q, u, delta) - terms.coriolis - terms.gravity
    # Unrolled Cholesky (M is SPD): under vmap on CPU a LAPACK solve per instance costs
    # ~3x more than the scalar elimination (experiments/profile_step.py). Its custom
    # derivative reuses the factor: value_and_grad of the tuning loss ~17 % faster.
    return ur.spd_solve(terms.mass_matrix, rhs)


def energy(model, params, q, qd):
    """Kinetic plus potential energy, J (used to check integration and the EoM)."""
    jac = body_jacobians(model, params, q)
    kinetic = 0.5 * qd @ mass_matrix(model, params, q) @ qd
    return kinetic + model.gravity * jnp.sum(jac.mass * jac.com[:, 2])
