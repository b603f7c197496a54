"""Tool paths with ranges: the ``[end_effector]`` table of a scenario family.

In a family file (:mod:`rise_jax.scenarios.scenario_family`) the tool's world path may be given
instead of joint channels, with ranges sampled per draw; the joints of every draw then
come from inverse kinematics (:mod:`rise_jax.scenarios.inverse_kinematics`). Two forms:

**Waypoints through named points** (pick and place: several waypoints share one random
point, so the approach, the grasp and the lift are at the same sampled pick)::

    [end_effector]
    theta0 = [0.0, -0.9, -0.6]      # optional, rad: the first IK solve's start
    interpolation = "stop"          # optional: "smooth" (default), "stop" or "monotone"

    [end_effector.points]           # m, world frame; each coordinate a number or [low, high]
    home  = [0.20, 0.0, -0.30]
    pick  = [[0.15, 0.22], [-0.15, -0.05], [-0.42, -0.38]]
    place = [[0.15, 0.22], [0.05, 0.15], [-0.42, -0.38]]

    [end_effector.waypoints]
    t     = [0.0,    1.0,    2.5,    3.5,    5.0,    7.0,     8.5,     10.0]
    at    = ["home", "pick", "pick", "pick", "pick", "place", "place", "place"]
    above = [0.0,    0.1,    0.0,    0.0,    0.1,    0.1,     0.0,     0.0]   # optional, m added to z

or with ``x``, ``y``, ``z`` lists in ``[end_effector.waypoints]`` (each entry a number or
a range, sampled independently) instead of ``at``. The waypoint times are fixed: every
draw shares one IK grid, so the draws stack into one batch.

**A circle** (centre, radius, speed, phase)::

    [end_effector.circle]
    centre = [[0.15, 0.2], 0.0, [-0.4, -0.3]]   # m
    radius = [0.02, 0.05]                       # m
    omega = [0.5, 1.0]                          # rad/s (or frequency_hz)
    phase = [0.0, 6.283185307179586]            # rad, optional
    normal = "z"                                # optional: the circle lies in the plane normal to x, y or z

Ranges are uniform and independent; draw i depends only on ``(key, i)``. A sampled path
that the arm cannot follow (a point out of reach, or a singular pose where the joint
velocities are not finite) is **rejected at sampling time**: the draw is sampled again
from its next candidate key, and the rejections are counted by reason
(:class:`Rejections`); nothing is clipped. A family whose candidates keep failing is a
``ValueError`` that says how many failed and why.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.files.textfiles import finite_number as _number
from rise_jax.robot.field_bounds import MAX_FREQUENCY_HZ
from rise_jax.scenarios.references import Sinusoids
from rise_jax.scenarios.splines import interpolating_spline

INTERPOLATIONS = ("smooth", "stop", "monotone")
_KEYS = ("theta0", "interpolation", "points", "waypoints", "circle")
_WAYPOINT_KEYS = ("t", "at", "above", "x", "y", "z")
_CIRCLE_KEYS = ("centre", "radius", "omega", "frequency_hz", "phase", "normal")
_AXES = "xyz"


class WaypointRanges(NamedTuple):
    times: np.ndarray  # (W,) s, strictly increasing
    low: np.ndarray  # (P, 3) m: the random points' lower bounds
    high: np.ndarray  # (P, 3)
    point_of: np.ndarray  # (W,) int: the point each waypoint is at
    offset: np.ndarray  # (W, 3) m added to its point (``above`` on z)
    interpolation: str


class CircleRanges(NamedTuple):
    low: np.ndarray  # (6,) centre x, y, z, radius, omega, phase
    high: np.ndarray  # (6,)
    normal: int  # 0, 1, 2: the axis normal to the circle's plane


class ToolFamily(NamedTuple):
    path: WaypointRanges | CircleRanges
    theta0: tuple[float, ...] | None


class Rejections(NamedTuple):
    """Sampled tool paths the arm could not follow, by reason (counts over all candidates)."""

    out_of_reach: int = 0
    singular: int = 0
    candidates: int = 0  # candidates tried in all (accepted + rejected)

    @property
    def total(self) -> int:
        return self.out_of_reach + self.singular

    def describe(self) -> str:
        return (f"{self.total} of {self.candidates} sampled tool paths rejected "
                f"({self.out_of_reach} out of reach, {self.singular} singular)")  # fmt: skip


def parse_range(value, where, field, fail) -> tuple[float, float]:
    """A family number: ``[low, high]`` or one value (a point range); ``fail`` raises."""
    if isinstance(value, list):
        if len(value) != 2:
            fail(where, field, f"a range is [low, high], got {value!r}")
        low, high = (_number(v, lambda m: fail(where, field, m)) for v in value)
        if low > high:
            fail(where, field, f"range [{low:g}, {high:g}] has low > high")
        return low, high
    x = _number(value, lambda m: fail(where, field, m))
    return x, x


def _point(value, where, field, fail) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(value, list) or len(value) != 3:
        fail(where, field, f"a point is [x, y, z] (m), each a number or [low, high]; got {value!r}")
    bounds = [parse_range(v, where, f"{field}[{i}]", fail) for i, v in enumerate(value)]
    return np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])


def parse_tool_family(spec, n_joints: int, fail) -> ToolFamily:
    """The ``[end_effector]`` table of a family file; ``fail(where, field, msg)`` raises."""
    where = "end_effector"
    if not isinstance(spec, dict):
        fail("top level", "end_effector", "must be a table [end_effector] with [end_effector.waypoints] or "
             "[end_effector.circle]")  # fmt: skip
    for key in spec:
        if key not in _KEYS:
            fail(where, key, f"unknown key; [end_effector] has only {', '.join(_KEYS)}")
    if ("waypoints" in spec) == ("circle" in spec):
        fail(where, "waypoints", "give exactly one of [end_effector.waypoints] or [end_effector.circle]")
    theta0 = None
    if "theta0" in spec:
        values = spec["theta0"]
        if not isinstance(values, list) or len(values) != n_joints:
            fail(where, "theta0", f"must be a list of {n_joints} numbers (rad), got {values!r}")
        theta0 = tuple(_number(v, lambda m: fail(where, "theta0", m)) for v in values)
    interpolation = spec.get("interpolation", "smooth")
    if interpolation not in INTERPOLATIONS:
        fail(where, "interpolation", f"must be one of {', '.join(map(repr, INTERPOLATIONS))}, got {interpolation!r}")
    if "circle" in spec:
        if "points" in spec or "interpolation" in spec:
            fail(where, "points" if "points" in spec else "interpolation", "belongs to waypoints, not to a circle")
        return ToolFamily(_parse_circle(spec["circle"], fail), theta0)
    return ToolFamily(_parse_waypoints(spec["waypoints"], spec.get("points"), interpolation, fail), theta0)


def _parse_waypoints(table, points, interpolation, fail) -> WaypointRanges:
    where = "end_effector.waypoints"
    if not isinstance(table, dict):
        fail("end_effector", "waypoints", "must be a table with 't' and 'at' (named points) or 'x', 'y', 'z'")
    for key in table:
        if key not in _WAYPOINT_KEYS:
            fail(where, key, f"unknown key; waypoints have only {', '.join(_WAYPOINT_KEYS)}")
    times = table.get("t")
    if not isinstance(times, list) or len(times) < 2:
        fail(where, "t", f"must be a list of at least 2 times (s), got {times!r}")
    t = np.array([_number(v, lambda m: fail(where, "t", m)) for v in times])
    if np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0)) + 1
        fail(where, "t", f"times must increase strictly; entry {k + 1} ({t[k]:g} s) is not after {t[k - 1]:g} s")
    count = len(t)

    def listed(field):
        value = table[field]
        if not isinstance(value, list) or len(value) != count:
            fail(where, field, f"must be a list of {count} entries, one per time in 't'")
        return value

    offset = np.zeros((count, 3))
    if "above" in table:
        offset[:, 2] = [_number(v, lambda m: fail(where, "above", m)) for v in listed("above")]
    if "at" in table:
        if any(a in table for a in _AXES):
            fail(where, "at", "give 'at' (named points) or 'x', 'y', 'z', not both")
        if not isinstance(points, dict) or not points:
            fail("end_effector", "points", "'at' names points: add [end_effector.points] name = [x, y, z]")
        names = list(points)
        bounds = [_point(points[name], "end_effector.points", name, fail) for name in names]
        point_of = []
        for k, name in enumerate(listed("at")):
            if name not in points:
                fail(where, "at", f"entry {k + 1} names point {name!r}; the points are {', '.join(names)}")
            point_of.append(names.index(name))
        low, high = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
        return WaypointRanges(t, low, high, np.array(point_of), offset, interpolation)
    if points is not None:
        fail("end_effector", "points", "named points are used through waypoints.at; add 'at' or remove the points")
    missing = [a for a in _AXES if a not in table]
    if missing:
        fail(where, missing[0], "missing; give 'at' (named points) or all of 'x', 'y', 'z'")
    bounds = np.array([[parse_range(v, where, f"{a}[{k + 1}]", fail) for k, v in enumerate(listed(a))] for a in _AXES])
    # (3, W, 2) -> one random point per waypoint
    return WaypointRanges(t, bounds[:, :, 0].T, bounds[:, :, 1].T, np.arange(count), offset, interpolation)


def _parse_circle(table, fail) -> CircleRanges:
    where = "end_effector.circle"
    if not isinstance(table, dict):
        fail("end_effector", "circle", "must be a table with centre, radius and omega (or frequency_hz)")
    for key in table:
        if key not in _CIRCLE_KEYS:
            fail(where, key, f"unknown key; a circle has only {', '.join(_CIRCLE_KEYS)}")
    for key in ("centre", "radius"):
        if key not in table:
            fail(where, key, "missing")
    low, high = _point(table["centre"], where, "centre", fail)
    radius = parse_range(table["radius"], where, "radius", fail)
    if radius[0] < 0:
        fail(where, "radius", f"must be >= 0 (m), got {radius[0]:g}")
    if ("omega" in table) == ("frequency_hz" in table):
        fail(where, "omega", "give exactly one of 'omega' (rad/s) or 'frequency_hz' (Hz)")
    field = "omega" if "omega" in table else "frequency_hz"
    omega = parse_range(table[field], where, field, fail)
    if field == "frequency_hz":
        if max(abs(omega[0]), abs(omega[1])) > MAX_FREQUENCY_HZ:
            fail(where, field, f"must be at most {MAX_FREQUENCY_HZ:.4g} Hz in size (so that omega = 2 pi "
                 f"frequency_hz is finite), got [{omega[0]:g}, {omega[1]:g}]")  # fmt: skip
        omega = (2 * np.pi * omega[0], 2 * np.pi * omega[1])
    phase = parse_range(table.get("phase", 0.0), where, "phase", fail)
    normal = table.get("normal", "z")
    if normal not in tuple(_AXES):
        fail(where, "normal", f"must be 'x', 'y' or 'z', got {normal!r}")
    lows = np.concatenate([low, [radius[0], omega[0], phase[0]]])
    highs = np.concatenate([high, [radius[1], omega[1], phase[1]]])
    return CircleRanges(lows, highs, _AXES.index(normal))


def path_breaks(tool: ToolFamily) -> np.ndarray | None:
    """The waypoint times (every draw's spline breakpoints), or None for a circle."""
    return tool.path.times if isinstance(tool.path, WaypointRanges) else None


def path_end(tool: ToolFamily) -> float | None:
    """The last waypoint time, or None for a circle."""
    return float(tool.path.times[-1]) if isinstance(tool.path, WaypointRanges) else None


def sample_tool_paths(tool: ToolFamily, keys, dtype=jnp.float64):
    """One tool path (3 channels, m) per key: a stacked Spline (waypoints) or Sinusoids (circle)."""
    path = tool.path
    if isinstance(path, CircleRanges):
        u = np.asarray(jax.vmap(lambda k: jax.random.uniform(k, (6,), jnp.float64))(keys))
        drawn = path.low + (path.high - path.low) * u  # (D, 6)
        return _circles(drawn, path.normal, dtype)
    u = np.asarray(jax.vmap(lambda k: jax.random.uniform(k, path.low.shape, jnp.float64))(keys))
    points = path.low + (path.high - path.low) * u  # (D, P, 3)
    values = points[:, path.point_of] + path.offset  # (D, W, 3)
    splines = [
        interpolating_spline([(path.times, v[:, a]) for a in range(3)], dtype=dtype, interpolation=path.interpolation)
        for v in values
    ]
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *splines)


def _circles(drawn: np.ndarray, normal: int, dtype) -> Sinusoids:
    """x_a = c_a + r cos(w t + phi), x_b = c_b + r sin(w t + phi) in the plane normal to axis ``normal``."""
    count = drawn.shape[0]
    a, b = [i for i in range(3) if i != normal]
    amplitude = np.zeros((count, 3, 1))
    phase = np.zeros((count, 3, 1))
    amplitude[:, a, 0] = amplitude[:, b, 0] = drawn[:, 3]
    phase[:, a, 0] = drawn[:, 5] + np.pi / 2
    phase[:, b, 0] = drawn[:, 5]
    omega = np.repeat(drawn[:, None, 4:5], 3, axis=1)
    omega[:, normal] = 0.0
    return Sinusoids(*(jnp.asarray(x, dtype) for x in (drawn[:, :3], amplitude, omega, phase)))
