"""The paper's controller: nominal law eq. (10) plus RISE feedback eq. (12), both subsystems.

For either subsystem (the virtual system (15)):
    e1 = q_d - q,  e2 = e1' + Lambda1 e1
    u_n = f_hat + m_hat (q_d'' + K_d e1' + K_p e1)                              (10)
    u_r = (K + rho I)(e2(t) - e2(0)) + int_0^t (K + rho I) Lambda2 e2 + Lambda3 sgn(e2)   (12)
    u = u_n + u_r
With m_hat = B_hat^{-1} M_hat and f_hat = B_hat^{-1} C_hat (eq. (8), f_hat_u = 0), u_n is the
cascade's inverse dynamics of a = q_d'' + K_d e1' + K_p e1, and u_r is added to the input.
The integral is a controller state, advanced by forward Euler once per control period.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from rise_jax.controllers.cascade import Channel, ChannelLaw, ControlSettings, LawOutput, make_cascade
from rise_jax.controllers.spec import Gain, GainSpec

GAIN_SPEC = GainSpec(
    controller="rise",
    default_file="rise_table1.json",  # Table I
    gains=(
        Gain("K_up", "u", "kp", doc="x-y position gain K_p of the nominal law, eq. (10)"),
        Gain("K_ud", "u", "kd", doc="x-y velocity gain K_d of eq. (10)"),
        Gain("K_u", "u", "k", input_level=True, doc="x-y RISE feedback gain K of eq. (12)"),
        Gain("rho_u", "u", "rho", scalar=True, doc="x-y scalar robust gain rho of eq. (12), added to K"),
        Gain("Lambda_u1", "u", "lambda1", doc="x-y error filter Lambda_1 of e2 = e1' + Lambda_1 e1"),
        Gain("Lambda_u2", "u", "lambda2", theorem2=True, doc="x-y integral gain Lambda_2 of eq. (12)"),
        Gain("Lambda_u3", "u", "lambda3", input_level=True, doc="x-y sign gain Lambda_3 of eq. (12)"),
        Gain("K_fp", "f", "kp", doc="q_f position gain K_p of the nominal law, eq. (10)"),
        Gain("K_fd", "f", "kd", doc="q_f velocity gain K_d of eq. (10)"),
        Gain("K_f", "f", "k", input_level=True, doc="q_f RISE feedback gain K of eq. (12)"),
        Gain("rho_f", "f", "rho", scalar=True, doc="q_f scalar robust gain rho of eq. (12), added to K"),
        Gain("Lambda_f1", "f", "lambda1", doc="q_f error filter Lambda_1 of e2 = e1' + Lambda_1 e1"),
        Gain("Lambda_f2", "f", "lambda2", theorem2=True, doc="q_f integral gain Lambda_2 of eq. (12)"),
        Gain("Lambda_f3", "f", "lambda3", input_level=True, doc="q_f sign gain Lambda_3 of eq. (12)"),
    ),
)


class RiseState(NamedTuple):
    e2_initial: jnp.ndarray  # (k,) e2(0), kept for the (e2(t) - e2(0)) term of eq. (12)
    integral: jnp.ndarray  # (k,) int_0^t (K + rho) Lambda2 e2 + Lambda3 sgn(e2)


def _rise_law(sub: str) -> ChannelLaw:
    """Eq. (10)+(12) for subsystem sub in {"u", "f"}, reading that subsystem's gains of GAIN_SPEC."""
    names = GAIN_SPEC.law_names(sub)
    kp, kd, k, rho = names["kp"], names["kd"], names["k"], names["rho"]
    l1, l2, l3 = names["lambda1"], names["lambda2"], names["lambda3"]

    def e2(gains, ch: Channel):
        return ch.e1_dot + gains[l1] * ch.e1

    def init(gains, ch):
        return RiseState(e2_initial=e2(gains, ch), integral=jnp.zeros_like(ch.q))

    def output(gains, state, ch, sign):
        accel = ch.qdd_d + gains[kd] * ch.e1_dot + gains[kp] * ch.e1
        robust = (gains[k] + gains[rho]) * (e2(gains, ch) - state.e2_initial) + state.integral
        return LawOutput(accel=accel, force_extra=jnp.zeros_like(accel), input_extra=robust)

    def update(gains, state, ch, applied, sign, dt):
        err = e2(gains, ch)
        rate = (gains[k] + gains[rho]) * gains[l2] * err + gains[l3] * sign(err)
        return state._replace(integral=state.integral + dt * rate)

    return ChannelLaw(init=init, output=output, update=update)


def rise_controller(model, settings: ControlSettings = ControlSettings()):
    """The RISE controller of section III (eq. (9)-(12))."""
    return make_cascade(GAIN_SPEC.controller, model, settings, _rise_law("u"), _rise_law("f"))
