"""The rotor set: where the rotors sit, which way they push, their limits and lag; presets.

A :class:`Rotors` is static structure (NumPy arrays, hashed by identity like
:class:`rise_jax.robot.model.ArmModel`), folded into jitted programs as constants. Rotor i
produces a thrust f_i >= 0 along its unit axis a_i at position p_i in the base (CoM)
frame, and a drag (reaction) torque yaw_sign_i k_m f_i a_i; its wrench on the body per
unit thrust is the column [a_i; p_i x a_i + yaw_sign_i k_m a_i] of :meth:`Rotors.wrench_matrix`.

Model files describe the rotors in a ``[rotors]`` table (:func:`parse_rotors`), either
from a preset::

    [rotors]
    preset = "hex_x"            # quad_x, hex_x or octo_x (:func:`rotor_preset`)
    time_constant_up = 0.02     # optional, for every rotor: time_constant_up,
    time_constant_down = 0.04   #   time_constant_down, thrust_min, thrust_max, yaw_coefficient

or rotor by rotor (instead of ``preset``)::

    [[rotors.rotor]]
    position = [0.2165, 0.125, 0.0]   # m, base frame
    axis = [0.0, 0.0, 1.0]            # default +z; normalised
    spin = "cw"                       # "ccw" or "cw", about the axis (this is hex_x's rotor 1)
    yaw_coefficient = 0.016           # m, k_m
    thrust_min = 0.0                  # N, default 0
    thrust_max = 9.72                 # N
    time_constant_up = 0.0125         # s, default 0 (instantaneous)
    time_constant_down = 0.025        # s, default 0

With explicit rotors, a quantity given at the top level applies to every rotor, which
then must not give it again.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from rise_jax.files.textfiles import finite_number
from rise_jax.robot.field_bounds import AXIS, LENGTH

# --- presets: the paper's vehicle class -----------------------------------------------------
# Nominal vehicle: the paper arm's model (rise_jax/data/paper_arm.toml), base 2.4 kg + arm
# links 0.41 + 0.16 kg = 2.97 kg; hover thrust 2.97 kg x 9.81 m/s^2 = 29.1 N.
HOVER_THRUST = 29.1  # N
# All rotors together give 2 x hover, as the model file's default thrust_max does
# (rise_jax.robot.model.DEFAULT_THRUST_MAX_HOVER_RATIO): 58.3 N, shared equally by the rotors.
TOTAL_THRUST_MAX = 58.3  # N
# The model file's default body-torque limits [4, 4, 1] N m are documented as those of "a
# ~2.5 kg quadrotor with 0.25 m arms": the same arm length for every preset.
ARM_LENGTH = 0.25  # m, rotor centre to the base CoM
# RotorS (rotors_gazebo_plugins, gazebo_motor_model.h) defaults, used by its multicopter
# models: momentConstant 0.016 m, timeConstantUp 1/80 s, timeConstantDown 1/40 s.
YAW_COEFFICIENT = 0.016  # m, drag torque per unit thrust
TIME_CONSTANT_UP = 0.0125  # s
TIME_CONSTANT_DOWN = 0.025  # s

_PRESET_COUNTS = {"quad_x": 4, "hex_x": 6, "octo_x": 8}
ROTOR_PRESETS = tuple(_PRESET_COUNTS)
_ARRAY_NDIM = {"position": 2, "axis": 2, "yaw_sign": 1, "yaw_coefficient": 1, "thrust_min": 1,
               "thrust_max": 1, "time_constant_up": 1, "time_constant_down": 1}  # fmt: skip
_SPINS = {"cw": 1.0, "ccw": -1.0}  # yaw_sign: the drag torque opposes the propeller's rotation
# Relative size of the smallest singular value below which the control matrix counts as
# rank deficient: far below any real layout's (0.016 for the presets, the yaw row's k_m
# against the thrust row's 1).
_RANK_TOLERANCE = 1e-9


def _raise(field, message):
    raise ValueError(f"field '{field}': {message}")


@dataclass(frozen=True, eq=False)
class Rotors:
    """The rotors of the base (r of them): geometry, drag torque, thrust limits, motor lag.

    Compared and hashed by identity (a static closure of jit); arrays are read-only NumPy.
    Validated on construction (a ``ValueError`` naming the rotor, 1-based, and the field);
    ``axis`` is normalised.
    """

    position: np.ndarray  # (r, 3) m, rotor centre in the base (CoM) frame
    axis: np.ndarray  # (r, 3) unit thrust direction, base frame
    # (r,) +1 or -1: the drag torque on the body is yaw_sign * k_m * f * axis. A propeller
    # turning counter-clockwise about its thrust axis pushes the body clockwise: -1 ("ccw").
    yaw_sign: np.ndarray
    yaw_coefficient: np.ndarray  # (r,) m, k_m: drag torque per unit thrust
    thrust_min: np.ndarray  # (r,) N
    thrust_max: np.ndarray  # (r,) N
    time_constant_up: np.ndarray  # (r,) s, first-order lag while the setpoint is above the thrust
    time_constant_down: np.ndarray  # (r,) s, while it is below (0: instantaneous)
    name: str = "rotors"

    def __post_init__(self):
        for key, value in _checked_arrays({key: getattr(self, key) for key in _ARRAY_NDIM}, _raise).items():
            object.__setattr__(self, key, value)

    @property
    def count(self) -> int:
        return int(self.position.shape[0])

    def wrench_matrix(self) -> np.ndarray:
        """(6, r): body force (3) and torque about the base CoM (3) per unit thrust of each rotor."""
        return _wrench_matrix(self.position, self.axis, self.yaw_sign, self.yaw_coefficient)

    def control_matrix(self) -> np.ndarray:
        """(4, r): thrusts -> the controller's command [T; tau_x; tau_y; tau_z].

        T is the force along body z (the direction eq. (1)'s thrust acts in); the other
        force components of tilted rotors are not commanded.
        """
        return self.wrench_matrix()[2:]

    @cached_property
    def allocation_matrix(self) -> np.ndarray:
        """(r, 4) pseudo-inverse of :meth:`control_matrix`: columns thrust, roll, pitch, yaw.

        The minimum-norm thrusts for a command; computed once per rotor set.
        """
        matrix = np.linalg.pinv(self.control_matrix())
        matrix.setflags(write=False)
        return matrix

    def with_time_constants(self, up, down) -> "Rotors":
        """A copy with every rotor's motor time constants set to ``up``, ``down`` (s)."""
        r = self.count
        return replace(self, time_constant_up=np.full(r, float(up)), time_constant_down=np.full(r, float(down)))


def make_rotors(position, axis, yaw_sign, yaw_coefficient, thrust_min, thrust_max,
                time_constant_up=0.0, time_constant_down=0.0, name="rotors", fail=None) -> Rotors:  # fmt: skip
    """Build and validate a :class:`Rotors`; a per-rotor quantity may be given once for all.

    Args:
        position: (r, 3) m. axis: (r, 3) or (3,). The rest: (r,) or scalars (see :class:`Rotors`).
        fail: ``fail(field, message)`` raises (a parser's, naming its file); by default a
            ``ValueError`` naming the field.
    """
    fail = fail or _raise
    given = dict(position=position, axis=axis, yaw_sign=yaw_sign, yaw_coefficient=yaw_coefficient,
                 thrust_min=thrust_min, thrust_max=thrust_max, time_constant_up=time_constant_up,
                 time_constant_down=time_constant_down)  # fmt: skip
    r = np.shape(position)[0] if np.ndim(position) == 2 else 0
    if r == 0:
        fail("position", f"must be an (r, 3) array of r >= 1 rotor positions, got shape {np.shape(position)}")
    values = {}
    for key, value in given.items():
        shape = (r, 3) if _ARRAY_NDIM[key] == 2 else (r,)
        try:
            values[key] = np.broadcast_to(np.asarray(value, dtype=np.float64), shape)
        except ValueError:
            fail(key, f"must have shape {shape} (or broadcast to it), got {np.shape(value)}")
    # Checked here through ``fail`` (the caller's message), and again by the constructor.
    return Rotors(name=str(name), **_checked_arrays(values, fail))


def _wrench_matrix(position, axis, yaw_sign, yaw_coefficient) -> np.ndarray:
    """(6, r): [a_i; p_i x a_i + yaw_sign_i k_m_i a_i], the body wrench per unit thrust."""
    drag = (yaw_sign * yaw_coefficient)[:, None] * axis
    return np.concatenate([axis, np.cross(position, axis) + drag], axis=1).T


def _checked_arrays(fields: dict, fail) -> dict:
    """The fields as read-only float64 arrays, axes normalised; every violation goes to ``fail``."""
    out = {}
    r = np.shape(fields["position"])[0] if np.ndim(fields["position"]) == 2 else 0
    for key, ndim in _ARRAY_NDIM.items():
        value = np.array(fields[key], dtype=np.float64)
        shape = (r, 3) if ndim == 2 else (r,)
        if r == 0 or value.shape != shape:
            fail(key, f"must have shape {shape} with r >= 1 rotors, got {value.shape}")
        for i in range(r):
            if not np.all(np.isfinite(value[i])):
                fail(f"rotor {i + 1} {key}", f"must be finite, got {value[i]}")
        out[key] = value
    for i in range(r):

        def bad(key, message, i=i):
            fail(f"rotor {i + 1} {key}", message)

        norm = float(np.linalg.norm(out["axis"][i]))
        if norm < 1e-12:
            bad("axis", "must be a non-zero vector")
        out["axis"][i] /= norm
        if out["yaw_sign"][i] not in (1.0, -1.0):
            bad("yaw_sign", f"must be +1 (cw) or -1 (ccw), got {out['yaw_sign'][i]}")
        if out["yaw_coefficient"][i] < 0:
            bad("yaw_coefficient", f"must be >= 0 m, got {out['yaw_coefficient'][i]}")
        lo, hi = out["thrust_min"][i], out["thrust_max"][i]
        if lo < 0 or not hi > lo:
            bad("thrust_max", f"need 0 <= thrust_min < thrust_max, got {lo}, {hi} N")
        for key in ("time_constant_up", "time_constant_down"):
            if out[key][i] < 0:
                bad(key, f"must be >= 0 s, got {out[key][i]}")
    _check_rank(_wrench_matrix(out["position"], out["axis"], out["yaw_sign"], out["yaw_coefficient"])[2:], fail)
    for value in out.values():
        value.setflags(write=False)
    return out


def _check_rank(control, fail):
    """The rotors must reach every command [T; tau]: the (4, r) control matrix needs rank 4."""
    u, s, _ = np.linalg.svd(control)
    rank = int(np.sum(s > _RANK_TOLERANCE * max(float(s[0]), 1e-300)))
    if rank < 4:
        direction = np.round(u[:, -1] / np.max(np.abs(u[:, -1])), 3) + 0.0
        fail(
            "rotor",
            f"the {control.shape[1]} rotors cannot produce every command [T, tau_x, tau_y, tau_z]: the "
            f"control matrix has rank {rank} < 4 (nothing reaches the direction {direction.tolist()}); "
            "spread the rotors out, alternate their spin, or give them a yaw_coefficient",
        )


def rotor_preset(name: str) -> Rotors:
    """One of :data:`ROTOR_PRESETS`: an X layout for the paper's 2.97 kg vehicle class.

    r rotors evenly spaced on a circle of radius :data:`ARM_LENGTH` in the base x-y plane
    (z = 0), the first at 180 / r degrees from +x so that none sits on the x axis (the usual
    X layout), axes +z, spins alternating from "cw" so the drag torques cancel at equal
    thrusts (for quad_x, PX4's spin pattern: front right ccw). Each rotor gives up to
    58.3 / r N (all together 2 x hover), down to 0 N, with RotorS's k_m and motor lag.
    """
    if name not in _PRESET_COUNTS:
        raise ValueError(f"unknown rotor preset {name!r}: one of {', '.join(ROTOR_PRESETS)}")
    r = _PRESET_COUNTS[name]
    angle = np.deg2rad(180.0 / r + 360.0 * np.arange(r) / r)
    position = ARM_LENGTH * np.stack([np.cos(angle), np.sin(angle), np.zeros(r)], axis=1)
    return make_rotors(
        position=position,
        axis=(0.0, 0.0, 1.0),
        yaw_sign=np.where(np.arange(r) % 2 == 0, 1.0, -1.0),
        yaw_coefficient=YAW_COEFFICIENT,
        thrust_min=0.0,
        thrust_max=TOTAL_THRUST_MAX / r,
        time_constant_up=TIME_CONSTANT_UP,
        time_constant_down=TIME_CONSTANT_DOWN,
        name=name,
    )


# --- model files --------------------------------------------------------------------------
_OVERRIDES = ("time_constant_up", "time_constant_down", "thrust_min", "thrust_max", "yaw_coefficient")
_TABLE_KEYS = {"preset", "rotor", *_OVERRIDES}
_ROTOR_KEYS = {"position", "axis", "spin", *_OVERRIDES}
_ROTOR_DEFAULTS = {"thrust_min": 0.0, "time_constant_up": 0.0, "time_constant_down": 0.0}


def parse_rotors(table: dict, fail) -> Rotors:
    """The :class:`Rotors` of a model file's ``[rotors]`` table (format in the module docstring).

    Args:
        table: the parsed TOML table.
        fail: ``fail(field, message)`` raises (one ``ValueError`` naming the file and table).
    """
    if not isinstance(table, dict):
        fail("rotors", "must be a table [rotors]")
    for key in table:
        if key not in _TABLE_KEYS:
            fail(key, "unknown key")
    overrides = {key: finite_number(table[key], lambda m, k=key: fail(k, m)) for key in _OVERRIDES if key in table}
    has_preset, has_rotors = "preset" in table, "rotor" in table
    if has_preset == has_rotors:
        both = ", not both" if has_preset else ""
        fail("preset" if has_preset else "rotor", f"give exactly one of preset or [[rotors.rotor]] tables{both}")
    if has_preset:
        name = table["preset"]
        if not isinstance(name, str) or name not in _PRESET_COUNTS:
            fail("preset", f"unknown preset {name!r}: one of {', '.join(ROTOR_PRESETS)}")
        base = rotor_preset(name)
        fields = {key: getattr(base, key) for key in ("position", "axis", "yaw_sign", *_OVERRIDES)}
        fields.update(overrides)
        return make_rotors(**fields, name=name, fail=fail)
    entries = table["rotor"]
    if not isinstance(entries, list) or not entries or not all(isinstance(e, dict) for e in entries):
        fail("rotor", "must be a non-empty array of tables [[rotors.rotor]]")
    columns = {key: [] for key in ("position", "axis", "yaw_sign", *_OVERRIDES)}
    for i, entry in enumerate(entries, start=1):

        def rfail(key, message, i=i):
            fail(f"rotor {i} {key}", message)

        for key in entry:
            if key not in _ROTOR_KEYS:
                rfail(key, "unknown key")
            if key in overrides:
                rfail(key, "also given for every rotor at the top of [rotors]: give it in one place")
        columns["position"].append(_vector(entry, "position", rfail, **LENGTH))
        columns["axis"].append(_vector(entry, "axis", rfail, default=(0.0, 0.0, 1.0), **AXIS))
        spin = entry.get("spin")
        if not isinstance(spin, str) or spin not in _SPINS:
            rfail("spin", f"must be \"ccw\" or \"cw\", got {spin!r}")
        columns["yaw_sign"].append(_SPINS[spin])
        for key in _OVERRIDES:
            if key in overrides:
                value = overrides[key]
            elif key in entry:
                value = finite_number(entry[key], lambda m, k=key: rfail(k, m))
            elif key in _ROTOR_DEFAULTS:
                value = _ROTOR_DEFAULTS[key]
            else:
                rfail(key, "missing")
            columns[key].append(value)
    return make_rotors(**columns, name="rotors", fail=fail)


def _vector(table, key, fail, bound, what, default=None) -> list:
    """3 finite numbers, each at most ``bound`` in size (checked before any norm or rank is taken)."""
    if key not in table:
        if default is None:
            fail(key, "missing")
        return list(default)
    value = table[key]
    if not isinstance(value, list) or len(value) != 3:
        fail(key, f"must be a list of 3 numbers, got {value!r}")
    vector = [finite_number(v, lambda m: fail(key, m)) for v in value]
    if max(abs(v) for v in vector) > bound:
        fail(key, f"{what}, got {[float(f'{v:.6g}') for v in vector]}")
    return vector
