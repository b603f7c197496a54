"""Equations of motion (1): M(q) qdd + C(q, qd) qd + G(q) = B(q) u + Delta.

q = [p; phi; theta] (6 + n): base CoM position (world), ZYX Euler angles, joint angles.
u = [T; tau_phi; tau_theta] (4 + n): thrust along body z, body torque, joint torques.

M, C qd and G are computed in composite-body form from the structure every body's Jacobian
shares (:func:`dynamics_terms`); C qd uses the bias accelerations J' qd of an outward
recursion over the chain (no Jacobian derivative is formed). The dense formula from the per-body geometric Jacobians
(:func:`body_jacobians`, :func:`mass_matrix_from_jacobians`) and autodiff of the
Lagrangian, C qd = d/dt(M) qd - d/dq (1/2 qd^T M qd), are kept as independent checks
(tests, and MuJoCo). :func:`inverse_dynamics` (recursive Newton-Euler) gives M qdd + C qd + G
without M; the rollout's plant (:func:`plant_accelerations`) uses it for its reverse-mode
rule. Single-instance; batch with vmap.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from rise_jax.physics import unrolled as ur
from rise_jax.physics.kinematics import components, cross, euler_rate_matrix, euler_zyx_matrix, link_frames, skew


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
    lin_theta = cross(frames.joint_axis[None, :, :], arm) * chain[:, :, None]  # (i, j, 3)
    link_lin = jnp.concatenate([jnp.broadcast_to(eye3, (n, 3, 3)), lin_euler, jnp.swapaxes(lin_theta, 1, 2)], axis=2)
    ang_theta = frames.joint_axis[None, :, :] * chain[:, :, None]  # (i, j, 3)
    link_ang = jnp.concatenate(
        [jnp.zeros((n, 3, 3), dtype), jnp.broadcast_to(euler_to_world, (n, 3, 3)), jnp.swapaxes(ang_theta, 1, 2)],
        axis=2,
    )

    world_inertia = _world_inertias(params, frames)
    return Jacobians(
        linear=jnp.concatenate([base_lin[None], link_lin]),
        angular=jnp.concatenate([base_ang[None], link_ang]),
        world_inertia=world_inertia,
        mass=jnp.concatenate([params.base_mass[None], params.link_mass]),
        com=jnp.concatenate([q[None, :3], frames.link_com]),
    )


def _world_inertias(params, frames):
    """R_i I_i R_i^T of every body (base first), (n + 1, 3, 3): the inertias in the world frame."""
    R, links = frames.base_rotation, frames.link_rotation
    return jnp.concatenate(
        [(R @ params.base_inertia @ R.T)[None], links @ params.link_inertia @ jnp.swapaxes(links, 1, 2)]
    )


class DynamicsTerms(NamedTuple):
    """M, C qd and G of eq. (1) at one state, with the M blocks Proposition 1 needs."""

    mass_matrix: jnp.ndarray  # (6 + n, 6 + n)
    coriolis: jnp.ndarray  # (6 + n,), C(q, qd) qd
    gravity: jnp.ndarray  # (6 + n,), G(q)
    total_mass: jnp.ndarray  # () kg, m_L
    com: jnp.ndarray  # (3,) m, system CoM p_c
    M_tr: jnp.ndarray  # (3, 3 + n), M[:3, 3:] (M[:3, :3] = m_L I_3: p is the base CoM)
    M_rr: jnp.ndarray  # (3 + n, 3 + n), M[3:, 3:]

    @property
    def M_r(self):
        """M_r~ = M_rr - M_tr^T M_tr / m_L, the Schur complement of M_t = m_L I_3 (Proposition 1)."""
        return self.M_rr - self.M_tr.T @ self.M_tr / self.total_mass


class _Motion(NamedTuple):
    """Placement, velocity and velocity-product ("bias", qdd = 0) acceleration of every body."""

    euler_to_world: jnp.ndarray  # (3, 3) E = R Q: omega_world = E phi_dot
    lever: jnp.ndarray  # (n, 3) c_i - p
    joint_lever: jnp.ndarray  # (n, n, 3) [i, j]: c_i - o_j
    joint_axis: jnp.ndarray  # (n, 3) z_j, world frame
    world_inertia: jnp.ndarray  # (n + 1, 3, 3) R_i I_i R_i^T, base first
    angular_velocity: jnp.ndarray  # (n + 1, 3) omega_i, base first
    link_bias: jnp.ndarray  # (n, 3) CoM acceleration of link i: J_v,i' qd (+ J_v,i qdd if given)
    angular_bias: jnp.ndarray  # (n + 1, 3) J_w,i' qd (+ J_w,i qdd), base first


def _motion(model, params, q, qd, qdd=None) -> _Motion:
    """Forward kinematics, then the outward velocity / acceleration recursion.

    Vectors fixed in a body rotate with it (x' = w x x), so with o_0 = p, w_0 = E phi',
    alpha_0 = R Q' phi' + E phi'' (R' Q phi' = w_0 x w_0 = 0) and a_o(0) = p'':
        w_i = w_(i-1) + z_i theta_i',  alpha_i = alpha_(i-1) + w_(i-1) x z_i theta_i' + z_i theta_i'',
        a_o(i) = a_o(i-1) + alpha_(i-1) x r_i + w_(i-1) x (w_(i-1) x r_i),  r_i = o_i - o_(i-1),
        a_ci = a_o(i) + alpha_i x s_i + w_i x (w_i x s_i),  s_i = c_i - o_i.
    With qdd = None (zero) these are the bias accelerations J' qd: equal to a jvp of the
    body velocities along qd (tested through C qd), with no derivative of any rotation.
    """
    n = model.n_joints
    frames = link_frames(model, params, q)
    rotation = frames.base_rotation
    p, phi = q[:3], q[3:6]
    _, phi_dot, theta_dot = jnp.split(qd, [3, 6])
    Q, Q_dot = jax.jvp(euler_rate_matrix, (phi,), (phi_dot,))
    E = rotation @ Q
    omega, alpha = E @ phi_dot, rotation @ (Q_dot @ phi_dot)
    origin, a_origin = p, jnp.zeros(3, q.dtype)
    if qdd is not None:
        p_ddot, phi_ddot, theta_ddot = jnp.split(qdd, [3, 6])
        alpha, a_origin = alpha + E @ phi_ddot, p_ddot
        theta_ddot = components(theta_ddot)
    # One unstack per stacked quantity (see components): its transpose is one stack.
    origins, axes, coms = (components(x) for x in (frames.joint_origin, frames.joint_axis, frames.link_com))
    theta_dot = components(theta_dot)
    omegas, alphas, link_bias = [omega], [alpha], []
    for i in range(n):
        r = origins[i] - origin
        a_origin = a_origin + cross(alpha, r) + cross(omega, cross(omega, r))
        origin = origins[i]
        joint_rate = axes[i] * theta_dot[i]
        alpha = alpha + cross(omega, joint_rate)
        if qdd is not None:
            alpha = alpha + axes[i] * theta_ddot[i]
        omega = omega + joint_rate
        s = coms[i] - origin
        link_bias.append(a_origin + cross(alpha, s) + cross(omega, cross(omega, s)))
        omegas.append(omega)
        alphas.append(alpha)
    world_inertia = _world_inertias(params, frames)
    return _Motion(
        euler_to_world=E,
        lever=frames.link_com - q[:3],
        joint_lever=frames.link_com[:, None, :] - frames.joint_origin[None, :, :],
        joint_axis=frames.joint_axis,
        world_inertia=world_inertia,
        angular_velocity=jnp.stack(omegas),
        link_bias=jnp.stack(link_bias) if link_bias else jnp.zeros((0, 3), q.dtype),
        angular_bias=jnp.stack(alphas),
    )


def dynamics_terms(model, params, q, qd) -> DynamicsTerms:
    """M, C qd, G of eq. (1) in composite-body form (Kane's equations, block by block).

    Every body's Jacobians have a fixed structure, J_v,0 = [I 0 0], J_w,0 = [0 E 0] for
    the base and J_v,i = [I, -[l_i]x E, L_i], J_w,i = [0, E, Z_i] for link i (l_i = c_i - p,
    L_i[:, j] = z_j x (c_i - o_j) and Z_i[:, j] = z_j for j <= i), so
        M = [[m_L I, -[h]x E, sum m_i L_i], [., E^T W E, E^T K], [., ., sum m_i L_i^T L_i + Z_i^T I_i Z_i]]
    with h = sum m_i l_i, W the composite inertia about p and K = sum m_i l_i x L_i + I_i Z_i.
    C qd + G = sum_i J_v,i^T m_i (a_i + g b3) + J_w,i^T (I_i alpha_i + w_i x I_i w_i), where
    a_i, alpha_i are the bias accelerations (J' qd, from an outward recursion). Tested
    against the dense Jacobian formula (:func:`mass_matrix_from_jacobians`), autodiff of the
    Lagrangian and MuJoCo; about 2x fewer FLOPs than the dense products.
    """
    dtype = q.dtype
    motion = _motion(model, params, q, qd)
    m = params.link_mass
    total_mass = params.base_mass + jnp.sum(m)
    E = motion.euler_to_world
    L, Z = _chain_columns(motion)
    lever, link_inertia = motion.lever, motion.world_inertia[1:]

    h = m @ lever  # (3,) = m_L (p_c - p)
    lever_sq = jnp.einsum("i,ik,il->kl", m, lever, lever)
    W = jnp.sum(motion.world_inertia, axis=0) + jnp.trace(lever_sq) * jnp.eye(3, dtype=dtype) - lever_sq
    K = jnp.einsum("i,ijk->kj", m, cross(lever[:, None, :], L)) + jnp.einsum("ikl,ijl->kj", link_inertia, Z)
    M_p_theta = jnp.einsum("i,ijk->kj", m, L)
    M_theta = jnp.einsum("i,ijk,ilk->jl", m, L, L) + jnp.einsum("ijk,ikl,iml->jm", Z, link_inertia, Z)
    M_tr = jnp.concatenate([-skew(h) @ E, M_p_theta], axis=1)
    M_rr = jnp.block([[E.T @ W @ E, E.T @ K], [K.T @ E, M_theta]])
    M_tt = total_mass * jnp.eye(3, dtype=dtype)
    M = jnp.block([[M_tt, M_tr], [M_tr.T, M_rr]])

    torque = _body_torques(motion)
    coriolis = _generalised(motion, L, Z, m[:, None] * motion.link_bias, torque, jnp.zeros(3, dtype))
    up = jnp.array([0.0, 0.0, model.gravity], dtype)
    gravity = _generalised(motion, L, Z, m[:, None] * up, jnp.zeros_like(torque), params.base_mass * up)
    com = q[:3] + h / total_mass
    return DynamicsTerms(M, coriolis, gravity, total_mass, com, M_tr, M_rr)


def _chain_columns(motion: _Motion):
    """L[i, j] = z_j x (c_i - o_j) and Z[i, j] = z_j where joint j moves link i (j <= i), else 0."""
    n = motion.joint_axis.shape[0]
    chain = jnp.tril(jnp.ones((n, n), motion.lever.dtype))[:, :, None]
    axis = motion.joint_axis[None, :, :]
    return cross(axis, motion.joint_lever) * chain, axis * chain


def _generalised(motion: _Motion, L, Z, link_force, torque, base_force):
    """sum_i J_v,i^T F_i + J_w,i^T tau_i (+ the base's J_v,0^T F_0) in q coordinates.

    link_force (n, 3) at the link CoMs, torque (n + 1, 3) base first, base_force (3,).
    """
    moment = jnp.sum(cross(motion.lever, link_force), axis=0) + jnp.sum(torque, axis=0)
    joints = jnp.einsum("ijk,ik->j", L, link_force) + jnp.einsum("ijk,ik->j", Z, torque[1:])
    return jnp.concatenate([base_force + jnp.sum(link_force, axis=0), motion.euler_to_world.T @ moment, joints])


def _body_torques(motion: _Motion):
    """I_i alpha_i + w_i x I_i w_i for every body (world frame), (n + 1, 3)."""
    I_w, omega = motion.world_inertia, motion.angular_velocity
    spin = jnp.einsum("ikl,il->ik", I_w, omega)
    return jnp.einsum("ikl,il->ik", I_w, motion.angular_bias) + cross(omega, spin)


def inverse_dynamics(model, params, q, qd, qdd):
    """M(q) qdd + C(q, qd) qd + G(q) of eq. (1), (6 + n,), by recursive Newton-Euler.

    One outward pass for the body accelerations (:func:`_motion` with qdd), the Newton-Euler
    forces m_i (a_i + g b3) and torques I_i alpha_i + w_i x I_i w_i, projected on q with the
    Jacobians' block structure. No M is formed: O(n^2) work (O(n) bodies times the chain's
    columns) against the assembly and solve of forward dynamics. It also gives the
    plant's reverse-mode derivative (:func:`plant_accelerations`).
    """
    motion = _motion(model, params, q, qd, qdd)
    L, Z = _chain_columns(motion)
    up = jnp.array([0.0, 0.0, model.gravity], q.dtype)
    link_force = params.link_mass[:, None] * (motion.link_bias + up)
    base_force = params.base_mass * (qdd[:3] + up)
    return _generalised(motion, L, Z, link_force, _body_torques(motion), base_force)


def mass_matrix_from_jacobians(jac: Jacobians):
    """M = sum_i m_i J_v,i^T J_v,i + J_w,i^T I_i J_w,i, the dense formula (an independent check)."""
    translational = jnp.einsum("b,bki,bkj->ij", jac.mass, jac.linear, jac.linear)
    rotational = jnp.einsum("bki,bkl,blj->ij", jac.angular, jac.world_inertia, jac.angular)
    return translational + rotational


def mass_matrix(model, params, q):
    """M(q) of eq. (1), (6 + n, 6 + n), symmetric positive definite."""
    return dynamics_terms(model, params, q, jnp.zeros_like(q)).mass_matrix


@partial(jax.jit, static_argnums=0)
def zero_pose_mass_diagonal(model, params):
    """diag M(q = 0), (6 + n,): one compiled program per model, shared by the model file's
    joint-inertia check and the gains rule (``rise_jax.controllers.gains.channel_inertia``)."""
    return jnp.diag(mass_matrix(model, params, jnp.zeros(model.n_dof, jnp.asarray(params.base_mass).dtype)))


def gravity_vector(model, params, q):
    """G(q) = dV/dq with V = g sum_i m_i z_ci, (6 + n,)."""
    return dynamics_terms(model, params, q, jnp.zeros_like(q)).gravity


def coriolis_term(model, params, q, qd):
    """C(q, qd) qd of eq. (1), (6 + n,)."""
    return dynamics_terms(model, params, q, qd).coriolis


def coriolis_term_lagrangian(model, params, q, qd):
    """C qd = d/dt(M) qd - d/dq(1/2 qd^T M qd) by autodiff of the dense M: an independent check."""
    dense_m = lambda x: mass_matrix_from_jacobians(body_jacobians(model, params, x))  # noqa: E731
    _, mdot_qd = jax.jvp(lambda x: dense_m(x) @ qd, (q,), (qd,))
    dkinetic_dq = jax.grad(lambda x: 0.5 * qd @ dense_m(x) @ qd)(q)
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
    """B(q) u + Delta, the right-hand side of eq. (1), (6 + n,).

    Block by block, [R b3 T; Q^T tau_phi; tau_theta], rather than the dense (6 + n) x (4 + n)
    product with :func:`input_matrix` (which the tests check it against).
    """
    thrust_dir = euler_zyx_matrix(q[3:6])[:, 2]
    force = jnp.concatenate([thrust_dir * u[0], euler_rate_matrix(q[3:6]).T @ u[1:4], u[4:]])
    return force if delta is None else force + delta


def forward_dynamics(model, params, q, qd, u, delta=None):
    """qdd from eq. (1): solve M qdd = B u + Delta - C qd - G.

    M[:3, :3] = m_L I_3, so the translation is eliminated exactly (the Schur complement is
    Proposition 1's M_r~): only the (3 + n) x (3 + n) SPD block is factorised.
    """
    return _forward_dynamics_and_mass(model, params, q, qd, u, delta)[0]


def _forward_dynamics_and_mass(model, params, q, qd, u, delta):
    """(qdd, (m_L, M_tr, M_r~)): the accelerations and the blocks that solve with M again."""
    terms = dynamics_terms(model, params, q, qd)
    rhs = generalized_force(model, q, u, delta) - terms.coriolis - terms.gravity
    blocks = (terms.total_mass, terms.M_tr, terms.M_r)
    return _solve_mass(*blocks, rhs), blocks


def _solve_mass(total_mass, M_tr, M_r, rhs):
    """M^{-1} rhs for M = [[m_L I, M_tr], [M_tr^T, M_rr]], M_r = M_rr - M_tr^T M_tr / m_L."""
    f_t, f_r = rhs[:3], rhs[3:]
    # Unrolled Cholesky (M_r~ is SPD): under vmap on CPU a LAPACK solve per instance costs
    # ~3x more than the scalar elimination (experiments/profile_step.py). Its custom
    # derivative reuses the factor.
    r_dd = ur.spd_solve(M_r, f_r - M_tr.T @ f_t / total_mass)
    return jnp.concatenate([(f_t - M_tr @ r_dd) / total_mass, r_dd])


@partial(jax.custom_vjp, nondiff_argnums=(0,))
def plant_accelerations(model, params, q, qd, u, delta):
    """:func:`forward_dynamics` (delta required) with a reverse-mode rule of its own.

    Differentiating the implicit equation r(x, qdd) = B u + Delta - ID(q, qd, qdd) = 0
    gives dqdd = M^{-1} (dr at fixed qdd), so the VJP of a cotangent g is the VJP of r
    (:func:`inverse_dynamics`, no M) at mu = M^{-1} g. The residuals are the inputs, qdd
    and M's blocks (m_L, M_tr, M_r~); autodiff of the forward computation would instead store and
    transpose every intermediate of the mass-matrix assembly and the factorisation. The
    rollout integrates the plant with this; forward-mode (jvp / jacfwd) does not apply to
    a custom VJP, so the public :func:`forward_dynamics` stays plain.
    """
    return forward_dynamics(model, params, q, qd, u, delta)


def _plant_fwd(model, params, q, qd, u, delta):
    qdd, blocks = _forward_dynamics_and_mass(model, params, q, qd, u, delta)
    return qdd, (params, q, qd, u, delta, qdd, blocks)


def _plant_bwd(model, residuals, g):
    params, q, qd, u, delta, qdd, blocks = residuals
    mu = _solve_mass(*blocks, g)  # M is symmetric: M^{-T} g = M^{-1} g

    def residual(params, q, qd, u, delta):
        return generalized_force(model, q, u, delta) - inverse_dynamics(model, params, q, qd, qdd)

    return jax.vjp(residual, params, q, qd, u, delta)[1](mu)


plant_accelerations.defvjp(_plant_fwd, _plant_bwd)


def energy(model, params, q, qd):
    """Kinetic plus potential energy, J (used to check integration and the EoM)."""
    jac = body_jacobians(model, params, q)
    kinetic = 0.5 * qd @ mass_matrix_from_jacobians(jac) @ qd
    return kinetic + model.gravity * jnp.sum(jac.mass * jac.com[:, 2])
