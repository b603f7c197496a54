"""Estimators (rise_jax.loop.estimators): the identity pass-through, the Kalman filters'
covariances and error statistics against their analytic steady states, latency
compensation, and jit / vmap / grad through sensor + estimator."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax.loop.estimators import (
    EstimatorConfig,
    cv_steady_prior,
    cv_steady_state,
    estimator_params,
    make_estimator,
    rate_driven_steady_state,
    steady_state_error_covariance,
)
from rise_jax.loop.sensors import CHANNELS, SensorConfig, make_sensor, sensor_params

PERIOD = 1e-3
KALMAN = EstimatorConfig("kalman")


@pytest.fixture(scope="module")
def model():
    return rise_jax.paper_model()[0]


def linear_truth(q0, qd0, steps):
    """q(t) = q0 + qd0 t at the control instants: constant velocity in every coordinate."""
    t = PERIOD * jnp.arange(steps)[:, None]
    return q0 + qd0 * t, jnp.broadcast_to(qd0, (steps, qd0.shape[0]))


def make_loop(model, sensor_config, estimator_config):
    """``run(sensor_params, estimator_params, qs, qds, key, q0_hat=None, qd0_hat=None)`` -> (q_hat, qd_hat, P)."""
    sensor = make_sensor(model, sensor_config, PERIOD)
    estimator = make_estimator(model, estimator_config, sensor_config, PERIOD)

    def run(sparams, eparams, qs, qds, key, q0_hat=None, qd0_hat=None):
        q0_hat = qs[0] if q0_hat is None else q0_hat
        qd0_hat = qds[0] if qd0_hat is None else qd0_hat
        state = (sensor.init(sparams, qs[0], qds[0]), estimator.init(eparams, sparams, q0_hat, qd0_hat))

        def body(carry, row):
            s_state, e_state = carry
            q, qd, k = row
            m, s_state = sensor.step(sparams, s_state, q, qd, k, key)
            q_hat, qd_hat, e_state = estimator.step(eparams, sparams, e_state, m)
            return (s_state, e_state), (q_hat, qd_hat, e_state.cov)

        steps = jnp.arange(qs.shape[0], dtype=jnp.int32)
        return jax.lax.scan(body, state, (qs, qds, steps))[1]

    return run


def state(model, seed=0):
    rng = np.random.default_rng(seed)
    q0 = np.concatenate([rng.normal(0, 1, 3), [0.2, -0.15, 0.7], rng.uniform(-1, 1, model.n_joints)])
    qd0 = np.concatenate([[1.0, -0.5, 0.2], [0.3, 0.2, -0.4], rng.normal(0, 1, model.n_joints)])
    return jnp.asarray(q0), jnp.asarray(qd0)


def test_identity_returns_the_truth_with_perfect_sensors(model):
    q0, qd0 = state(model)
    qs, qds = linear_truth(q0, qd0, 30)
    run = jax.jit(make_loop(model, SensorConfig(), EstimatorConfig("identity")))
    q_hat, qd_hat, _ = run(sensor_params(), estimator_params(), qs, qds, jax.random.key(0))
    np.testing.assert_allclose(q_hat, qs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(qd_hat, qds, rtol=0, atol=1e-12)  # Q^{-1} of the gyro's Q phi'


def test_missing_channels_are_reported(model):
    config = SensorConfig(channels=tuple(c for c in CHANNELS if c != "joint_rate"))
    with pytest.raises(ValueError, match=r"'joint_rate' is missing.*kalman"):
        make_estimator(model, EstimatorConfig("identity"), config, PERIOD)
    make_estimator(model, KALMAN, config, PERIOD)  # the filter does without it
    with pytest.raises(ValueError, match="'attitude' or 'body_rate'"):
        make_estimator(model, KALMAN, SensorConfig(channels=("position", "joint")), PERIOD)
    with pytest.raises(ValueError, match="kind"):
        EstimatorConfig("particle")
    with pytest.raises(ValueError, match="position_noise"):
        estimator_params(position_noise=1.0)


@pytest.mark.parametrize("velocity_sigma", [None, 0.02])
def test_kalman_covariance_is_the_riccati_steady_state(model, velocity_sigma):
    q_a, sigma = 3.0, 1e-3
    velocity_variance = None if velocity_sigma is None else velocity_sigma**2
    prior, posterior, _ = cv_steady_state(PERIOD, q_a, sigma**2, velocity_variance)
    inverse_variances = jnp.array([[sigma**-2, 1.0 / velocity_variance if velocity_sigma else 0.0]])
    prior_jnp = cv_steady_prior(PERIOD, q_a, inverse_variances)
    np.testing.assert_allclose(prior_jnp[0], prior, rtol=1e-9)
    channels = ("position", "attitude", "body_rate", "joint") + (("velocity",) if velocity_sigma else ())
    sparams = sensor_params(position=dict(noise=sigma), velocity=dict(noise=velocity_sigma or 0.0))
    eparams = estimator_params(position_accel_noise=q_a)
    estimator = make_estimator(model, KALMAN, SensorConfig(channels=channels), PERIOD)
    q0, qd0 = state(model)
    P0 = estimator.init(eparams, sparams, q0, qd0).cov[:3]
    expected = np.array([posterior[0, 0], posterior[0, 1], posterior[1, 1]])
    np.testing.assert_allclose(P0, np.tile(expected, (3, 1)), rtol=1e-9)
    qs, qds = linear_truth(q0, qd0, 300)
    run = jax.jit(make_loop(model, SensorConfig(channels=channels), KALMAN))
    _, _, P = run(sparams, eparams, qs, qds, jax.random.key(0))
    # and returns there after the extra update of the t = 0 samples
    np.testing.assert_allclose(P[-1, :3], np.tile(expected, (3, 1)), rtol=1e-7)


def errors_over_keys(model, run, sparams, eparams, q0, qd0, steps, burn_in, keys=8):
    qs, qds = linear_truth(q0, qd0, steps)
    go = jax.jit(jax.vmap(lambda key: run(sparams, eparams, qs, qds, key)[:2]))
    q_hat, qd_hat = go(jax.random.split(jax.random.key(11), keys))
    return np.asarray(q_hat - qs)[:, burn_in:], np.asarray(qd_hat - qds)[:, burn_in:]


def test_kalman_error_variance_on_a_constant_velocity_truth_matches_the_lyapunov_solution(model):
    """The truth has no process noise (constant velocity), so the error covariance is the
    Lyapunov solution with the steady gain, below the filter's own P (which assumes the
    modelled random acceleration). 8 keys x 3 axes x 10^4 steps after a 500-step burn-in."""
    q_a, sigma = 10.0, 1e-3
    sparams = sensor_params(position=dict(noise=sigma), attitude=dict(noise=1e-3), joint=dict(noise=1e-3))
    run = make_loop(model, SensorConfig(channels=("position", "attitude", "body_rate", "joint", "joint_rate")), KALMAN)
    q0, qd0 = state(model)
    e_q, e_qd = errors_over_keys(model, run, sparams, estimator_params(position_accel_noise=q_a), q0, qd0, 10_500, 500)
    expected = steady_state_error_covariance(PERIOD, q_a, sigma**2)
    filters_own = cv_steady_state(PERIOD, q_a, sigma**2)[1]
    assert expected[0, 0] < 0.9 * filters_own[0, 0] and expected[1, 1] < 0.5 * filters_own[1, 1]
    np.testing.assert_allclose(np.mean(e_q[..., :3] ** 2), expected[0, 0], rtol=0.05)
    np.testing.assert_allclose(np.mean(e_qd[..., :3] ** 2), expected[1, 1], rtol=0.05)
    np.testing.assert_allclose(np.mean(e_q[..., :3] * e_qd[..., :3]), expected[0, 1], rtol=0.05)


def test_gyro_and_joint_rate_driven_filters_match_their_one_dimensional_steady_state(model):
    """Yaw turning at constant rate, level: Q = I, so the gyro's noise is exactly the filter's
    process noise and the analytic posterior is also its error variance."""
    sig_angle, sig_rate = 2e-4, 0.1
    angle, rate = dict(noise=sig_angle), dict(noise=sig_rate)
    sparams = sensor_params(attitude=angle, body_rate=rate, joint=angle, joint_rate=rate)
    run = make_loop(model, SensorConfig(), KALMAN)
    q0, qd0 = state(model)
    q0, qd0 = q0.at[3:5].set(0.0), qd0.at[3:5].set(0.0)
    e_q, _ = errors_over_keys(model, run, sparams, estimator_params(), q0, qd0, 10_200, 200)
    _, posterior, gain = rate_driven_steady_state(PERIOD, sig_rate**2, sig_angle**2)
    assert 0.2 < gain < 0.6  # fast enough for 10^4 steps to average well
    np.testing.assert_allclose(np.mean(e_q[..., 3:6] ** 2), posterior, rtol=0.05)
    np.testing.assert_allclose(np.mean(e_q[..., 6:] ** 2), posterior, rtol=0.05)


def test_kalman_converges_from_a_wrong_velocity_and_compensates_latency(model):
    sigma, latency = 5e-4, 5
    sparams = sensor_params(position=dict(noise=sigma, rate=120.0, latency=latency), attitude=dict(rate=120.0))
    config = SensorConfig(channels=("position", "attitude", "body_rate", "joint", "joint_rate"), max_latency=latency)
    run = jax.jit(make_loop(model, config, KALMAN))
    q0, qd0 = state(model)
    qs, qds = linear_truth(q0, qd0, 1500)
    wrong = qd0.at[:3].add(jnp.array([0.5, -0.5, 0.3]))
    q_hat, qd_hat, P = run(sparams, estimator_params(), qs, qds, jax.random.key(5), qd0_hat=wrong)
    assert float(jnp.max(jnp.abs(qd_hat[0, :3] - qds[0, :3]))) > 0.2
    late = slice(1000, None)  # after 1 s
    velocity_error = np.sqrt(np.mean(np.asarray(qd_hat[late, :3] - qds[late, :3]) ** 2))
    assert velocity_error < 0.1 * 0.5  # a tenth of the initial error
    # Below the filter's own velocity std (which assumes the modelled random acceleration)
    # and half the noise of differencing successive samples.
    assert velocity_error < np.sqrt(np.mean(np.asarray(P[late, :3, 2])))
    assert velocity_error < 0.5 * np.sqrt(2) * sigma * 120.0
    # A 5-period-old sample uncompensated would lag by v L h (up to 5 mm here).
    lag = float(jnp.max(jnp.abs(qd0[:3]))) * latency * PERIOD
    bias = np.abs(np.mean(np.asarray(q_hat[late, :3] - qs[late, :3]), axis=0))
    assert np.all(bias < 0.05 * lag)
    np.testing.assert_allclose(qd_hat[late, 3:], qds[late, 3:], atol=1e-9)  # perfect gyro and joint rates


def test_jit_vmap_and_gradients_through_sensor_and_estimator(model):
    config = SensorConfig(max_latency=2)
    run = make_loop(model, config, KALMAN)
    sparams = sensor_params(
        position=dict(noise=1e-3, rate=250.0, latency=2), body_rate=dict(noise=1e-2), joint=dict(noise=1e-3)
    )
    eparams = estimator_params(rate_cutoff=40.0)
    q0, qd0 = state(model)
    qs, qds = linear_truth(q0, qd0, 50)
    keys = jax.random.split(jax.random.key(2), 4)
    q_hat, qd_hat, _ = jax.jit(jax.vmap(lambda key: run(sparams, eparams, qs, qds, key)))(keys)
    assert q_hat.shape == (4, 50, model.n_dof) and np.all(np.isfinite(q_hat)) and np.all(np.isfinite(qd_hat))
    assert len(set(np.asarray(q_hat[:, -1, 0]).tolist())) == 4

    # Through noise (fixed draws, so the estimate is a smooth function of both) and the
    # truth: reverse mode against central differences.
    weights = jnp.linspace(0.5, 1.5, model.n_dof)

    def loss(velocity, noise):
        p = sparams._replace(position=sparams.position._replace(noise=noise))
        qs, qds = linear_truth(q0, velocity, 50)
        q_hat, qd_hat, _ = run(p, eparams, qs, qds, keys[0])
        return jnp.sum(jnp.sin(q_hat) @ weights) + jnp.sum((qd_hat @ weights) ** 2)

    noise = jnp.float64(1e-3)
    value_and_grad = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))
    _, (grad_v, grad_noise) = value_and_grad(qd0, noise)
    eps = 1e-6
    steps = jnp.concatenate([jnp.eye(model.n_dof + 1), -jnp.eye(model.n_dof + 1)]) * eps
    # The differences evaluate the loss with the gradient's compiled program (its value
    # output), so the check compiles the loss once.
    values = jnp.stack([value_and_grad(qd0 + d[:-1], noise + d[-1])[0] for d in steps])
    fd = np.asarray(values[: model.n_dof + 1] - values[model.n_dof + 1 :]) / (2 * eps)
    assert np.all(np.isfinite(grad_v)) and np.isfinite(float(grad_noise)) and float(grad_noise) != 0.0
    np.testing.assert_allclose(np.append(grad_v, grad_noise), fd, rtol=1e-6, atol=1e-8)
