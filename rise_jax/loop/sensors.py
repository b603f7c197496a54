"""The vehicle's sensors: what reaches the estimator of the true state, once per control period.

Six channels, in :data:`CHANNELS` order:

===============  ====  ==============================================================
channel          size  measures
===============  ====  ==============================================================
``position``     3     base position p (m, world), e.g. motion capture
``attitude``     3     ZYX Euler angles phi (rad), a motion-capture orientation
``velocity``     3     base velocity p' (m/s, world)
``body_rate``    3     body angular rate omega_b = Q(phi) phi' (rad/s, body frame): a
                       gyro measures the body rate, not the Euler-angle rates
``joint``        n     joint angles theta (rad), encoders
``joint_rate``   n     joint rates theta' (rad/s)
===============  ====  ==============================================================

Each channel, at every control step k (period h):

1. **Sample** when its clock ticks: at k = 0 and whenever floor(k h f) > floor((k - 1) h f)
   for its rate f (a rate of 1/h or more samples every period). A sample is the true value
   plus noise sigma N(0, 1), quantized to a multiple of its step; between samples the last
   one is held. Attitude noise is added to the Euler angles: a small-angle model of an
   orientation error, adequate for the sub-degree errors of motion capture.
2. **Delay**: the held value and a flag saying whether it is new enter a delay line of
   ``max_latency + 1`` entries, newest first.
3. **Deliver** the entry ``latency`` periods old: its value and its fresh flag.

Channels a vehicle lacks (not in :attr:`SensorConfig.channels`) deliver zeros, never fresh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.physics.kinematics import euler_rate_matrix

CHANNELS = ("position", "attitude", "velocity", "body_rate", "joint", "joint_rate")


class ChannelParams(NamedTuple):
    """One channel's traced parameters (a Monte Carlo may draw them per draw)."""

    noise: jnp.ndarray  # () standard deviation of one sample, channel units
    rate: jnp.ndarray  # () Hz, sample rate; >= 1/period: a new sample every control period
    latency: jnp.ndarray  # () int32, control periods from sampling to the estimator (0 .. max_latency)
    quantization: jnp.ndarray  # () step in channel units, 0: none (encoders: 2 pi / 2^bits)


class SensorParams(NamedTuple):
    """One :class:`ChannelParams` per channel, named as :data:`CHANNELS`."""

    position: ChannelParams
    attitude: ChannelParams
    velocity: ChannelParams
    body_rate: ChannelParams
    joint: ChannelParams
    joint_rate: ChannelParams


class Measurement(NamedTuple):
    """What the estimator receives at one control step (the delivered, delayed samples)."""

    position: jnp.ndarray  # (3,) m, world
    attitude: jnp.ndarray  # (3,) rad, ZYX Euler angles
    velocity: jnp.ndarray  # (3,) m/s, world
    body_rate: jnp.ndarray  # (3,) rad/s, body frame
    joint: jnp.ndarray  # (n,) rad
    joint_rate: jnp.ndarray  # (n,) rad/s
    fresh: jnp.ndarray  # (6,) bool: channel delivered a new sample this control period (after its latency)


class SensorState(NamedTuple):
    """All channels concatenated in :data:`CHANNELS` order (D = 12 + 2 n entries)."""

    held: jnp.ndarray  # (D,) the last sample of every channel, channel units
    line: jnp.ndarray  # (max_latency + 1, D) delay line of held values, newest first
    line_fresh: jnp.ndarray  # (max_latency + 1, 6) bool, their fresh flags


@dataclass(frozen=True)
class SensorConfig:
    """Static sensor configuration (hashable; resolved before tracing)."""

    channels: tuple[str, ...] = CHANNELS  # the channels the vehicle has (the estimator uses only these)
    max_latency: int = 0  # delay-line length - 1 (a static shape); every params latency <= this

    def __post_init__(self):
        unknown = [c for c in self.channels if c not in CHANNELS]
        if unknown:
            raise ValueError(f"unknown sensor channel(s) {unknown}; the channels are {list(CHANNELS)}")
        if len(set(self.channels)) != len(self.channels):
            raise ValueError(f"sensor channels repeat: {list(self.channels)}")
        if int(self.max_latency) != self.max_latency or self.max_latency < 0:
            raise ValueError(f"max_latency must be a non-negative integer, got {self.max_latency}")
        # Canonical order, so two configs with the same channels are the same static key.
        object.__setattr__(self, "channels", tuple(c for c in CHANNELS if c in self.channels))
        object.__setattr__(self, "max_latency", int(self.max_latency))


