"""Reference trajectories and disturbances as sums of sinusoids, with analytic derivatives.

Every channel c is  x_c(t) = offset_c + sum_k amplitude_ck * sin(omega_ck t + phase_ck),
so any time derivative is exact: d^j/dt^j sin(w t + f) = w^j sin(w t + f + j pi/2).
A :class:`Sinusoids` is a pytree, so references and disturbances can be randomised and
vmapped like physical parameters.

A reference may also follow data: a :class:`Reference` is a :class:`Sinusoids` plus an
interpolating :class:`~rise_jax.scenarios.splines.Spline` (channel by channel, the sum), with the
same ``derivatives(t, order)`` and ``__call__``. Code that only evaluates a reference
takes either type; code that reads ``offset`` / ``amplitude`` needs a plain Sinusoids.
Scenario files without waypoints give a plain Sinusoids (rise_jax.scenarios.scenario_file).

Reference channels (4 + n): [x, y, z, yaw, joint1..jointn]; x, y, z are the desired
position of the whole system's CoM (eq. (7) tracks p_c). Disturbance channels (6 + n)
are a generalised force in q coordinates: [x, y, z, roll, pitch, yaw, joint1..jointn].
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from rise_jax.scenarios.splines import Spline


class Sinusoids(NamedTuple):
    """C channels of K sinusoids each (unused terms have amplitude 0)."""

    offset: jnp.ndarray  # (C,)
    amplitude: jnp.ndarray  # (C, K)
    omega: jnp.ndarray  # (C, K) rad/s
    phase: jnp.ndarray  # (C, K) rad

    def derivatives(self, t, order: int = 2):
        """[x(t), x'(t), ..., x^(order)(t)], each (C,)."""
        arg = self.omega * t + self.phase
        out = []
        for j in range(order + 1):
            value = jnp.sum(self.amplitude * self.omega**j * jnp.sin(arg + j * math.pi / 2), axis=-1)
            out.append(value + self.offset if j == 0 else value)
        return out

    def __call__(self, t):
        return self.derivatives(t, order=0)[0]


def sinusoids(channels: list[list[tuple[float, float, float]]], offsets=None, dtype=None) -> Sinusoids:
    """Build from per-channel lists of (amplitude, omega, phase); pads to a common K."""
    n_terms = max([len(c) for c in channels] + [1])
    table = np.zeros((len(channels), n_terms, 3))
    for i, terms in enumerate(channels):
        for k, term in enumerate(terms):
            table[i, k] = term
    offsets = np.zeros(len(channels)) if offsets is None else np.asarray(offsets, dtype=np.float64)
    return Sinusoids(
        offset=jnp.asarray(offsets, dtype),
        amplitude=jnp.asarray(table[:, :, 0], dtype),
        omega=jnp.asarray(table[:, :, 1], dtype),
        phase=jnp.asarray(table[:, :, 2], dtype),
    )


class Reference(NamedTuple):
    """A reference that is partly sinusoids and partly a spline through data: their sum.

    Both parts have the same C channels (a scenario file gives each channel to one part,
    the other is zero there). A pytree like Sinusoids: two References with the same table shapes stack and
    vmap (a scenario batch cannot mix a Reference with a plain Sinusoids).
    """

    sinusoids: Sinusoids  # (C,) channels
    spline: Spline  # (C,) channels

    def derivatives(self, t, order: int = 2):
        """[x(t), x'(t), ..., x^(order)(t)], each (C,)."""
        waves = self.sinusoids.derivatives(t, order)
        data = self.spline.derivatives(t, order)
        return [a + b for a, b in zip(waves, data)]

    def __call__(self, t):
        return self.derivatives(t, order=0)[0]


class Scenario(NamedTuple):
    """What a rollout tracks and what disturbs it (a pytree; the horizon is a setting)."""

    reference: Sinusoids | Reference  # 4 + n channels: CoM x, y, z, yaw, joints
    disturbance: Sinusoids  # 6 + n channels: generalised force in q coordinates


def reference_channel_names(n_joints: int) -> list[str]:
    return ["x", "y", "z", "yaw"] + [f"joint{i + 1}" for i in range(n_joints)]


def disturbance_channel_names(n_joints: int) -> list[str]:
    return ["x", "y", "z", "roll", "pitch", "yaw"] + [f"joint{i + 1}" for i in range(n_joints)]


PAPER_OMEGA = math.pi / 5.0  # rad/s, every signal of section V has period 10 s
_COS = math.pi / 2.0  # cos(x) = sin(x + pi/2)


def paper_scenario(number: int, n_joints: int = 2, disturbance: bool = True, dtype=None) -> Scenario:
    """Section V's scenarios 1 (regulation) and 2 (unit circle), with its disturbance.

    theta_d = [pi/4 cos(pi t/5); pi/4 sin(pi t/5)] on the first two joints (further joints
    of another arm are held at 0); yaw_d = 0. Delta = [sin; cos; 1; 0.1 sin(pi t/5)
    [1; 1; 1; 0.1 ...]] (the 0.1 repeated for every joint).
    """
    if number not in (1, 2):
        raise ValueError(f"paper scenario must be 1 or 2, got {number}")
    w = PAPER_OMEGA
    joint_terms = [[(math.pi / 4, w, _COS)], [(math.pi / 4, w, 0.0)]]
    joints = [joint_terms[i] if i < 2 else [] for i in range(n_joints)]
    if number == 1:
        position = [[], [], []]
    else:
        position = [[(1.0, w, _COS)], [(1.0, w, 0.0)], []]
    reference = sinusoids(position + [[]] + joints, dtype=dtype)
    if disturbance:
        channels = [[(1.0, w, 0.0)], [(1.0, w, _COS)], []]
        channels += [[(0.1, w, 0.0)]] * 3 + [[(0.01, w, 0.0)]] * n_joints
        offsets = np.zeros(6 + n_joints)
        offsets[2] = 1.0
        dist = sinusoids(channels, offsets, dtype=dtype)
    else:
        dist = sinusoids([[]] * (6 + n_joints), dtype=dtype)
    return Scenario(reference=reference, disturbance=dist)
