"""What the controller sees: the sensor and the estimator composed, one init/step pair.

``step(params, state, q, qd, k, key) -> (q_hat, qd_hat, state)`` maps the true state at
control step ``k`` to the state the controller is given. Three cases, chosen before tracing:

* perfect sensing (the ``ideal`` profile): the true state itself;
* white noise on every generalised coordinate (``SimSettings.noise_q`` / ``noise_qd``):
  q + sigma_q N(0, I), qd + sigma_qd N(0, I) from ``fold_in(key, k)``, a quick stress test
  that mixes metres and radians under one sigma;
* a realism profile's sensors (:mod:`rise_jax.loop.sensors`: per-channel noise, rates,
  latency, quantization) followed by its estimator (:mod:`rise_jax.loop.estimators`).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from rise_jax.loop.estimators import make_estimator
from rise_jax.loop.sensors import make_sensor


class Observer(NamedTuple):
    init: Callable  # (realism_params, q0, qd0) -> state
    step: Callable  # (realism_params, state, q, qd, k, key) -> (q_hat, qd_hat, state)
    needs_key: bool  # the step draws noise: the rollout must be given a key


def make_observer(model, realism, period: float, noise_q: float = 0.0, noise_qd: float = 0.0) -> Observer:
    if realism.sensor is None:
        if noise_q > 0 or noise_qd > 0:
            return _white_noise(noise_q, noise_qd)
        return Observer(lambda params, q, qd: (), lambda params, state, q, qd, k, key: (q, qd, state), False)
    if noise_q > 0 or noise_qd > 0:
        raise ValueError(
            f"realism profile {realism.name!r} has its own sensors; drop the generalised-coordinate noise "
            "(noise_q, noise_qd) or use the ideal profile"
        )
    sensor = make_sensor(model, realism.sensor, period)
    estimator = make_estimator(model, realism.estimator, realism.sensor, period)

    def init(params, q, qd):
        return sensor.init(params.sensor, q, qd), estimator.init(params.estimator, params.sensor, q, qd)

    def step(params, state, q, qd, k, key):
        sensor_state, estimator_state = state
        measurement, sensor_state = sensor.step(params.sensor, sensor_state, q, qd, k, key)
        q_hat, qd_hat, estimator_state = estimator.step(params.estimator, params.sensor, estimator_state, measurement)
        return q_hat, qd_hat, (sensor_state, estimator_state)

    return Observer(init, step, True)


def _white_noise(noise_q: float, noise_qd: float) -> Observer:
    def step(params, state, q, qd, k, key):
        kq, kqd = jax.random.split(jax.random.fold_in(key, k))
        return (
            q + noise_q * jax.random.normal(kq, q.shape, q.dtype),
            qd + noise_qd * jax.random.normal(kqd, qd.shape, qd.dtype),
            state,
        )

    return Observer(lambda params, q, qd: (), step, True)