def sensor_params(dtype=jnp.float64, **per_channel) -> SensorParams:
    """Sensor parameters from per-channel settings; unset fields: noise 0, rate inf, latency 0, quantization 0.

    Example: ``sensor_params(position=dict(noise=5e-4, rate=120.0, latency=5),
    joint=dict(quantization=2 * np.pi / 2**12))``.
    """
    unknown = set(per_channel) - set(CHANNELS)
    if unknown:
        raise ValueError(f"unknown sensor channel(s) {sorted(unknown)}; the channels are {list(CHANNELS)}")
    dtype = jax.dtypes.canonicalize_dtype(dtype)  # float32 where x64 is off, without a warning
    out = {}
    for channel in CHANNELS:
        values = dict(noise=0.0, rate=math.inf, latency=0, quantization=0.0)
        given = dict(per_channel.get(channel, {}))
        bad = set(given) - set(values)
        if bad:
            raise ValueError(f"sensor channel {channel!r} has no setting(s) {sorted(bad)}; use {sorted(values)}")
        values.update(given)
        for name, ok, what in (
            ("noise", lambda v: v >= 0, ">= 0"),
            ("quantization", lambda v: v >= 0, ">= 0"),
            ("rate", lambda v: v > 0, "positive (Hz)"),
            ("latency", lambda v: v >= 0, ">= 0 control periods"),
        ):
            # Values drawn inside a trace (a Monte Carlo's vmap) cannot be checked here.
            if not isinstance(values[name], jax.core.Tracer) and not np.all(ok(np.asarray(values[name]))):
                raise ValueError(f"sensor channel {channel!r}: {name} must be {what}, got {values[name]}")
        out[channel] = ChannelParams(
            noise=jnp.asarray(values["noise"], dtype),
            rate=jnp.asarray(values["rate"], dtype),
            latency=jnp.asarray(values["latency"], jnp.int32),
            quantization=jnp.asarray(values["quantization"], dtype),
        )
    return SensorParams(**out)


def samples_at(k, rate, period: float, dtype):
    """bool, shaped like ``rate``: a channel of ``rate`` Hz takes a sample at control step ``k``.

    k = 0, or floor(k x) > floor((k - 1) x) with x = min(rate period, 1) samples per period.
    The counts carry a tolerance of a few ulps of k x, so a ratio that is an integer in
    exact arithmetic (250 Hz at 1 ms: a sample every 4th step; 1 kHz: every step) ticks on
    time despite the rounding of x. The clock is not differentiable: the rate enters
    through ``stop_gradient``.
    """
    x = jnp.minimum(jax.lax.stop_gradient(jnp.asarray(rate, dtype)) * period, 1.0)
    kf = jnp.asarray(k).astype(dtype)
    eps = 64 * jnp.finfo(dtype).eps

    def count(j):
        t = j * x
        return jnp.floor(t + eps * jnp.maximum(1.0, jnp.abs(t)))

    return (k == 0) | (count(kf) > count(kf - 1.0))


@jax.custom_jvp
def _straight_through_round(x):
    return jnp.round(x)


@_straight_through_round.defjvp
def _straight_through_round_jvp(primals, tangents):
    # Straight-through estimator: round's true derivative is 0 almost everywhere, which
    # would cut every gradient through a quantized sensor; the identity keeps the
    # sensitivity of the underlying continuous value.
    (x,), (dx,) = primals, tangents
    return jnp.round(x), dx


def quantize(x, step):
    """``step * round(x / step)`` where step > 0 (x itself where step = 0).

    The forward value is the exact quantized value; its derivative w.r.t. x is 1 (a
    straight-through surrogate, so gradients see the signal the quantizer rounds).
    """
    safe = jnp.where(step > 0, step, 1.0)
    return jnp.where(step > 0, safe * _straight_through_round(x / safe), x)


