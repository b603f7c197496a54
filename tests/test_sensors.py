"""Sensors (rise_jax.loop.sensors): sampling clocks, sample-and-hold, latency, noise,
quantization, the gyro's body-frame rate, and jit / vmap / grad."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax.loop.sensors import CHANNELS, SensorConfig, make_sensor, quantize, samples_at, sensor_params

PERIOD = 1e-3


@pytest.fixture(scope="module")
def model():
    return rise_jax.paper_model()[0]


def run(model, config, params, qs, qds, key=None):
    """Stacked Measurements of the sensor over the truth rows (qs, qds), from init at row 0."""
    sensor = make_sensor(model, config, PERIOD)
    key = jax.random.key(0) if key is None else key

    @jax.jit
    def go(params, qs, qds, key):
        def body(state, row):
            q, qd, k = row
            measurement, state = sensor.step(params, state, q, qd, k, key)
            return state, measurement

        state = sensor.init(params, qs[0], qds[0])
        return jax.lax.scan(body, state, (qs, qds, jnp.arange(qs.shape[0], dtype=jnp.int32)))[1]

    return go(params, qs, qds, key)


def still(model, steps, q=None):
    q = np.zeros(model.n_dof) if q is None else np.asarray(q, float)
    return jnp.asarray(np.tile(q, (steps, 1))), jnp.zeros((steps, model.n_dof))


def test_sample_and_hold_with_latency_matches_a_hand_built_sequence(model):
    steps = 20
    qs = np.zeros((steps, model.n_dof))
    qs[:, 0] = 0.01 * np.arange(steps)  # ramp of 1 cm per period
    qds = np.zeros_like(qs)
    qds[:, 0] = 0.5 + 0.1 * np.arange(steps)
    params = sensor_params(position=dict(rate=250.0, latency=3), velocity=dict(latency=1))
    m = run(model, SensorConfig(max_latency=3), params, jnp.asarray(qs), jnp.asarray(qds))
    # 250 Hz at 1 ms: samples at k = 0, 4, 8, ...; delivered 3 periods later; the first 3
    # periods deliver the (not fresh) initial sample.
    expected = [0.00] * 7 + [0.04] * 4 + [0.08] * 4 + [0.12] * 4 + [0.16]
    fresh = [k >= 3 and (k - 3) % 4 == 0 for k in range(steps)]
    np.testing.assert_allclose(m.position[:, 0], expected, atol=1e-15)
    assert m.fresh[:, 0].tolist() == fresh
    # Every period at latency 1: the previous period's truth (the initial one at k = 0).
    np.testing.assert_allclose(m.velocity[:, 0], np.concatenate([qds[:1, 0], qds[:-1, 0]]), atol=1e-15)
    assert m.fresh[:, 2].tolist() == [False] + [True] * (steps - 1)
    # Defaults: every period, no delay.
    np.testing.assert_allclose(m.joint, qs[:, 6:], atol=0)
    assert bool(jnp.all(m.fresh[:, 4]))


@pytest.mark.parametrize("rate, count", [(120.0, 120), (250.0, 250), (1000.0, 1000), (333.0, 333), (2000.0, 1000)])
def test_sample_count_over_one_second(rate, count):
    k = jnp.arange(1000, dtype=jnp.int32)  # t = 0 .. 0.999 s
    ticks = jax.vmap(lambda k: samples_at(k, rate, PERIOD, jnp.float64))(k)
    assert int(ticks.sum()) == count
    with_end = jax.vmap(lambda k: samples_at(k, rate, PERIOD, jnp.float64))(jnp.arange(1001, dtype=jnp.int32))
    assert int(with_end.sum()) == count + 1  # t = 1 s ticks too


def test_sample_clock_holds_in_float32_over_long_horizons():
    k = jnp.arange(100_000, dtype=jnp.int32)
    for rate, count in ((1000.0, 100_000), (250.0, 25_000), (120.0, 12_000)):
        ticks = jax.jit(jax.vmap(lambda k, r=rate: samples_at(k, jnp.float32(r), PERIOD, jnp.float32)))(k)
        assert int(ticks.sum()) == count


def test_non_integer_rate_through_the_sensor(model):
    qs, qds = still(model, 1000)
    m = run(model, SensorConfig(), sensor_params(position=dict(rate=120.0)), qs, qds)
    assert int(m.fresh[:, 0].sum()) == 120
    gaps = np.diff(np.flatnonzero(np.asarray(m.fresh[:, 0])))
    assert set(gaps.tolist()) <= {8, 9}  # 1000 / 120 = 8.33 periods


def test_noise_levels_and_independence(model):
    sigma = dict(position=5e-4, attitude=2e-3, velocity=1e-2, body_rate=3e-3, joint=1e-3, joint_rate=2e-2)
    params = sensor_params(**{c: dict(noise=s) for c, s in sigma.items()})
    q0 = np.zeros(model.n_dof)
    q0[3:6] = [0.1, -0.2, 0.5]
    qs, qds = still(model, 10_000, q0)
    m = run(model, SensorConfig(), params, qs, qds, jax.random.key(7))
    truth = dict(position=qs[:, :3], attitude=qs[:, 3:6], velocity=0.0, body_rate=0.0, joint=qs[:, 6:], joint_rate=0.0)
    columns = []
    for channel in CHANNELS:
        unit = np.asarray((getattr(m, channel) - truth[channel]) / sigma[channel])
        np.testing.assert_allclose(unit.std(axis=0), 1.0, rtol=0.03, err_msg=channel)
        assert np.all(np.abs(unit.mean(axis=0)) < 0.04), channel
        columns.append(unit)
    unit = np.concatenate(columns, axis=1)  # (10^4, 12 + 2 n)
    corr = np.corrcoef(unit.T)
    assert np.max(np.abs(corr - np.eye(corr.shape[0]))) < 0.05  # across channels and entries
    lag1 = [np.corrcoef(unit[1:, i], unit[:-1, i])[0, 1] for i in range(unit.shape[1])]
    assert np.max(np.abs(lag1)) < 0.05  # across steps


def test_quantized_values_are_multiples_of_the_step_with_straight_through_gradient(model):
    step_p, step_j = 1e-3, 2 * np.pi / 2**12
    params = sensor_params(position=dict(quantization=step_p, noise=2e-4), joint=dict(quantization=step_j))
    steps = 200
    qs = np.zeros((steps, model.n_dof))
    qs[:, :3] = np.linspace(0.0, 0.0377, steps)[:, None] * [1.0, -2.0, 0.3]
    qs[:, 6:] = np.linspace(-0.71, 1.33, steps)[:, None] * [1.0, 0.5]
    m = run(model, SensorConfig(), params, jnp.asarray(qs), jnp.zeros_like(jnp.asarray(qs)))
    for values, step in ((m.position, step_p), (m.joint, step_j)):
        ratio = np.asarray(values) / step
        np.testing.assert_allclose(ratio, np.round(ratio), atol=1e-9)
    assert np.max(np.abs(np.asarray(m.joint) - qs[:, 6:])) <= step_j / 2 + 1e-12

    sensor = make_sensor(model, SensorConfig(), PERIOD)

    def measured(q):
        state = sensor.init(params, q, jnp.zeros_like(q))
        out, _ = sensor.step(params, state, q, jnp.zeros_like(q), jnp.int32(3), jax.random.key(1))
        return out.position[0] + out.joint[1]

    grad = jax.jit(jax.grad(measured))(jnp.asarray(qs[17]))
    np.testing.assert_array_equal(np.asarray(grad), np.eye(model.n_dof)[0] + np.eye(model.n_dof)[7])
    np.testing.assert_array_equal(np.asarray(jax.grad(lambda x: quantize(x, 0.25))(0.3)), 1.0)
    assert float(quantize(jnp.float64(0.3), 0.25)) == 0.25
    assert float(quantize(jnp.float64(0.3), 0.0)) == 0.3


def _rotation(phi):
    r, p, y = phi
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def test_gyro_measures_the_body_rate(model):
    phi, phi_dot = np.array([0.3, -0.2, 1.0]), np.array([0.5, -0.4, 0.7])
    q, qd = np.zeros(model.n_dof), np.zeros(model.n_dof)
    q[3:6], qd[3:6] = phi, phi_dot
    m = run(model, SensorConfig(), sensor_params(), jnp.asarray(q[None]), jnp.asarray(qd[None]))
    # Independent of the library: omega_b^ = R^T R', R' by central differences along phi'.
    eps = 1e-6
    r_dot = (_rotation(phi + eps * phi_dot) - _rotation(phi - eps * phi_dot)) / (2 * eps)
    w = _rotation(phi).T @ r_dot
    omega_body = np.array([w[2, 1], w[0, 2], w[1, 0]])
    np.testing.assert_allclose(np.asarray(m.body_rate[0]), omega_body, atol=1e-8)
    assert np.max(np.abs(omega_body - phi_dot)) > 0.1  # not the Euler rates


def test_missing_channels_deliver_nothing_and_configs_are_checked(model):
    config = SensorConfig(channels=("joint", "position"))
    assert config.channels == ("position", "joint")
    q = jnp.arange(model.n_dof, dtype=jnp.float64) + 1.0
    m = run(model, config, sensor_params(), q[None], q[None])
    assert m.fresh[0].tolist() == [True, False, False, False, True, False]
    assert float(jnp.abs(m.attitude).sum() + jnp.abs(m.joint_rate).sum()) == 0.0
    with pytest.raises(ValueError, match="gps"):
        SensorConfig(channels=("position", "gps"))
    with pytest.raises(ValueError, match="max_latency"):
        SensorConfig(max_latency=-1)
    with pytest.raises(ValueError, match="lidar"):
        sensor_params(lidar=dict(noise=1.0))
    with pytest.raises(ValueError, match="bits"):
        sensor_params(joint=dict(bits=12))
    with pytest.raises(ValueError, match="rate"):
        sensor_params(position=dict(rate=0.0))


def test_jit_vmap_over_keys_and_gradient_of_a_noise_level(model):
    config = SensorConfig(max_latency=2)
    qs, qds = still(model, 50)
    keys = jax.random.split(jax.random.key(3), 4)
    params = sensor_params(position=dict(noise=1e-3, rate=250.0, latency=2), body_rate=dict(noise=1e-2))
    m = jax.vmap(lambda key: run(model, config, params, qs, qds, key))(keys)
    assert m.position.shape == (4, 50, 3) and m.fresh.shape == (4, 50, 6)
    first = np.asarray(m.position[:, -1, 0])
    assert len(set(first.tolist())) == 4  # the keys draw different noise

    def loss(noise):
        p = params._replace(position=params.position._replace(noise=noise))
        return jnp.sum(run(model, config, p, qs, qds, keys[0]).position ** 2)

    grad = jax.grad(loss)(jnp.float64(1e-3))
    assert np.isfinite(float(grad)) and float(grad) > 0  # the squared noise grows with its level
