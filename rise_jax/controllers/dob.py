"""Disturbance-observer-based control (DOB), our reconstruction of the paper's baseline [14].

The cited paper is not in our sources; this is the documented reconstruction (README,
"Comparison controllers"): nominal PD + feedforward on the CoM-decoupled channels,
    force = M_hat (q_d'' + K_d e1' + K_p e1) + C_hat - d_hat,
plus a per-channel Q-filter disturbance observer, Q(s) = 1 / (eps^2 s^2 + 2 eps s + 1):
with the channel model M_hat q'' + C_hat = tau + d,
    d_hat = M_hat Q[q''] + Q[C_hat - tau_applied],  clipped to +-limit,
where Q[q''] = s^2 Q[q] is read off the filter state of Q[q] (a proper filter), and
tau_applied is the force the computed input actually produces (for q_u: B_u T).
Both filters are advanced by semi-implicit Euler once per control period.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from rise_jax.controllers.cascade import ChannelLaw, ControlSettings, LawOutput, make_cascade
from rise_jax.controllers.spec import Gain, GainSpec

GAIN_SPEC = GainSpec(
    controller="dob",
    default_file="dob.json",
    gains=(
        Gain("K_up", "u", "kp", doc="x-y position gain K_p of the PD law"),
        Gain("K_ud", "u", "kd", doc="x-y velocity gain K_d of the PD law"),
        Gain("eps_u", "u", "eps", doc="x-y Q-filter time constant eps (s)"),
        Gain("limit_u", "u", "limit", input_level=True, doc="x-y clip of the disturbance estimate d_hat"),
        Gain("K_fp", "f", "kp", doc="q_f position gain K_p of the PD law"),
        Gain("K_fd", "f", "kd", doc="q_f velocity gain K_d of the PD law"),
        Gain("eps_f", "f", "eps", doc="q_f Q-filter time constant eps (s)"),
        Gain("limit_f", "f", "limit", input_level=True, doc="q_f clip of the disturbance estimate d_hat"),
    ),
)


class DobState(NamedTuple):
    q_filtered: jnp.ndarray  # (k,) Q[q]
    q_filtered_rate: jnp.ndarray  # (k,) s Q[q]
    w_filtered: jnp.ndarray  # (k,) Q[C_hat - tau_applied]
    w_filtered_rate: jnp.ndarray  # (k,)


def _dob_law(sub: str) -> ChannelLaw:
    names = GAIN_SPEC.law_names(sub)
    kp, kd, eps, limit = names["kp"], names["kd"], names["eps"], names["limit"]

    def estimate(gains, state, ch):
        e = gains[eps]
        accel_filtered = (ch.q - state.q_filtered - 2.0 * e * state.q_filtered_rate) / e**2  # s^2 Q[q]
        raw = ch.mass @ accel_filtered + state.w_filtered
        return jnp.clip(raw, -gains[limit], gains[limit])

    def init(gains, ch):
        # Filters at the steady state of a constant-velocity motion: Q[q''] = 0, d_hat = 0.
        e = gains[eps]
        return DobState(ch.q - 2.0 * e * ch.qd, ch.qd, jnp.zeros_like(ch.q), jnp.zeros_like(ch.q))

    def output(gains, state, ch, sign):
        accel = ch.qdd_d + gains[kd] * ch.e1_dot + gains[kp] * ch.e1
        return LawOutput(accel=accel, force_extra=-estimate(gains, state, ch), input_extra=jnp.zeros_like(accel))

    def update(gains, state, ch, applied, sign, dt):
        e = gains[eps]

        def advance(x, x_rate, signal):
            x_rate = x_rate + dt * (signal - x - 2.0 * e * x_rate) / e**2
            return x + dt * x_rate, x_rate

        q_f, q_fr = advance(state.q_filtered, state.q_filtered_rate, ch.q)
        w_f, w_fr = advance(state.w_filtered, state.w_filtered_rate, ch.bias - applied)
        return DobState(q_f, q_fr, w_f, w_fr)

    return ChannelLaw(init=init, output=output, update=update)


def dob_controller(model, settings: ControlSettings = ControlSettings()):
    return make_cascade(GAIN_SPEC.controller, model, settings, _dob_law("u"), _dob_law("f"))