def channel_sizes(n_joints: int) -> tuple[int, ...]:
    """Entries per channel, in :data:`CHANNELS` order."""
    return (3, 3, 3, 3, n_joints, n_joints)


def true_values(q, qd):
    """(D,) the noise-free readings of every channel, concatenated in :data:`CHANNELS` order."""
    phi = q[3:6]
    body_rate = euler_rate_matrix(phi) @ qd[3:6]
    return jnp.concatenate([q[:3], phi, qd[:3], body_rate, q[6:], qd[6:]])


def split_channels(values, n_joints: int):
    """A concatenated (..., D) vector -> a tuple of per-channel arrays along its last axis."""
    bounds = np.cumsum(channel_sizes(n_joints))[:-1].tolist()
    return tuple(jnp.split(values, bounds, axis=-1))


class Sensor(NamedTuple):
    """A sensor suite as an init/step pair (closed over the static model and configuration).

    init(params, q, qd) -> SensorState
    step(params, state, q, qd, k, key) -> (Measurement, SensorState)
    """

    init: Callable
    step: Callable


def make_sensor(model, config: SensorConfig, period: float) -> Sensor:
    """Build the sensor suite of ``config`` for control period ``period`` (s).

    ``init(params, q, qd)``: a sample at t = 0 without noise (quantized), the delay line
    filled with it and flagged not fresh (the estimator starts from the true state).
    ``step(params, state, q, qd, k, key)``: the measurement at control step k (int32
    scalar) of the true state (q, qd); noise from ``jax.random.fold_in(key, k)`` split per
    channel, so a channel's noise does not depend on which others the vehicle has. Latencies
    above ``config.max_latency`` are clipped to it (a traced value cannot raise).
    """
    if not (math.isfinite(period) and period > 0):
        raise ValueError(f"period must be a finite positive number of seconds, got {period}")
    n = model.n_joints
    sizes = channel_sizes(n)
    widest = max(sizes)
    index = np.repeat(np.arange(len(CHANNELS)), sizes)  # channel of each entry
    present = np.array([c in config.channels for c in CHANNELS])
    present_entries = present[index]
    depth = config.max_latency + 1

    def per_entry(params, field):
        return jnp.stack([getattr(getattr(params, c), field) for c in CHANNELS])[index]

    def init(params, q, qd):
        value = true_values(q, qd)
        value = quantize(value, per_entry(params, "quantization").astype(value.dtype))
        return SensorState(
            held=value,
            line=jnp.broadcast_to(value, (depth, value.shape[0])),
            line_fresh=jnp.zeros((depth, len(CHANNELS)), bool),
        )

    def step(params, state, q, qd, k, key):
        truth = true_values(q, qd)
        dtype = truth.dtype
        # One key per channel, its draws batched into one (6, widest) block: one random-bits
        # kernel instead of six (and about half the compiled program).
        keys = jax.random.split(jax.random.fold_in(key, k), len(CHANNELS))
        block = jax.vmap(lambda kc: jax.random.normal(kc, (widest,), dtype))(keys)
        unit = jnp.concatenate([block[c, : sizes[c]] for c in range(len(CHANNELS))])
        sample = truth + per_entry(params, "noise").astype(dtype) * unit
        sample = quantize(sample, per_entry(params, "quantization").astype(dtype))
        ticks = samples_at(k, jnp.stack([getattr(params, c).rate for c in CHANNELS]), period, dtype)
        held = jnp.where(ticks[index], sample, state.held)
        line = jnp.concatenate([held[None], state.line[:-1]])
        line_fresh = jnp.concatenate([ticks[None], state.line_fresh[:-1]])
        latency = jnp.clip(jnp.stack([getattr(params, c).latency for c in CHANNELS]), 0, depth - 1)
        delivered = jnp.take_along_axis(line, latency[index][None], axis=0)[0]
        fresh = jnp.take_along_axis(line_fresh, latency[None], axis=0)[0] & present
        delivered = jnp.where(present_entries, delivered, 0.0)
        measurement = Measurement(*split_channels(delivered, n), fresh=fresh)
        return measurement, SensorState(held, line, line_fresh)

    return Sensor(init, step)

