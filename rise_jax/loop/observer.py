"""What the controller sees: the sensor and the estimator composed, one init/step pair.

``step(params, state, q, qd, k, key) -> (q_hat, qd_hat, state)`` maps the true state at
control step ``k`` to the state the controller is given. Three cases, chosen before tracing:

* perfect sensing (the ``ideal`` profile): the true state itself;
* white noise on every generalised coordinate (``SimSettings.noise_q`` / ``noise_qd``):
  q + sigma_q N(0, I), qd + sigma_qd N(0, I) from ``fold_in(key, k)``, a quick stress test
  that mixes metres and radians under one sigma;
* a realism profile's sensors (:mod:`rise_jax.loop.sensors`: per-channel noise, rates,
  latency, quantization) followed by its estimator (:mod:`rise_jax.loop.estimators`).

**Filtering the CoM, not the base.** A Kalman estimator's position axes filter the
system CoM c = p + o(r), not the base position p that motion capture measures: the
observer turns each measured base position into a CoM measurement with the NOMINAL
model's offset o(r) = p_c - p at the measured attitude and joints (the plant's own
kinematics, :func:`rise_jax.physics.kinematics.system_com`), and turns the estimate back,
p_hat = c_hat - o(r_hat), p_hat' = c_hat' - (do/dr) r_hat'. The CoM moves only under thrust,
gravity and the disturbance (eq. (3a)), so a constant-velocity model fits it; the base
also carries the fast reaction to every attitude and arm motion, which a constant-velocity
filter of p turns into a lagged velocity error that the controller's CoM estimate feeds
back. (Measured on the paper's arm with Table I, noise-free motion capture 5 periods
late: filtering p diverges at 25 Hz within 0.33 s; filtering c flies.)
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from rise_jax.loop.estimators import make_estimator
from rise_jax.loop.sensors import make_sensor
from rise_jax.physics.kinematics import system_com


class Observer(NamedTuple):
    init: Callable  # (realism_params, nominal, q0, qd0) -> state
    step: Callable  # (realism_params, nominal, state, q, qd, k, key) -> (q_hat, qd_hat, state)
    needs_key: bool  # the step draws noise: the rollout must be given a key


def make_observer(model, realism, period: float, noise_q: float = 0.0, noise_qd: float = 0.0) -> Observer:
    if realism.sensor is None:
        if noise_q > 0 or noise_qd > 0:
            return _white_noise(noise_q, noise_qd)
        return Observer(lambda params, nominal, q, qd: (),
                        lambda params, nominal, state, q, qd, k, key: (q, qd, state), False)  # fmt: skip
    if noise_q > 0 or noise_qd > 0:
        raise ValueError(
            f"realism profile {realism.name!r} has its own sensors; drop the generalised-coordinate noise "
            "(noise_q, noise_qd) or use the ideal profile"
        )
    sensor = make_sensor(model, realism.sensor, period)
    estimator = make_estimator(model, realism.estimator, realism.sensor, period)
    about_com = realism.estimator.kind == "kalman" and "position" in realism.sensor.channels

    def offset(nominal, r):
        """o(r) = p_c - p of the nominal model, (3,)."""
        return system_com(model, nominal, jnp.concatenate([jnp.zeros(3, r.dtype), r]))

    def shift(nominal, q, qd, sign):
        """(q, qd) with the position and its rate moved by sign x (o(r), o'(r) r')."""
        o, o_dot = jax.jvp(lambda x: offset(nominal, x), (q[3:],), (qd[3:],))
        return q.at[:3].add(sign * o), qd.at[:3].add(sign * o_dot)

    def init(params, nominal, q, qd):
        q_e, qd_e = shift(nominal, q, qd, 1.0) if about_com else (q, qd)
        return sensor.init(params.sensor, q, qd), estimator.init(params.estimator, params.sensor, q_e, qd_e)

    def step(params, nominal, state, q, qd, k, key):
        sensor_state, estimator_state = state
        measurement, sensor_state = sensor.step(params.sensor, sensor_state, q, qd, k, sensor_key(key))
        if about_com:
            r = jnp.concatenate([measurement.attitude, measurement.joint])
            measurement = measurement._replace(position=measurement.position + offset(nominal, r))
        q_hat, qd_hat, estimator_state = estimator.step(params.estimator, params.sensor, estimator_state, measurement)
        if about_com:
            q_hat, qd_hat = shift(nominal, q_hat, qd_hat, -1.0)
        return q_hat, qd_hat, (sensor_state, estimator_state)

    return Observer(init, step, True)


def sensor_key(key):
    """The sensors' stream of a rollout's key (another stream draws the profile's numbers,
    :func:`rise_jax.loop.realism.realism_for_key`)."""
    return jax.random.fold_in(key, SENSOR_STREAM)


SENSOR_STREAM, REALISM_STREAM = 0, 1


def _white_noise(noise_q: float, noise_qd: float) -> Observer:
    def step(params, nominal, state, q, qd, k, key):
        kq, kqd = jax.random.split(jax.random.fold_in(key, k))
        return (
            q + noise_q * jax.random.normal(kq, q.shape, q.dtype),
            qd + noise_qd * jax.random.normal(kqd, qd.shape, qd.dtype),
            state,
        )

    return Observer(lambda params, nominal, q, qd: (), step, True)
