"""Adaptive sliding mode control (ASMC), our reconstruction of the paper's baseline [20].

The cited paper is not in our sources; this is the documented reconstruction (README,
"Comparison controllers"), on the same q_u / q_f channels as RISE:
    e = q - q_d,  s = e' + Lambda e,  q_r' = q_d' - Lambda e,  q_r'' = q_d'' - Lambda e'
    force = M_hat q_r'' + C_hat + Delta_hat - A s - K sgn(s),   Delta_hat' = -Gamma s
and the input is B_hat^{-1} force. The adaptation integrates the sliding variable, so it
cancels a constant or slowly varying disturbance only -- the paper's point against it.
For q_u the same law gives the virtual input, mapped to roll/pitch through eq. (9).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from rise_jax.controllers.cascade import ChannelLaw, ControlSettings, LawOutput, make_cascade
from rise_jax.controllers.spec import Gain, GainSpec

GAIN_SPEC = GainSpec(
    controller="asmc",
    default_file="asmc.json",
    gains=(
        Gain("Lambda_u", "u", "lambda", doc="x-y sliding surface slope Lambda of s = e' + Lambda e"),
        Gain("A_u", "u", "a", input_level=True, doc="x-y linear reaching gain A"),
        Gain("K_u", "u", "k", input_level=True, doc="x-y switching gain K of K sgn(s)"),
        Gain("Gamma_u", "u", "gamma", input_level=True, doc="x-y adaptation rate Gamma of Delta_hat' = -Gamma s"),
        Gain("Lambda_f", "f", "lambda", doc="q_f sliding surface slope Lambda of s = e' + Lambda e"),
        Gain("A_f", "f", "a", input_level=True, doc="q_f linear reaching gain A"),
        Gain("K_f", "f", "k", input_level=True, doc="q_f switching gain K of K sgn(s)"),
        Gain("Gamma_f", "f", "gamma", input_level=True, doc="q_f adaptation rate Gamma of Delta_hat' = -Gamma s"),
    ),
)


class AsmcState(NamedTuple):
    disturbance_estimate: jnp.ndarray  # (k,) Delta_hat, generalised force of the channel


def _asmc_law(sub: str) -> ChannelLaw:
    names = GAIN_SPEC.law_names(sub)
    lam, a, k, gamma = names["lambda"], names["a"], names["k"], names["gamma"]

    def sliding(gains, ch):
        return -(ch.e1_dot + gains[lam] * ch.e1)  # s = e' + Lambda e with e = q - q_d

    def init(gains, ch):
        return AsmcState(disturbance_estimate=jnp.zeros_like(ch.q))

    def output(gains, state, ch, sign):
        s = sliding(gains, ch)
        accel = ch.qdd_d + gains[lam] * ch.e1_dot  # q_r''
        force = state.disturbance_estimate - gains[a] * s - gains[k] * sign(s)
        return LawOutput(accel=accel, force_extra=force, input_extra=jnp.zeros_like(accel))

    def update(gains, state, ch, applied, sign, dt):
        s = sliding(gains, ch)
        return AsmcState(state.disturbance_estimate - dt * gains[gamma] * s)

    return ChannelLaw(init=init, output=output, update=update)


def asmc_controller(model, settings: ControlSettings = ControlSettings()):
    # K sgn(s) makes the virtual input jump every control period, and eq. (9) passes the jump
    # to roll/pitch_d: the attitude channels track the command filter's output instead.
    return make_cascade(
        GAIN_SPEC.controller, model, settings, _asmc_law("u"), _asmc_law("f"), attitude_reference="filtered"
    )
