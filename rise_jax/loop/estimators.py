"""State estimators: the sensors' :class:`~rise_jax.loop.sensors.Measurement` -> (q_hat, qd_hat).

Two kinds, chosen before tracing (:class:`EstimatorConfig`):

``identity``
    q_hat = [position; attitude; joint], qd_hat = [velocity; Q(attitude)^{-1} body_rate;
    joint_rate]: the delivered samples as they are (held, delayed). Needs every channel.

``kalman``
    Decoupled per-axis filters, predicted every control period h and updated with a channel
    only when it delivers a fresh sample, with R = sigma^2 + delta^2 / 12 (its noise plus
    the uniform error of a quantizer of step delta), floored at :data:`MIN_VARIANCE`.

    *Constant-velocity axes* (the base position; the attitude without a gyro; the joints
    without a joint-rate channel), state x = [s, v], covariance P (2 x 2)::

        predict  x <- F x,  P <- F P F^T + q_a [[h^3/3, h^2/2], [h^2/2, h]],  F = [[1, h], [0, 1]]
        update   S = H P H^T + R,  K = P H^T / S,  x <- x + K (z - H x),
                 P <- (I - K H) P (I - K H)^T + K R K^T          (Joseph form)

    q_a: the white-acceleration spectral density (``*_accel_noise``). A position (angle)
    sample L periods old is compared with the state through H = [1, -L h], the model carried
    back over the delay (no lag bias v L h); a velocity sample through H = [0, 1]. Position
    and velocity samples of one period are fused in turn (independent noises: the same as
    the joint update).

    *Rate-driven axes* (the attitude with a gyro; the joints with a joint-rate channel),
    one state s per axis driven by the measured rate r_m: the joint rates, or the gyro's
    Euler rates Q(s')^{-1} omega_m at the attitude predicted for the end of the period,
    s' = s + h Q(s)^{-1} omega_m, where the gyro sampled (one fixed-point step of the
    implicit s_k = s_{k-1} + h Q(s_k)^{-1} omega_k)::

        predict  s <- s + h r_m,  P <- P + h^2 sigma_r^2
        update   K = P / (P + R),  s <- s + K (z + L h r_m - s),  P <- (1 - K)^2 P + K^2 R

    sigma_r^2 is the rate channel's R, times [Q^{-1} Q^{-T}]_ii for the gyro. Per-axis
    variances neglect the cross-covariances Q^{-1} creates between the angles (none at
    roll = pitch = 0), the error of Q^{-1}(s') itself (attitude error x rate, second order)
    and the correlation of a held gyro sample repeated over several periods. The rate
    output is r_m through a first-order low-pass of cutoff f_c,
    y <- y + (1 - exp(-2 pi f_c h)) (r_m - y) (f_c = inf: none); the gyro is filtered in the
    body frame and mapped by Q(s)^{-1}. Attitude innovations are wrapped to (-pi, pi].

    The filter starts at the true initial state with the steady covariance of a sample
    every period (the filter's discrete algebraic Riccati equation, solved in jnp by
    doubling, so it stays traced); slower channels settle to their periodic steady state
    within a few samples. An angle with only its rate measured starts with variance 0 and
    drifts (dead reckoning). init describes t = 0, as do the samples of step 0: the first
    step fuses them without predicting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.loop.sensors import CHANNELS, SensorConfig
from rise_jax.physics.kinematics import euler_rate_matrix, euler_rate_matrix_inverse

KINDS = ("identity", "kalman")
MIN_VARIANCE = 1e-12  # channel units^2: the floor of R, a (1e-6)^2 variance below any real sensor's
_DOUBLINGS = 40  # Riccati doubling steps: the solution after 2^40 filter periods


@dataclass(frozen=True)
class EstimatorConfig:
    """Static estimator configuration (hashable; resolved before tracing)."""

    kind: str = "identity"  # "identity" | "kalman"

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"estimator kind must be one of {list(KINDS)}, got {self.kind!r}")


class EstimatorParams(NamedTuple):
    """Traced estimator parameters (a Monte Carlo may draw them per draw)."""

    position_accel_noise: jnp.ndarray  # () m^2/s^3, white-acceleration spectral density of the position axes
    joint_accel_noise: jnp.ndarray  # () rad^2/s^3, the same for joints (without a joint-rate channel)
    rate_cutoff: jnp.ndarray  # () Hz, first-order low-pass on the gyro and joint-rate channels (inf: none)
    attitude_accel_noise: jnp.ndarray  # () rad^2/s^3, the same for the attitude (without a gyro)


# A multirotor's acceleration changes by a few m/s^2 within a fraction of a second (velocity
# std sqrt(q_a t): 0.3 m/s after 0.1 s); an arm's joints and the attitude move faster.
ESTIMATOR_DEFAULTS = dict(
    position_accel_noise=1.0, joint_accel_noise=10.0, rate_cutoff=math.inf, attitude_accel_noise=10.0
)


def estimator_params(dtype=jnp.float64, **values) -> EstimatorParams:
    """Estimator parameters, unset ones from :data:`ESTIMATOR_DEFAULTS`."""
    unknown = set(values) - set(ESTIMATOR_DEFAULTS)
    if unknown:
        raise ValueError(f"unknown estimator parameter(s) {sorted(unknown)}; use {sorted(ESTIMATOR_DEFAULTS)}")
    merged = {**ESTIMATOR_DEFAULTS, **values}
    dtype = jax.dtypes.canonicalize_dtype(dtype)  # float32 where x64 is off, without a warning
    return EstimatorParams(**{name: jnp.asarray(merged[name], dtype) for name in EstimatorParams._fields})


class EstimatorState(NamedTuple):
    """Per axis of q (6 + n axes: position, attitude, joints)."""

    q: jnp.ndarray  # (6 + n,) estimate of q (m, rad)
    # (6 + n,) m/s, world; rad/s: the Euler-angle rates (constant-velocity attitude) or the
    # low-passed body rate (gyro-driven attitude); rad/s joint rates (state or low-passed)
    rate: jnp.ndarray
    # (6 + n, 3) error covariance [P_ss, P_sv, P_vv] per axis (m^2, m^2/s, m^2/s^2 or in rad);
    # rate-driven axes keep P_ss only (the others 0)
    cov: jnp.ndarray
    # () bool: False at t = 0, so the first step fuses the samples taken at t = 0 (the time
    # init describes) without predicting a period ahead
    started: jnp.ndarray


def measurement_variance(channel, dtype):
    """R = noise^2 + quantization^2 / 12, floored at :data:`MIN_VARIANCE` (channel units^2)."""
    variance = channel.noise.astype(dtype) ** 2 + channel.quantization.astype(dtype) ** 2 / 12.0
    return jnp.maximum(variance, MIN_VARIANCE)


# --- the 2 x 2 algebra, written out elementwise and batched over axes --------------------
# A symmetric P is the tuple (P_ss, P_sv, P_vv); a general A is (a00, a01, a10, a11).


def _congruence(A, P):
    """A P A^T."""
    a00, a01, a10, a11 = A
    p, r, s = P
    m00, m01 = a00 * p + a01 * r, a00 * r + a01 * s
    m10, m11 = a10 * p + a11 * r, a10 * r + a11 * s
    return m00 * a00 + m01 * a01, m00 * a10 + m01 * a11, m10 * a10 + m11 * a11


def _wrap(angle):
    return angle - 2.0 * jnp.pi * jnp.round(angle / (2.0 * jnp.pi))


def cv_predict(s, v, P, h, accel_noise):
    """Constant-velocity prediction over h seconds (module docstring)."""
    p, r, w = _congruence((1.0, h, 0.0, 1.0), P)
    q = accel_noise
    return s + h * v, v, (p + q * h**3 / 3.0, r + q * h**2 / 2.0, w + q * h)


def cv_update(s, v, P, z, H, R, fresh, wrap=False):
    """Scalar measurement z = H [s; v] + noise(R) where ``fresh``; Joseph-form covariance."""
    h0, h1 = H
    p, r, w = P
    g0, g1 = p * h0 + r * h1, r * h0 + w * h1  # P H^T
    k0, k1 = g0 / (h0 * g0 + h1 * g1 + R), g1 / (h0 * g0 + h1 * g1 + R)
    innovation = z - (h0 * s + h1 * v)
    innovation = _wrap(innovation) if wrap else innovation
    joseph = _congruence((1.0 - k0 * h0, -k0 * h1, -k1 * h0, 1.0 - k1 * h1), P)
    new_P = (joseph[0] + k0 * k0 * R, joseph[1] + k0 * k1 * R, joseph[2] + k1 * k1 * R)
    pick = lambda new, old: jnp.where(fresh, new, old)  # noqa: E731
    return pick(s + k0 * innovation, s), pick(v + k1 * innovation, v), tuple(map(pick, new_P, P))


def _inverse2(M):
    a, b, c, d = M[..., 0, 0], M[..., 0, 1], M[..., 1, 0], M[..., 1, 1]
    adjugate = jnp.stack([jnp.stack([d, -b], -1), jnp.stack([-c, a], -1)], -2)
    return adjugate / (a * d - b * c)[..., None, None]


def cv_steady_prior(h, accel_noise, inverse_variances):
    """(m, 2, 2) steady a priori covariance of constant-velocity axes measured every period.

    The filter DARE P = F P F^T - F P H^T (H P H^T + R)^{-1} H P F^T + Q by the structure-
    preserving doubling algorithm (A_0 = F^T, G_0 = H^T R^{-1} H, H_0 = Q; H_k -> P after
    2^k periods, quadratic convergence). ``inverse_variances`` (m, 2): 1/R of the angle and
    rate measurement (0: not measured); the angle must be measured.
    """
    dtype = inverse_variances.dtype
    m = inverse_variances.shape[0]
    q = jnp.asarray(accel_noise, dtype)[..., None, None]
    A = jnp.broadcast_to(jnp.array([[1.0, 0.0], [h, 1.0]], dtype), (m, 2, 2))
    G = inverse_variances[:, :, None] * jnp.eye(2, dtype=dtype)
    Hk = jnp.broadcast_to(q * jnp.array([[h**3 / 3.0, h**2 / 2.0], [h**2 / 2.0, h]], dtype), (m, 2, 2))
    eye = jnp.eye(2, dtype=dtype)

    def double(_, carry):  # a loop, not unrolled: one compiled copy of the 2 x 2 algebra
        A, G, Hk = carry
        W = _inverse2(eye + G @ Hk)
        return A @ W @ A, G + A @ W @ G @ jnp.swapaxes(A, -1, -2), Hk + jnp.swapaxes(A, -1, -2) @ Hk @ W @ A

    _, _, Hk = jax.lax.fori_loop(0, _DOUBLINGS, double, (A, G, Hk))
    return 0.5 * (Hk + jnp.swapaxes(Hk, -1, -2))


def rate_driven_steady_prior(rate_variance_h2, R):
    """Steady a priori variance of a rate-driven axis: P = P R / (P + R) + w, w = h^2 sigma_r^2."""
    w = rate_variance_h2
    return 0.5 * (w + jnp.sqrt(w * w + 4.0 * w * R))


class Estimator(NamedTuple):
    """An estimator as an init/step pair (closed over the static model and configurations).

    init(params, sensor_params, q0, qd0) -> EstimatorState
    step(params, sensor_params, state, measurement) -> (q_hat, qd_hat, EstimatorState)
    """

    init: Callable
    step: Callable


def make_estimator(model, config: EstimatorConfig, sensor_config: SensorConfig, period: float) -> Estimator:
    """Build the estimator ``config.kind`` for the sensors of ``sensor_config`` (module docstring)."""
    n, h = model.n_joints, float(period)
    has = {c: c in sensor_config.channels for c in CHANNELS}
    fresh_of = {c: i for i, c in enumerate(CHANNELS)}
    if config.kind == "identity":
        missing = [c for c in CHANNELS if not has[c]]
        if missing:
            raise ValueError(
                f"the identity estimator needs every sensor channel, but {missing[0]!r} is missing "
                f"({', '.join(missing)}); use EstimatorConfig(kind='kalman') to estimate without it"
            )
        return Estimator(_identity_init, _identity_step)
    groups = [("position", "velocity", "position"), ("attitude", "body_rate", "attitude")]
    groups += [("joint", "joint_rate", "joints")] if n else []
    for angle, rate, name in groups:
        if not (has[angle] or has[rate]):
            raise ValueError(f"the Kalman estimator needs a {angle!r} or {rate!r} channel for the {name}")
    gyro, joint_rates = has["body_rate"], has["joint_rate"]

    def variances(sparams, dtype):
        return {c: measurement_variance(getattr(sparams, c), dtype) for c in CHANNELS}

    def cv_posterior(accel_noise, R, angle, rate, size, dtype):
        """Steady a posteriori covariance tuple of ``size`` constant-velocity axes."""
        if not has[angle]:  # rate measured only: the rate's 1-D filter, the angle known at t = 0
            zero = jnp.zeros(size, dtype)
            rate_prior = rate_driven_steady_prior(jnp.broadcast_to(accel_noise * h, (size,)), R[rate])
            return zero, zero, rate_prior * R[rate] / (rate_prior + R[rate])
        inverse = jnp.stack([1.0 / R[angle], 1.0 / R[rate] if has[rate] else jnp.zeros((), dtype)])
        prior = cv_steady_prior(h, accel_noise, jnp.broadcast_to(inverse, (size, 2)))
        P = (prior[:, 0, 0], prior[:, 0, 1], prior[:, 1, 1])
        zero, yes = jnp.zeros(size, dtype), jnp.ones((), bool)
        _, _, P = cv_update(zero, zero, P, zero, (1.0, 0.0), R[angle], yes)
        if has[rate]:
            _, _, P = cv_update(zero, zero, P, zero, (0.0, 1.0), R[rate], yes)
        return P

    def driven_posterior(rate_variance, R, angle, size, dtype):
        zero = jnp.zeros(size, dtype)
        if not has[angle]:
            return zero, zero, zero
        prior = rate_driven_steady_prior(h**2 * rate_variance, R[angle])
        return prior * R[angle] / (prior + R[angle]), zero, zero

    def init(params, sparams, q0, qd0):
        dtype = q0.dtype
        params = jax.tree.map(lambda x: jnp.asarray(x, dtype), params)
        R = variances(sparams, dtype)
        spread = jnp.sum(euler_rate_matrix_inverse(q0[3:6]) ** 2, axis=1)
        covs = [
            cv_posterior(params.position_accel_noise, R, "position", "velocity", 3, dtype),
            driven_posterior(R["body_rate"] * spread, R, "attitude", 3, dtype)
            if gyro
            else cv_posterior(params.attitude_accel_noise, R, "attitude", "body_rate", 3, dtype),
            driven_posterior(jnp.full(n, R["joint_rate"]), R, "joint", n, dtype)
            if joint_rates
            else cv_posterior(params.joint_accel_noise, R, "joint", "joint_rate", n, dtype),
        ]
        # A gyro-driven attitude keeps its low-pass state in the body frame: start it at Q phi'.
        attitude_rate = euler_rate_matrix(q0[3:6]) @ qd0[3:6] if gyro else qd0[3:6]
        rate = jnp.concatenate([qd0[:3], attitude_rate, qd0[6:]])
        return EstimatorState(q0, rate, _stack_covariances(covs), jnp.zeros((), bool))

    def step(params, sparams, state, m):
        dtype = state.q.dtype
        params = jax.tree.map(lambda x: jnp.asarray(x, dtype), params)
        R = variances(sparams, dtype)
        lag = {c: getattr(sparams, c).latency.astype(dtype) * h for c in CHANNELS}
        fresh = {c: m.fresh[i] for c, i in fresh_of.items()}
        alpha = -jnp.expm1(-2.0 * jnp.pi * params.rate_cutoff.astype(dtype) * h)  # low-pass weight
        cov = lambda rows: tuple(state.cov[rows, j] for j in range(3))  # noqa: E731
        dt = jnp.where(state.started, h, 0.0).astype(dtype)  # prediction horizon

        def cv_group(rows, accel_noise, angle, rate, wrap):
            s, v, P = cv_predict(state.q[rows], state.rate[rows], cov(rows), dt, accel_noise)
            if has[angle]:
                z = getattr(m, angle)
                s, v, P = cv_update(s, v, P, z, (1.0, -lag[angle]), R[angle], fresh[angle], wrap)
            if has[rate]:
                s, v, P = cv_update(s, v, P, getattr(m, rate), (0.0, 1.0), R[rate], fresh[rate])
            return s, v, v, P

        def driven_group(rows, measured_rate, rate_variance, angle, raw_rate, wrap):
            s = state.q[rows] + dt * measured_rate
            zero = jnp.zeros_like(s)
            P = (state.cov[rows, 0] + dt**2 * rate_variance, zero, zero)  # a one-state filter
            if has[angle]:
                z = getattr(m, angle) + lag[angle] * measured_rate
                s, _, P = cv_update(s, zero, P, z, (1.0, 0.0), R[angle], fresh[angle], wrap)
            return s, state.rate[rows] + alpha * (raw_rate - state.rate[rows]), P

        position = slice(0, 3)
        s_p, v_p, rate_p, P_p = cv_group(position, params.position_accel_noise, "position", "velocity", False)
        attitude = slice(3, 6)
        if gyro:
            # The gyro sample belongs to the end of the period: map it at the attitude
            # predicted there (one fixed-point step of phi_k = phi_{k-1} + h Q(phi_k)^{-1} omega_k).
            ahead = state.q[attitude] + dt * (euler_rate_matrix_inverse(state.q[attitude]) @ m.body_rate)
            Q_inverse = euler_rate_matrix_inverse(ahead)
            euler_rate = Q_inverse @ m.body_rate
            spread = jnp.sum(Q_inverse**2, axis=1)
            gyro_variance = R["body_rate"] * spread
            s_a, body_lp, P_a = driven_group(attitude, euler_rate, gyro_variance, "attitude", m.body_rate, True)
            rate_a, out_a = body_lp, euler_rate_matrix_inverse(s_a) @ body_lp
        else:
            s_a, rate_a, out_a, P_a = cv_group(attitude, params.attitude_accel_noise, "attitude", "body_rate", True)
        joints = slice(6, 6 + n)
        if joint_rates:
            s_j, rate_j, P_j = driven_group(joints, m.joint_rate, R["joint_rate"], "joint", m.joint_rate, False)
            out_j = rate_j
        else:
            s_j, rate_j, out_j, P_j = cv_group(joints, params.joint_accel_noise, "joint", "joint_rate", False)

        q_hat = jnp.concatenate([s_p, s_a, s_j])
        qd_hat = jnp.concatenate([rate_p, out_a, out_j])
        rates = jnp.concatenate([v_p, rate_a, rate_j])
        return q_hat, qd_hat, EstimatorState(q_hat, rates, _stack_covariances([P_p, P_a, P_j]), jnp.ones((), bool))

    return Estimator(init, step)


def _stack_covariances(groups):
    """(6 + n, 3) from the per-group covariance tuples (P_ss, P_sv, P_vv)."""
    return jnp.concatenate([jnp.stack(jnp.broadcast_arrays(*P), axis=1) for P in groups])


def _identity_init(params, sparams, q0, qd0):
    return EstimatorState(q0, qd0, jnp.zeros((q0.shape[0], 3), q0.dtype), jnp.zeros((), bool))


def _identity_step(params, sparams, state, m):
    q_hat = jnp.concatenate([m.position, m.attitude, m.joint])
    qd_hat = jnp.concatenate([m.velocity, euler_rate_matrix_inverse(m.attitude) @ m.body_rate, m.joint_rate])
    return q_hat, qd_hat, EstimatorState(q_hat, qd_hat, state.cov, jnp.ones((), bool))


# --- analytic steady states (NumPy / SciPy), for tests and sizing ------------------------


def cv_steady_state(period, accel_noise, position_variance, velocity_variance=None):
    """(prior P, posterior P, gain K) of a constant-velocity axis measured every period.

    Solves the filter DARE with scipy; ``velocity_variance`` None: position measured only.
    K is (2, 1) or (2, 2) (columns: position, velocity measurement).
    """
    import scipy.linalg  # on first use: 0.4 s of every command's start otherwise

    F, Q, H, R = _cv_matrices(period, accel_noise, position_variance, velocity_variance)
    prior = scipy.linalg.solve_discrete_are(F.T, H.T, Q, R)
    gain = prior @ H.T @ np.linalg.inv(H @ prior @ H.T + R)
    return prior, (np.eye(2) - gain @ H) @ prior, gain


def steady_state_error_covariance(
    period, accel_noise, position_variance, velocity_variance=None, truth_accel_noise=0.0
):
    """(2, 2) a posteriori error covariance of the steady constant-velocity filter on a truth
    driven by white acceleration of density ``truth_accel_noise`` (0: constant velocity).

    e_k = (I - K H)(F e_{k-1} - w_k) + K n_k, so Sigma solves the discrete Lyapunov equation
    Sigma = A Sigma A^T + (I - K H) Q_t (I - K H)^T + K R K^T with A = (I - K H) F. With
    ``truth_accel_noise == accel_noise`` it is the filter's own posterior P.
    """
    F, _, H, R = _cv_matrices(period, accel_noise, position_variance, velocity_variance)
    _, _, gain = cv_steady_state(period, accel_noise, position_variance, velocity_variance)
    Q_t = _cv_matrices(period, truth_accel_noise, position_variance, velocity_variance)[1]
    closed = np.eye(2) - gain @ H
    import scipy.linalg  # on first use, as in cv_steady_state

    return scipy.linalg.solve_discrete_lyapunov(closed @ F, closed @ Q_t @ closed.T + gain @ R @ gain.T)


def rate_driven_steady_state(period, rate_variance, angle_variance):
    """(prior, posterior, gain) of a rate-driven axis whose rate noise is white with
    ``rate_variance`` per sample and whose angle is measured every period; the filter's
    model is then exact, so the posterior is also its error variance."""
    w = period**2 * rate_variance
    prior = 0.5 * (w + np.sqrt(w * w + 4.0 * w * angle_variance))
    gain = prior / (prior + angle_variance)
    return prior, (1.0 - gain) * prior, gain


def _cv_matrices(period, accel_noise, position_variance, velocity_variance):
    h = float(period)
    F = np.array([[1.0, h], [0.0, 1.0]])
    Q = accel_noise * np.array([[h**3 / 3.0, h**2 / 2.0], [h**2 / 2.0, h]])
    if velocity_variance is None:
        return F, Q, np.array([[1.0, 0.0]]), np.array([[position_variance]])
    return F, Q, np.eye(2), np.diag([position_variance, velocity_variance])

