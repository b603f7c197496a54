"""The one metrics schema: every output (metrics.json, summary.json, draws.csv, the tuner's
report.json, the figure tables) names and computes a rollout's results here.

Naming: a per-axis quantity keeps its plain name and carries its unit
(``final_rms_position_error_m`` = [x, y, z]); its Euclidean norm over the axes has its own
key with ``_norm`` before the unit (``final_rms_position_error_norm_m``). The same key
means the same quantity in every file.

Which CoM error:
  * ``…position_error…`` -- the TRUE system CoM p_c against p_d (what the vehicle does);
  * ``…com_estimate_error…`` -- the controller's CoM estimate p̂_c (nominal parameters,
    measured q) against p_d: the error the controller tracks and gains can reduce;
  * ``final_rms_com_offset…`` -- p_c − p̂_c, an offset set by the plant's parameters and
    the arm's pose that no gain removes (zero when the plant is the nominal one scaled
    uniformly, as in the paper's ×1.3);
  * ``…ee_error…`` -- the tool point (the model's ``[tool]``) against where it is on the
    reference; kinematics is exact, so this is the error the user sees at the tool.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from rise_jax.loop.rollout import OK, STATUS_NAMES, Metrics, SimSettings


class VectorMetric(NamedTuple):
    field: str  # name of the Metrics field
    unit: str  # m, rad, s, N (inputs: per channel)
    axes: str  # position | attitude | joint | input
    final_window: bool  # computed over the final window only


VECTOR_METRICS = (
    VectorMetric("rms_position_error", "m", "position", False),
    VectorMetric("final_rms_position_error", "m", "position", True),
    VectorMetric("rms_com_estimate_error", "m", "position", False),
    VectorMetric("final_rms_com_estimate_error", "m", "position", True),
    VectorMetric("final_rms_com_offset", "m", "position", True),
    VectorMetric("rms_base_position_error", "m", "position", False),
    VectorMetric("final_rms_base_position_error", "m", "position", True),
    VectorMetric("rms_attitude_error", "rad", "attitude", False),
    VectorMetric("final_rms_attitude_error", "rad", "attitude", True),
    VectorMetric("rms_joint_error", "rad", "joint", False),
    VectorMetric("final_rms_joint_error", "rad", "joint", True),
    VectorMetric("rms_ee_error", "m", "position", False),
    VectorMetric("final_rms_ee_error", "m", "position", True),
    VectorMetric("max_abs_position_error", "m", "position", False),
)

# Per-draw scalars (summary.json statistics, draws.csv, tolerances, report.json).
SCALAR_METRICS = tuple(
    f"{v.field}_norm_{v.unit}" for v in VECTOR_METRICS if v.field != "max_abs_position_error"
) + ("max_abs_position_error_any_axis_m", "min_thrust_N", "max_thrust_N", "max_saturation_time_s", "tracking_cost")

# Per-draw scalars of a loop with rotors (absent when the actuator is the ideal [T; tau]).
ROTOR_METRICS = ("rotor_limit_time_s", "peak_rotor_command_N", "max_undelivered_thrust_N", "max_undelivered_torque_Nm")

HEADLINE = "final_rms_com_estimate_error_norm_m"  # the controllable error
TRUE_ERROR = "final_rms_position_error_norm_m"
FLOOR = "final_rms_com_offset_norm_m"
TOOL_ERROR = "final_rms_ee_error_norm_m"  # the tool point against its reference


def key(field: str) -> str:
    """metrics.json key of a per-axis Metrics field (its unit appended)."""
    return next(f"{v.field}_{v.unit}" for v in VECTOR_METRICS if v.field == field)


def axis_names(n_joints: int) -> dict[str, list[str]]:
    return {
        "position": ["x", "y", "z"],
        "attitude": ["roll", "pitch", "yaw"],
        "joint": [f"joint{i + 1}" for i in range(n_joints)],
        "input": ["thrust", "tau_roll", "tau_pitch", "tau_yaw"] + [f"tau_joint{i + 1}" for i in range(n_joints)],
    }


def input_units(n_joints: int) -> list[str]:
    return ["N", "Nm", "Nm", "Nm"] + ["Nm"] * n_joints


def final_window_valid(metrics: Metrics, settings: SimSettings) -> np.ndarray:
    """(N,) or () bool: the draw reached the final window (succeeded, or failed inside it)."""
    status = np.asarray(metrics.status)
    fail_t = np.asarray(metrics.failure_step) * settings.control_period
    return (status == OK) | (fail_t > settings.duration - settings.final_window)


def per_draw(metrics: Metrics, settings: SimSettings) -> dict[str, np.ndarray]:
    """One number per draw and metric (names in :data:`SCALAR_METRICS`), NaN where undefined.

    Norms are over the axes (the root of the summed per-axis mean squares: CoM x-y-z,
    roll-pitch-yaw, all joints). ``max_abs_position_error_any_axis_m`` is the largest
    |error| over axes and time; ``max_saturation_time_s`` the longest time any one input
    channel's command spent outside the model's [limits] (clipped or not). Final-window
    metrics of a draw that failed before the window starts are NaN.
    """
    m = metrics
    valid = final_window_valid(m, settings)
    out = {}
    for v in VECTOR_METRICS:
        if v.field == "max_abs_position_error":
            continue
        x = np.sqrt(np.sum(np.asarray(getattr(m, v.field), np.float64) ** 2, axis=-1))
        out[f"{v.field}_norm_{v.unit}"] = np.where(valid, x, np.nan) if v.final_window else x
    out["max_abs_position_error_any_axis_m"] = np.max(np.asarray(m.max_abs_position_error, np.float64), axis=-1)
    out["min_thrust_N"] = np.asarray(m.min_thrust, np.float64)
    out["max_thrust_N"] = np.asarray(m.max_thrust, np.float64)
    out["max_saturation_time_s"] = np.max(np.asarray(m.saturation_time, np.float64), axis=-1)
    out["tracking_cost"] = np.asarray(m.tracking_cost, np.float64)
    if has_rotors(settings):
        undelivered = np.asarray(m.max_undelivered_command, np.float64)
        out["rotor_limit_time_s"] = np.asarray(m.rotor_limit_time, np.float64)
        out["peak_rotor_command_N"] = np.asarray(m.peak_rotor_command, np.float64)
        out["max_undelivered_thrust_N"] = undelivered[..., 0]
        out["max_undelivered_torque_Nm"] = np.max(undelivered[..., 1:], axis=-1)
    return out


def has_rotors(settings: SimSettings) -> bool:
    """The loop allocates to rotors (its metrics then include :data:`ROTOR_METRICS`)."""
    return settings.realism.rotors is not None


def _number(v):
    """A JSON number, or None where no value exists (NaN: e.g. thrust after a step-0 failure)."""
    v = float(v)
    return v if math.isfinite(v) else None


def rollout_dict(metrics: Metrics, settings: SimSettings) -> dict:
    """metrics.json of one rollout: status as text, per-axis vectors and their norms.

    Values that do not exist are null: final-window metrics of a rollout that failed
    before the window, thrust of a rollout with no finite command.
    """
    m = metrics
    status = int(m.status)
    step = int(m.failure_step)
    doc = {
        "status": STATUS_NAMES[status],
        "failure_step": step,
        "failure_time_s": None if status == OK else step * settings.control_period,
        "completed_fraction": float(m.completed_fraction),
    }
    valid = bool(final_window_valid(m, settings))
    scalars = per_draw(m, settings)
    for v in VECTOR_METRICS:
        values = np.asarray(getattr(m, v.field), np.float64).ravel()
        shown = v.final_window and not valid
        doc[f"{v.field}_{v.unit}"] = [None if shown else _number(x) for x in values]
        norm = f"{v.field}_norm_{v.unit}"
        if norm in scalars:
            doc[norm] = _number(scalars[norm])
    doc["max_abs_position_error_any_axis_m"] = _number(scalars["max_abs_position_error_any_axis_m"])
    for name in ("min_thrust_N", "max_thrust_N", "max_saturation_time_s", "tracking_cost"):
        doc[name] = _number(scalars[name])
    doc["peak_abs_input"] = [_number(x) for x in np.asarray(m.peak_abs_input).ravel()]
    doc["saturation_time_s"] = [_number(x) for x in np.asarray(m.saturation_time).ravel()]
    if has_rotors(settings):
        for name in ROTOR_METRICS:
            doc[name] = _number(scalars[name])
        doc["rms_undelivered_command"] = [_number(x) for x in np.asarray(m.rms_undelivered_command).ravel()]
        doc["max_undelivered_command"] = [_number(x) for x in np.asarray(m.max_undelivered_command).ravel()]
    if not settings.realism.ideal:
        doc["realism"] = settings.realism.name
    return doc


def per_axis_columns(metrics: Metrics, settings: SimSettings, n_joints: int) -> list[tuple[str, np.ndarray]]:
    """draws.csv columns of the per-axis metrics: ``<field>_<axis>_<unit>``, NaN where undefined."""
    names = axis_names(n_joints)
    valid = final_window_valid(metrics, settings)
    cols = []
    for v in VECTOR_METRICS:
        x = np.asarray(getattr(metrics, v.field), np.float64)
        for j, axis in enumerate(names[v.axes]):
            cols.append((f"{v.field}_{axis}_{v.unit}", np.where(valid, x[:, j], np.nan) if v.final_window else x[:, j]))
    units = input_units(n_joints)
    for field, unit in (("peak_abs_input", None), ("saturation_time", "s")):
        x = np.asarray(getattr(metrics, field), np.float64)
        for j, axis in enumerate(names["input"]):
            cols.append((f"{field}_{axis}_{unit or units[j]}", x[:, j]))
    return cols


def format_mm(value) -> str:
    """A length in mm for the console, "n/a" where it does not exist."""
    if value is None or not np.all(np.isfinite(np.asarray(value, np.float64))):
        return "n/a"
    values = np.atleast_1d(np.asarray(value, np.float64)) * 1e3
    text = ", ".join(f"{x:.3f}" for x in values)
    return f"[{text}] mm" if values.size > 1 else f"{text} mm"
