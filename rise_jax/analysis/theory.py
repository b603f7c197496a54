"""Numerical check of the seed's gain conditions: Lemma 2 and Theorem 2 (section IV-B).

For each subsystem s in {u, f} the analysis works on the virtual system (15),
m q'' + f = u, with u = u_n + u_r, u_n = f_hat + m_hat (q_d'' + K_d e1' + K_p e1). Writing
e3 = e2' + Lambda2 e2 and using (15a),

    m e3 = (m - m_hat) q_d'' + (f - f_hat) - m_hat (K_d e1' + K_p e1) - u_r + m (Lambda1 e1' + Lambda2 e2),

and (16) is the time derivative of this, u_r' = (K + rho) e3 + Lambda3 sgn(e2). Every
term that does not vanish at e = 0 comes from d/dt[(m - m_hat) q_d'' + (f - f_hat)], so

    N_d = d/dt G(t),   G = (m_d - m_hat_d) q_d'' + (f_d - f_hat_d)
        = (m_d' - m_hat_d') q_d'' + (f_d' - f_hat_d') + (m_d - m_hat_d) q_d'''.

The printed definition ends in (m_d - m_hat_d) q_d''; the derivation gives the THIRD
derivative q_d''' (the product rule on (m - m_hat) q_d''), which is what we use. We never
expand the product rule by hand: G(t) is a differentiable function of t and
N_d = dG/dt, N_d' = d^2 G/dt^2 are nested ``jax.jvp`` along t (no finite differences).

**Desired state.** "*_d" is the system at zero tracking error of the controller:

* q_u,d = [x_d; y_d], the reference CoM x-y; q_f,d = [z_d; roll_d; pitch_d; yaw_d; theta_d].
* roll_d, pitch_d: eq. (9) at zero error. Then e1 = e1' = 0 and the RISE term is the
  part that compensates the model error, which the analysis puts in N_d, not in u; so
  u_u = u_u,n = m_hat_L q_u,d'' (f_hat_u = 0) and T_bar is the first entry of
  u_f,n = B_hat_f^{-1}(C_hat_f + M_hat_f q_f,d''): the first row of B_hat_f^{-1} is [1, 0],
  so T_bar = m_hat_L (z_d'' + g), independent of the attitude (no circularity).
* The CoM the controller tracks is its NOMINAL estimate p_hat_c(q) (cascade.py, step 1);
  the full desired q = [p; phi; theta] puts that estimate on the reference:
  p = p_c,d - c_hat(r_d), with c_hat(r) = p_hat_c([0; r]) (the CoM offset from the base
  is independent of p). q_d' is the jvp of q_d(t).

**What f_d contains.** f_u,d = -Delta_u^eff, f_f,d = B_f,d^{-1}(C_f,d - Delta_f^eff), with the
true B_f, C_f, m_L evaluated at the desired state, and the effective disturbance

    Delta_t^eff = Delta_t - m_L d'',   d(t) = p_c(q_d(t)) - p_hat_c(q_d(t)),

i.e. the generalised disturbance of the scenario (split by Proposition 1 with the TRUE S,
:func:`split_disturbance`) plus the CoM-estimate error the paper mentions under (4):
with true CoM p_c = p_hat_c + d(r), m_L p_c'' = m_L p_hat_c'' + m_L d'', so in the
tracked coordinates the x, y and z rows see -m_L d'' as an extra force. d = 0 when all
masses scale together (the paper's x1.3), not for independent per-body draws. The
attitude-error term T_bar Psi (Phi_d - Phi) of f_u vanishes at the desired state.
f_hat_u = 0, f_hat_f = B_hat_f^{-1} C_hat_f, m_hat_u = m_hat_L I_2, m_hat_f = B_hat_f^{-1} M_hat_f.

**Conditions** (per channel i of each subsystem):

* Lemma 2: Lambda_3,i > ||N_d,i||_inf + ||N_d,i'||_inf / Lambda_2,i; the sup is over the
  time grid for each draw, and the required bound is the largest over draws (every
  plant of the set must satisfy it). We also report the sups over time and draws.
* Theorem 2: 2 Lambda_2,i > 1; Theorem 1 / 2: every gain positive.

These are the conditions of the VIRTUAL system (15); for the u subsystem the theory
treats u_u as if it were applied directly, while the plant applies T_bar Psi Phi through
the attitude loop (see README "Theory check").
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.controllers.cascade import attitude_from_virtual_input
from rise_jax.controllers.gains import channel_names, theorem2_holds
from rise_jax.physics.decoupled import decoupled_form, split_disturbance
from rise_jax.physics.kinematics import system_com
from rise_jax.scenarios.references import Sinusoids


def _ddt(fun, t):
    """d fun / dt at t (forward mode)."""
    return jax.jvp(fun, (t,), (jnp.ones_like(t),))[1]


class DesiredState(NamedTuple):
    """The desired state at one time (n joints)."""

    q: jnp.ndarray  # (6 + n,) full configuration [p; phi; theta], p the base position
    q_u: jnp.ndarray  # (2,) m, desired CoM x, y
    q_f: jnp.ndarray  # (4 + n,) [z_d m; roll_d, pitch_d, yaw_d rad; theta_d rad]


def desired_state(model, nominal, reference: Sinusoids, t) -> DesiredState:
    """Desired q at time t: reference CoM/yaw/joints, roll/pitch of eq. (9) at zero error.

    u_u = m_hat_L [x_d''; y_d''] and T_bar = m_hat_L (z_d'' + g) (module docstring); the base
    position puts the controller's nominal CoM estimate on p_c,d.
    """
    ref, _, acc = reference.derivatives(t, order=2)
    mass = nominal.base_mass + jnp.sum(nominal.link_mass)
    thrust_bar = mass * (acc[2] + model.gravity)
    attitude = attitude_from_virtual_input(mass * acc[:2], thrust_bar, ref[3])
    r = jnp.concatenate([attitude, ref[3:]])  # [roll, pitch, yaw, theta]
    offset = system_com(model, nominal, jnp.concatenate([jnp.zeros(3, r.dtype), r]))
    q = jnp.concatenate([ref[:3] - offset, r])
    return DesiredState(q=q, q_u=ref[:2], q_f=jnp.concatenate([ref[2:3], r]))


def mismatch(model, nominal, true, reference: Sinusoids, disturbance: Sinusoids, t):
    """G(t) = (m_d - m_hat_d) q_d'' + (f_d - f_hat_d) for [u; f], shape (6 + n,); N_d = G'.

    Args:
        nominal: the controller's parameters (PhysicalParams). true: the plant's.
        reference: 4 + n channels (x, y, z, yaw, joints). disturbance: 6 + n channels in q
            coordinates (the draw's). t: scalar time, s.
    """
    state = lambda s: desired_state(model, nominal, reference, s)  # noqa: E731
    q_fun = lambda s: state(s).q  # noqa: E731
    channels = lambda s: jnp.concatenate([state(s).q_u, state(s).q_f])  # noqa: E731
    q, qd = jax.jvp(q_fun, (t,), (jnp.ones_like(t),))
    qdd = _ddt(lambda x: _ddt(channels, x), t)  # [q_u,d''; q_f,d'']
    qdd_u, qdd_f = qdd[:2], qdd[2:]

    # CoM-estimate error d(t) = p_c(q_d) - p_hat_c(q_d) and its second time derivative.
    com_error = lambda s: system_com(model, true, q_fun(s)) - system_com(model, nominal, q_fun(s))  # noqa: E731
    com_error_acc = _ddt(lambda s: _ddt(com_error, s), t)

    tru = decoupled_form(model, true, q, qd)
    nom = decoupled_form(model, nominal, q, qd)
    delta_t, delta_r = split_disturbance(tru.S, disturbance(t))
    delta_t = delta_t - tru.total_mass * com_error_acc

    # u subsystem: m_u = m_L I_2, f_u,d = -Delta_u, f_hat_u = 0.
    g_u = (tru.total_mass - nom.total_mass) * qdd_u - delta_t[:2]
    # f subsystem: m_f = B_f^{-1} M_f, f_f,d = B_f^{-1}(C_f - Delta_f).
    delta_f = jnp.concatenate([delta_t[2:], delta_r])
    true_side = jnp.linalg.solve(tru.B_f, tru.M_f @ qdd_f + tru.C_f - delta_f)
    nominal_side = jnp.linalg.solve(nom.B_f, nom.M_f @ qdd_f + nom.C_f)
    return jnp.concatenate([g_u, true_side - nominal_side])


def nd_along(model, nominal, true, reference, disturbance, times):
    """(N_d, N_d') at ``times`` ((T,) s), each (T, 6 + n), channels [x, y, z, roll, pitch, yaw, joints].

    N_d = dG/dt and N_d' = d^2G/dt^2 by nested forward-mode jvp of :func:`mismatch`.
    """

    def at(t):
        g = lambda s: mismatch(model, nominal, true, reference, disturbance, s)  # noqa: E731
        n_d = lambda s: _ddt(g, s)  # noqa: E731
        return jax.jvp(n_d, (t,), (jnp.ones_like(t),))

    return jax.vmap(at)(times)


_nd_along_jit = jax.jit(nd_along, static_argnums=0)


def nd_for_draws(model, nominal, reference: Sinusoids, draws, times, chunk: int = 128):
    """(N_d, N_d'), each (B, T, 6 + n), for stacked Draws (:func:`sample_draws`) at ``times`` (T,).

    One jitted :func:`nd_along` per model and chunk size (nominal, reference, draw and
    times are traced), so one compilation serves every scenario, uncertainty set, draw
    and grid length. Draws are evaluated one after another and times in chunks of
    ``chunk`` (the last one padded): that bounds memory, and one XLA:CPU program over
    ~1500 times at once stalled on a loaded machine.
    """
    times = np.asarray(times, dtype=np.asarray(nominal.base_mass).dtype)
    size = min(chunk, times.shape[0])
    pad = (-times.shape[0]) % size
    padded = np.concatenate([times, np.full(pad, times[-1], times.dtype)])
    batch = int(np.asarray(draws.params.base_mass).shape[0])
    n_d, n_d_dot = [], []
    for b in range(batch):
        pick = lambda tree: jax.tree_util.tree_map(lambda x: x[b], tree)  # noqa: E731
        params, disturbance = pick(draws.params), pick(draws.disturbance)
        parts = [
            _nd_along_jit(model, nominal, params, reference, disturbance, jnp.asarray(padded[i : i + size]))
            for i in range(0, padded.shape[0], size)
        ]
        n_d.append(np.concatenate([np.asarray(p[0]) for p in parts])[: times.shape[0]])
        n_d_dot.append(np.concatenate([np.asarray(p[1]) for p in parts])[: times.shape[0]])
    return np.stack(n_d), np.stack(n_d_dot)


class ChannelCheck(NamedTuple):
    """The conditions of one channel (all floats are plain Python numbers)."""

    subsystem: str  # "u" or "f"
    channel: str  # "x", "y", "z", "roll", ...
    lambda2: float
    lambda3: float
    sup_nd: float  # sup over time and draws of |N_d,i|
    sup_nd_dot: float  # sup over time and draws of |N_d,i'|
    required_lambda3: float  # max over draws of sup_t |N_d,i| + sup_t |N_d,i'| / Lambda_2,i
    worst_draw: int  # index (into the evaluated batch) of the draw giving required_lambda3
    margin: float  # lambda3 - required_lambda3 (> 0: Lemma 2 holds)
    lemma2: bool
    theorem2: bool  # 2 Lambda_2,i > 1
    positive: bool  # every gain of the channel (and rho of its subsystem) > 0

    @property
    def passed(self) -> bool:
        return self.lemma2 and self.theorem2 and self.positive


_CHANNEL_GAINS = ("K_{s}p", "K_{s}d", "K_{s}", "Lambda_{s}1", "Lambda_{s}2", "Lambda_{s}3")


def check_conditions(gains: dict, n_d, n_d_dot, n_joints: int) -> list[ChannelCheck]:
    """Lemma 2, Theorem 2 and positivity per channel from N_d, N_d' of shape (B, T, 6 + n)."""
    n_d, n_d_dot = np.abs(np.asarray(n_d)), np.abs(np.asarray(n_d_dot))
    sup_t, sup_t_dot = n_d.max(axis=1), n_d_dot.max(axis=1)  # (B, 6 + n)
    names = channel_names(n_joints)
    checks = []
    column = 0
    for sub in ("u", "f"):
        rho = float(np.asarray(gains[f"rho_{sub}"]))
        for i, channel in enumerate(names[sub]):
            g = {key.format(s=sub): float(np.asarray(gains[key.format(s=sub)])[i]) for key in _CHANNEL_GAINS}
            lam2, lam3 = g[f"Lambda_{sub}2"], g[f"Lambda_{sub}3"]
            per_draw = sup_t[:, column] + sup_t_dot[:, column] / lam2
            worst = int(np.argmax(per_draw))
            required = float(per_draw[worst])
            checks.append(
                ChannelCheck(
                    subsystem=sub,
                    channel=channel,
                    lambda2=lam2,
                    lambda3=lam3,
                    sup_nd=float(sup_t[:, column].max()),
                    sup_nd_dot=float(sup_t_dot[:, column].max()),
                    required_lambda3=required,
                    worst_draw=worst,
                    margin=lam3 - required,
                    lemma2=bool(lam3 > required),
                    theorem2=bool(theorem2_holds(lam2)),
                    positive=bool(all(v > 0 for v in g.values()) and rho > 0),
                )
            )
            column += 1
    return checks


def lemma2_bounds(model, nominal, reference, draws, times, lambda2) -> np.ndarray:
    """Required Lambda_3 per channel, (6 + n,): max over draws of sup|N_d| + sup|N_d'| / Lambda_2.

    ``lambda2`` is the concatenation [Lambda_u2; Lambda_f2]. N_d does not depend on the
    gains, so a tuner can compute N_d once and re-evaluate this bound for new Lambda_2.
    """
    n_d, n_d_dot = nd_for_draws(model, nominal, reference, draws, times)
    sup_t = np.abs(np.asarray(n_d)).max(axis=1)
    sup_t_dot = np.abs(np.asarray(n_d_dot)).max(axis=1)
    return (sup_t + sup_t_dot / np.asarray(lambda2)[None, :]).max(axis=0)


__all__ = [
    "ChannelCheck",
    "DesiredState",
    "check_conditions",
    "desired_state",
    "lemma2_bounds",
    "mismatch",
    "nd_along",
    "nd_for_draws",
]
