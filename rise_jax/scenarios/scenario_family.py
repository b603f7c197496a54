"""Scenario families: ranges instead of values, so every draw gets its own trajectory.

A family file is a scenario file (:mod:`rise_jax.scenarios.scenario_file`) in which any number may
be a range ``[low, high]``, sampled uniformly and independently per draw; a channel may
also cap its peak speed and acceleration::

    duration = 15.0

    [reference.x]
    offset = [-0.2, 0.2]                          # m
    terms = [ { amplitude = [0.5, 1.0], omega = [0.5, 0.8], phase = [0.0, 6.283185307179586] } ]
    max_speed = 1.0                               # m/s: amplitudes scaled down to keep sum |A| w <= this
    max_acceleration = 1.0                        # m/s^2: and sum |A| w^2 <= this

    [disturbance.z]
    offset = [0.5, 1.5]                           # N

``sum |A| w`` bounds the channel's speed at every time (it is reached when the terms'
phases align), so the caps hold for every sampled trajectory, not on average. A plain
scenario file is a family whose ranges are all points. Draw ``i`` of a family depends
only on ``(key, i)``, like the plant draws of :mod:`rise_jax.batch.uncertainty`.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.robot.field_bounds import MAX_FREQUENCY_HZ
from rise_jax.scenarios.references import PAPER_OMEGA, Scenario, Sinusoids, disturbance_channel_names, reference_channel_names
from rise_jax.scenarios.inverse_kinematics import DEFAULT_STEP, DEFAULT_TOLERANCE, ik_grid, joint_reference, solve_ik_batch
from rise_jax.scenarios.splines import Spline
from rise_jax.files.textfiles import finite_number as _number
from rise_jax.files.textfiles import read_toml
from rise_jax.scenarios.tool_family import Rejections, ToolFamily, parse_tool_family, path_breaks, path_end, sample_tool_paths
from rise_jax.scenarios.tool_family import parse_range as _range

_TOP_KEYS = ("duration", "reference", "disturbance", "end_effector")
_CHANNEL_KEYS = ("offset", "terms", "max_speed", "max_acceleration")
_TERM_KEYS = ("amplitude", "omega", "frequency_hz", "phase")
TWO_PI = 2.0 * math.pi


class SinusoidRanges(NamedTuple):
    """Uniform ranges of a :class:`~rise_jax.scenarios.references.Sinusoids`, with per-channel caps."""

    low: Sinusoids
    high: Sinusoids
    max_speed: np.ndarray  # (C,) inf where uncapped
    max_acceleration: np.ndarray  # (C,)


class ScenarioFamily(NamedTuple):
    reference: SinusoidRanges
    disturbance: SinusoidRanges
    duration: float | None  # s, None when the file gives none
    source: str
    # The tool's path with ranges (rise_jax.scenarios.tool_family): the joints of every draw come
    # from inverse kinematics, and sampling needs the arm (:func:`sample_family`).
    end_effector: ToolFamily | None = None


def load_family(path, n_joints: int) -> ScenarioFamily:
    """Read and validate a family file; one ``ValueError`` naming file, channel and field."""
    return parse_family(read_toml(path, "scenario family"), n_joints, source=str(path))


def parse_family(doc: dict, n_joints: int, source: str = "<family>") -> ScenarioFamily:
    def fail(where, field, msg):
        raise ValueError(f"{source}: {where}: field '{field}': {msg}")

    if not isinstance(doc, dict):
        raise ValueError(f"{source}: a family is a table of 'duration', [reference], [disturbance]")
    for key in doc:
        if key not in _TOP_KEYS:
            fail("top level", key, "unknown key; the top level has only 'duration', [reference], [disturbance], "
                 "[end_effector]")  # fmt: skip
    duration = None
    if "duration" in doc:
        duration = _number(doc["duration"], lambda m: fail("top level", "duration", m))
        if not duration > 0:
            fail("top level", "duration", f"must be > 0 (seconds), got {duration:g}")
    names = {"reference": reference_channel_names(n_joints), "disturbance": disturbance_channel_names(n_joints)}
    groups = {g: _parse_group(doc.get(g, {}), g, channels, fail) for g, channels in names.items()}
    tool = None
    if "end_effector" in doc:
        tool = parse_tool_family(doc["end_effector"], n_joints, fail)
        joints = [c for c in doc.get("reference", {}) if c.startswith("joint")]
        if joints:
            fail(f"reference.{joints[0]}", joints[0], "the joints come from [end_effector] (inverse kinematics); remove it")
        if n_joints == 0:
            fail("top level", "end_effector", "the model has no joints to place the tool with")
        if duration is None:
            duration = path_end(tool)
        if duration is None:
            fail("top level", "duration", "a family with [end_effector.circle] needs a duration (s)")
    return ScenarioFamily(groups["reference"], groups["disturbance"], duration, source, tool)


def _parse_group(table, group, names, fail) -> SinusoidRanges:
    if not isinstance(table, dict):
        fail("top level", group, f"must be a table of channels ([{group}.<channel>])")
    offsets = [(0.0, 0.0)] * len(names)
    channels: list[list] = [[] for _ in names]
    speed = np.full(len(names), np.inf)
    accel = np.full(len(names), np.inf)
    for channel, spec in table.items():
        where = f"{group}.{channel}"
        if channel not in names:
            fail(group, channel, f"unknown {group} channel; the channels are {', '.join(names)}")
        if not isinstance(spec, dict):
            fail(where, channel, "must be a table with 'offset', 'terms', 'max_speed', 'max_acceleration'")
        for key in spec:
            if key not in _CHANNEL_KEYS:
                fail(where, key, f"unknown key; a channel has only {', '.join(_CHANNEL_KEYS)}")
        i = names.index(channel)
        if "offset" in spec:
            offsets[i] = _range(spec["offset"], where, "offset", fail)
        for cap, values in (("max_speed", speed), ("max_acceleration", accel)):
            if cap in spec:
                values[i] = _number(spec[cap], lambda m, cap=cap: fail(where, cap, m))
                if not values[i] > 0:
                    fail(where, cap, f"must be > 0, got {values[i]:g}")
        terms = spec.get("terms", [])
        if not isinstance(terms, list):
            fail(where, "terms", "must be a list of tables { amplitude = ..., omega = ... }")
        channels[i] = [_parse_term(t, f"{where}, term {k}", fail) for k, t in enumerate(terms, start=1)]
    n_terms = max([len(c) for c in channels] + [1])
    table_low = np.zeros((len(names), n_terms, 3))
    table_high = np.zeros((len(names), n_terms, 3))
    for i, terms in enumerate(channels):
        for k, (amplitude, omega, phase) in enumerate(terms):
            table_low[i, k] = amplitude[0], omega[0], phase[0]
            table_high[i, k] = amplitude[1], omega[1], phase[1]
    low = np.array([o[0] for o in offsets])
    high = np.array([o[1] for o in offsets])

    def sinusoids(offset, table):
        return Sinusoids(offset, table[:, :, 0], table[:, :, 1], table[:, :, 2])

    return SinusoidRanges(sinusoids(low, table_low), sinusoids(high, table_high), speed, accel)


def _parse_term(term, where, fail):
    if not isinstance(term, dict):
        fail(where, "terms", "each term must be a table { amplitude = ..., omega = ... }")
    for key in term:
        if key not in _TERM_KEYS:
            fail(where, key, "unknown key; a term has amplitude, omega or frequency_hz, and phase")
    if "amplitude" not in term:
        fail(where, "amplitude", "missing; every term needs an amplitude (a number or [low, high])")
    amplitude = _range(term["amplitude"], where, "amplitude", fail)
    if ("omega" in term) == ("frequency_hz" in term):
        fail(where, "omega", "give exactly one of 'omega' (rad/s) or 'frequency_hz' (Hz)")
    field = "omega" if "omega" in term else "frequency_hz"
    omega = _range(term[field], where, field, fail)
    if omega[0] < 0:
        fail(where, field, f"must be >= 0, got {omega[0]:g}")
    if field == "frequency_hz":
        if omega[1] > MAX_FREQUENCY_HZ:
            fail(where, field, f"must be at most {MAX_FREQUENCY_HZ:.4g} Hz (so that omega = 2 pi frequency_hz is "
                 f"finite), got {omega[1]:g}")  # fmt: skip
        omega = (TWO_PI * omega[0], TWO_PI * omega[1])
    phase = _range(term.get("phase", 0.0), where, "phase", fail)
    return amplitude, omega, phase


def _sample(ranges: SinusoidRanges, key, dtype) -> Sinusoids:
    low, high = ranges.low, ranges.high
    keys = jax.random.split(key, 4)
    parts = []
    for k, a, b in zip(keys, low, high):
        a, b = jnp.asarray(a, dtype), jnp.asarray(b, dtype)
        parts.append(a + (b - a) * jax.random.uniform(k, a.shape, dtype))
    drawn = Sinusoids(*parts)
    # One factor per channel scales its amplitudes so that both caps hold.
    speed = jnp.sum(jnp.abs(drawn.amplitude) * drawn.omega, axis=-1)
    accel = jnp.sum(jnp.abs(drawn.amplitude) * drawn.omega**2, axis=-1)
    tiny = jnp.finfo(dtype).tiny
    factor = jnp.minimum(
        1.0,
        jnp.minimum(jnp.asarray(ranges.max_speed, dtype) / jnp.maximum(speed, tiny),
                    jnp.asarray(ranges.max_acceleration, dtype) / jnp.maximum(accel, tiny)),
    )  # fmt: skip
    return drawn._replace(amplitude=drawn.amplitude * factor[:, None])


def sample_scenario(family: ScenarioFamily, key, index, dtype=jnp.float64) -> Scenario:
    """Draw ``index`` of the family (depends only on ``key`` and ``index``)."""
    return _sample_at(family, jax.random.fold_in(key, index), dtype)


def sample_scenarios(family: ScenarioFamily, key, indices, dtype=jnp.float64) -> Scenario:
    """A batch of scenarios (leading axis = ``indices``), e.g. to vmap a rollout over.

    A family with ``[end_effector]`` needs the arm: use :func:`sample_family`."""
    if family.end_effector is not None:
        raise ValueError(f"{family.source}: a family with [end_effector] is sampled with the arm (sample_family)")
    return jax.vmap(lambda i: sample_scenario(family, key, i, dtype))(jnp.asarray(indices))


MAX_CANDIDATES = 32  # candidate keys tried per draw of an [end_effector] family before giving up


def sample_family(family: ScenarioFamily, key, indices, model, nominal, dtype=jnp.float64) -> tuple[Scenario, Rejections]:
    """A batch of scenarios of any family, and the tool paths rejected on the way.

    Without ``[end_effector]`` this is :func:`sample_scenarios` (nothing is rejected).
    With it, draw i tries candidates c = 0, 1, ... (candidate 0 is :func:`sample_scenario`'s
    key; later ones fold c in): each candidate's CoM reference, disturbance and tool path are
    sampled, the joints solved by inverse kinematics (one ``vmap`` over the pending draws on
    one grid over [0, duration]), and the first candidate whose tool stays within the IK
    tolerance with finite joint velocities is draw i. Depends only on (key, i).

    Raises:
        ValueError: some draw found no followable tool path in :data:`MAX_CANDIDATES` candidates.
    """
    indices = np.asarray(indices)
    if family.end_effector is None:
        return sample_scenarios(family, key, indices, dtype), Rejections(candidates=int(indices.size))
    tool = family.end_effector
    breaks = path_breaks(tool)
    marker = None if breaks is None else Spline(jnp.asarray(breaks), jnp.zeros((3, breaks.size - 1, 1)))
    times = ik_grid(0.0, family.duration, DEFAULT_STEP, *([] if marker is None else [marker]))
    chosen: list = [None] * indices.size
    pending = np.arange(indices.size)
    reach = singular = tried = 0
    for candidate in range(MAX_CANDIDATES):
        scenarios, derivs, residual = _candidates(family, model, nominal, key, indices[pending], candidate, times, dtype)
        far = ~np.all(residual <= DEFAULT_TOLERANCE, axis=1)
        broken = ~far & ~np.all(np.isfinite(derivs), axis=(1, 2, 3))
        reach, singular, tried = reach + int(far.sum()), singular + int(broken.sum()), tried + pending.size
        for j in np.flatnonzero(~(far | broken)):
            one = jax.tree.map(lambda x, j=j: x[j], scenarios)
            reference = joint_reference(one.reference, times, derivs[j])
            chosen[pending[j]] = Scenario(reference, one.disturbance)
        pending = pending[far | broken]
        if pending.size == 0:
            batch = jax.tree.map(lambda *leaves: jnp.asarray(np.stack(leaves), dtype), *chosen)
            return batch, Rejections(reach, singular, tried)
    rejected = Rejections(reach, singular, tried)
    raise ValueError(
        f"{family.source}: [end_effector]: {pending.size} draw(s) found no tool path the arm can follow in "
        f"{MAX_CANDIDATES} candidates ({rejected.describe()}); bring the points or the circle within the arm's "
        "reach of the CoM reference, or narrow their ranges"
    )


@jax.jit
def _candidate_keys(key, indices, candidate):
    """Candidate ``candidate`` of every draw in ``indices``; candidate 0 is :func:`sample_scenario`'s key.

    ``candidate`` is traced: one compiled program serves every round of :func:`sample_family`.
    """

    def one(index):
        k = jax.random.fold_in(key, index)
        later = lambda: jax.random.fold_in(jax.random.fold_in(k, 0x7EE), candidate)  # noqa: E731
        return jax.lax.cond(candidate == 0, lambda: k, later)

    return jax.vmap(one)(indices)


@jax.jit
def _tool_keys(keys):
    return jax.vmap(lambda k: jax.random.fold_in(k, 3))(keys)


@partial(jax.jit, static_argnums=3)
def _sample_batch(reference: SinusoidRanges, disturbance: SinusoidRanges, keys, dtype) -> Scenario:
    family = ScenarioFamily(reference, disturbance, None, "")
    return jax.vmap(lambda k: _sample_at(family, k, dtype))(keys)


def _sample_at(family: ScenarioFamily, k, dtype) -> Scenario:
    k_ref, k_dist = jax.random.split(k)
    return Scenario(_sample(family.reference, k_ref, dtype), _sample(family.disturbance, k_dist, dtype))


IK_CHUNK = 32  # draws per inverse-kinematics program: one compiled size for every batch and round


def _candidates(family, model, nominal, key, indices, candidate, times, dtype):
    """(scenarios, IK derivatives (D, r + 1, N, n), residual (D, N)) of one candidate of
    every draw in ``indices``, as numpy; in chunks of :data:`IK_CHUNK` draws (the last
    one padded), so every batch size and every round runs the same compiled programs."""
    tool = family.end_effector
    parts = []
    for start in range(0, indices.size, IK_CHUNK):
        chunk = np.resize(indices[start : start + IK_CHUNK], IK_CHUNK)
        keys = _candidate_keys(key, jnp.asarray(chunk), candidate)
        scenarios = _sample_batch(family.reference, family.disturbance, keys, dtype)
        paths = sample_tool_paths(tool, _tool_keys(keys), jnp.float64)
        references = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), scenarios.reference)
        derivs, residual = solve_ik_batch(model, nominal, paths, references, times, tool.theta0)
        size = min(IK_CHUNK, indices.size - start)
        parts.append(jax.tree.map(lambda x, size=size: np.asarray(x)[:size], (scenarios, derivs, residual)))
    return jax.tree.map(lambda *leaves: np.concatenate(leaves), *parts)


def default_family(n_joints: int = 2) -> ScenarioFamily:
    """Circles and figure-eights at the paper's speeds, the paper's joint motion and disturbance.

    x = A_x sin(w t + f_x); y = A_y1 sin(w t + f_y) + A_y2 sin(2 w t + f_2) with w = pi/5 rad/s,
    A_x in [0.5, 1] m, A_y1 in [0, 1] m, A_y2 in [0, 0.5] m and free phases: A_y2 = 0 with
    f_y - f_x = pi/2 is the paper's circle, A_y1 = 0 a figure-eight. z = A_z sin(w t + f_z),
    A_z in [0, 0.1] m; yaw up to 0.3 rad at 0.05 Hz; joints pi/4 (+-20 %) at w with free
    phases; peak CoM speed <= 1 m/s and acceleration <= 1 m/s^2 per axis. The
    disturbance is the paper's (section V) with amplitudes in [0.5, 1.5] x its own.
    """
    w = PAPER_OMEGA
    doc = {
        "reference": {
            "x": {"terms": [{"amplitude": [0.5, 1.0], "omega": w, "phase": [0.0, TWO_PI]}],
                  "max_speed": 1.0, "max_acceleration": 1.0},
            "y": {"terms": [{"amplitude": [0.0, 1.0], "omega": w, "phase": [0.0, TWO_PI]},
                            {"amplitude": [0.0, 0.5], "omega": 2 * w, "phase": [0.0, TWO_PI]}],
                  "max_speed": 1.0, "max_acceleration": 1.0},
            "z": {"terms": [{"amplitude": [0.0, 0.1], "omega": w, "phase": [0.0, TWO_PI]}]},
            "yaw": {"terms": [{"amplitude": [0.0, 0.3], "frequency_hz": 0.05, "phase": [0.0, TWO_PI]}]},
        },
        "disturbance": {
            "x": {"terms": [{"amplitude": [0.5, 1.5], "omega": w}]},
            "y": {"terms": [{"amplitude": [0.5, 1.5], "omega": w, "phase": math.pi / 2}]},
            "z": {"offset": [0.5, 1.5]},
            **{c: {"terms": [{"amplitude": [0.05, 0.15], "omega": w}]} for c in ("roll", "pitch", "yaw")},
        },
    }  # fmt: skip
    for j in range(min(n_joints, 2)):
        doc["reference"][f"joint{j + 1}"] = {
            "terms": [{"amplitude": [0.8 * math.pi / 4, 1.2 * math.pi / 4], "omega": w, "phase": [0.0, TWO_PI]}]
        }
    for j in range(n_joints):
        doc["disturbance"][f"joint{j + 1}"] = {"terms": [{"amplitude": [0.005, 0.015], "omega": w}]}
    return parse_family(doc, n_joints, source="default family")
