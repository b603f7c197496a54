"""CoM-decoupled form of the EoM: Proposition 1, eq. (2)-(5).

With S = -M_t^{-1} M_tr and eta = [p_c; r] (r = [phi; theta]), q_dot = S_tilde eta_dot and

  (3a)  m_L p_c'' + m_L g b3 = R b3 T + Delta_t
  (3b)  M_r~ r'' + C_r~ r' = [S^T R b3, Q~] u + Delta_r

and the split q_u = p_c[0:2], q_f = [p_c[2]; r] of eq. (4)-(5).

Two points where we follow the derivation rather than the printed text:

* Disturbance. Pre-multiplying (1) by S_tilde^T gives Delta_t = Delta[0:3] and
  Delta_r = S^T Delta[0:3] + Delta[3:]. The paper prints Delta_t = [I S] Delta and
  Delta_r = [0 I] Delta, which is S_tilde (not S_tilde^T) applied to Delta; for a
  generalised force in q coordinates only the S_tilde^T form equals (1) (tested).
* Input matrix of (5b). u_bar carries T_bar = (b3^T R b3) T, so for (5b) to equal (4b)
  the lower-left block of B_f is S^T R b3 / (b3^T R b3), not S^T R b3 (tested).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from rise_jax.physics.dynamics import dynamics_terms
from rise_jax.physics.kinematics import euler_rate_matrix, euler_rate_matrix_inverse, euler_zyx_matrix


class DecoupledForm(NamedTuple):
    """Quantities of eq. (3)-(5) at one state (n = number of joints, nr = 3 + n)."""

    total_mass: jnp.ndarray  # () kg, m_L
    com: jnp.ndarray  # (3,) m, p_c
    com_velocity: jnp.ndarray  # (3,) m/s, p_c'
    S: jnp.ndarray  # (3, nr), S = -M_t^{-1} M_tr
    M_r: jnp.ndarray  # (nr, nr), M_r~ = M_r - M_tr^T M_t^{-1} M_tr
    Cr_rdot: jnp.ndarray  # (nr,), C_r~ r'
    thrust_direction: jnp.ndarray  # (3,), R b3
    Q_tilde: jnp.ndarray  # (nr, nr), blkdiag(Q^T, I_n)
    M_f: jnp.ndarray  # (nr + 1, nr + 1), blkdiag(m_L, M_r~), eq. (4b)
    C_f: jnp.ndarray  # (nr + 1,), [m_L g; C_r~ r'], eq. (4b)
    B_f: jnp.ndarray  # (nr + 1, nr + 1), eq. (5b) input matrix acting on u_bar
    B_f_inverse: jnp.ndarray  # (nr + 1, nr + 1), B_f^{-1} in closed form
    B_u: jnp.ndarray  # (2,), [b1^T R b3; b2^T R b3], eq. (4a)


def decoupled_form(model, params, q, qd) -> DecoupledForm:
    """All eq. (3)-(5) quantities from one evaluation of :func:`dynamics_terms` (M blocks, C qd)."""
    n = model.n_joints
    dtype = q.dtype
    terms = dynamics_terms(model, params, q, qd)
    total_mass, M_tr = terms.total_mass, terms.M_tr
    # M_t = m_L I_3 (p is the base CoM), so S = -M_t^{-1} M_tr = -M_tr / m_L.
    S = -M_tr / total_mass
    M_r = terms.M_r
    bias = terms.coriolis
    # Lower block of S_tilde^T (M S_tilde' eta' + C q'): the S_tilde' part cancels exactly.
    Cr_rdot = S.T @ bias[:3] + bias[3:]

    rotation = euler_zyx_matrix(q[3:6])
    thrust_direction = rotation[:, 2]
    Q_tilde = _blkdiag(euler_rate_matrix(q[3:6]).T, jnp.eye(n, dtype=dtype))
    vertical = thrust_direction[2]  # b3^T R b3
    M_f = _blkdiag(total_mass[None, None], M_r)
    C_f = jnp.concatenate([(total_mass * model.gravity)[None], Cr_rdot])
    coupling = S.T @ thrust_direction / vertical
    B_f = _unit_lower_block(coupling, Q_tilde)
    # B_f = [[1, 0], [b, Q~]] => B_f^{-1} = [[1, 0], [-Q~^{-1} b, Q~^{-1}]], Q~^{-1} = blkdiag(Q^{-T}, I_n):
    # no elimination (the controller solves with B_f twice per step, and differentiates it).
    Q_tilde_inverse = _blkdiag(euler_rate_matrix_inverse(q[3:6]).T, jnp.eye(n, dtype=dtype))
    B_f_inverse = _unit_lower_block(-Q_tilde_inverse @ coupling, Q_tilde_inverse)
    com = terms.com
    com_velocity = qd[:3] - S @ qd[3:]
    return DecoupledForm(
        total_mass=total_mass,
        com=com,
        com_velocity=com_velocity,
        S=S,
        M_r=M_r,
        Cr_rdot=Cr_rdot,
        thrust_direction=thrust_direction,
        Q_tilde=Q_tilde,
        M_f=M_f,
        C_f=C_f,
        B_f=B_f,
        B_f_inverse=B_f_inverse,
        B_u=thrust_direction[:2],
    )


def split_disturbance(S, delta):
    """(Delta_t, Delta_r) of Proposition 1 from a generalised force Delta in q coordinates."""
    return delta[:3], S.T @ delta[:3] + delta[3:]


def decoupled_accelerations(model, params, q, qd, u, delta=None):
    """(p_c'', r'') from eq. (3a)-(3b); equals the q-form of eq. (1) (tested)."""
    form = decoupled_form(model, params, q, qd)
    if delta is None:
        delta = jnp.zeros(model.n_dof, q.dtype)
    delta_t, delta_r = split_disturbance(form.S, delta)
    gravity = jnp.array([0.0, 0.0, model.gravity], q.dtype)
    com_acc = (form.thrust_direction * u[0] + delta_t) / form.total_mass - gravity
    input_r = form.S.T @ form.thrust_direction * u[0] + form.Q_tilde @ u[1:]
    r_acc = jnp.linalg.solve(form.M_r, input_r + delta_r - form.Cr_rdot)
    return com_acc, r_acc


def _unit_lower_block(column, block):
    """[[1, 0], [column, block]]: the shape of B_f and of its inverse."""
    dtype = block.dtype
    top = jnp.concatenate([jnp.ones((1, 1), dtype), jnp.zeros((1, block.shape[1]), dtype)], axis=1)
    return jnp.concatenate([top, jnp.concatenate([column[:, None], block], axis=1)], axis=0)


def _blkdiag(a, b):
    top = jnp.concatenate([a, jnp.zeros((a.shape[0], b.shape[1]), a.dtype)], axis=1)
    bottom = jnp.concatenate([jnp.zeros((b.shape[0], a.shape[1]), a.dtype), b], axis=1)
    return jnp.concatenate([top, bottom], axis=0)
