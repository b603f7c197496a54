"""Scenario files: a reference trajectory and a disturbance, in TOML.

A scenario file describes what a rollout tracks and what disturbs it. A channel is a sum
of sinusoids,

    x_c(t) = offset + sum_k amplitude_k * sin(omega_k * t + phase_k)

(see :mod:`rise_jax.scenarios.references`), or -- reference channels only -- a spline through data
(waypoints or a CSV time series, see below); either way its time derivatives are exact.
Format::

    duration = 15.0            # optional, s (> 0); a default horizon for the rollout

    [reference.x]              # desired CoM of the whole system, m
    offset = 0.0               # optional, default 0
    terms = [ { amplitude = 1.0, omega = 0.6283185307, phase = 1.5707963 } ]

    [reference.y]              # m: through (0 s, 0 m), (2 s, 0.5 m), (5 s, 0.5 m)
    waypoints = { t = [0.0, 2.0, 5.0], value = [0.0, 0.5, 0.5] }

    [reference.joint1]         # rad
    terms = [ { amplitude = 0.785, frequency_hz = 0.1, phase = 1.5708 } ]

    [reference.joint2]         # rad, from a file next to this one
    csv = "joint2.csv"

    [disturbance.z]            # generalised force in q coordinates, N
    offset = 1.0

Reference channels: ``x``, ``y``, ``z`` (desired position of the whole system's CoM, m),
``yaw`` (rad), ``joint1`` .. ``jointN`` (rad). Disturbance channels (a generalised force
in q coordinates): ``x``, ``y``, ``z`` (N), ``roll``, ``pitch``, ``yaw`` (N m, in Euler
coordinates), ``joint1`` .. ``jointN`` (N m). N is the number of joints of the arm the
scenario is loaded for; a channel that is not given is zero.

**Sinusoids.** A channel table has ``offset`` (a number) and ``terms`` (a list of tables;
the ``[[reference.x.terms]]`` array-of-tables syntax works too). Each term has

* ``amplitude`` (required; in the channel's unit),
* exactly one of ``omega`` (rad/s) or ``frequency_hz`` (Hz, omega = 2 pi frequency_hz),
  both >= 0,
* ``phase`` (rad, optional, default 0); ``phase = 1.5707963267948966`` (pi/2) turns the
  sine into a cosine.

**Data** (reference channels only; a disturbance channel is always sinusoids). Instead
of ``offset``/``terms`` (not together with them), a reference channel has one of

* ``waypoints = { t = [...], value = [...] }`` (or a ``[reference.x.waypoints]`` table
  with ``t`` and ``value``, handy for long lists): times (s) and values (channel units),
  the same number of each, at least 2, times strictly increasing;
* ``csv = "file.csv"``: a path relative to the scenario file, a UTF-8 text file whose
  first row is the header ``t,value`` (``time`` is accepted for ``t``) and every further
  row two numbers (time in s, value in channel units), times strictly increasing, at
  least 2 rows;

and optionally ``interpolation = "smooth" | "stop" | "monotone"`` (default "smooth"),
how the samples are joined (:mod:`rise_jax.scenarios.splines` gives the details and the proofs):

* ``"smooth"``: described next; C^6, can overshoot between samples.
* ``"stop"``: on each interval the degree-7 rest-to-rest step; velocity, acceleration
  and jerk are 0 at every sample. C^3, monotone between two samples.
* ``"monotone"``: degree-7 Hermite with PCHIP slopes (capped at 1.8 times the adjacent
  secants; 0 at a local extremum of the data and at both ends), acceleration and jerk 0
  at every sample. C^3, monotone between two samples, so it never leaves their range.

All three are accepted on every reference channel: the controller reads q_d, q_d',
q_d'' and takes the derivatives of eq. (9)'s roll_d, pitch_d from its command filter, so
C^2 is what it needs. The theory check's N_d reaches the fifth derivative of x, y, z; with
"stop" or "monotone" on a CoM channel the fourth already jumps at every sample, so use
"smooth" there for a scenario whose gain conditions are checked.

The "smooth" channel is the clamped interpolating spline of degree 7 through the samples
(:mod:`rise_jax.scenarios.splines`): it passes through every sample, its derivatives up to order 6
are continuous between the first and last sample time (the controller needs order 2,
the theory check's N_d' order 6), and derivatives 1-3 are zero at both ends. Before the
first and after the last sample it holds the end value with zero derivatives, which is
C^3 at the ends (orders 4-6 jump to zero there); let the samples span the whole horizon
(first at or before 0, last at or after ``duration``) so the reference is C^6 over it.
The clamped ends bring the spline to rest at the first and last sample: data that is
still moving there is bent over the first few intervals (it still passes through every
sample), so start a moving reference's samples well before 0. Like any interpolating
spline it can overshoot between samples (waypoints 0, 0.5, 0.5 at 0, 2, 5 s peak at
0.68 near 2.9 s, ``pytest -n 0 tests/test_splines.py -k overshoot``); use "stop" or
"monotone", or add samples, where it must stay within the data. A scenario with data channels has a
:class:`~rise_jax.scenarios.references.Reference` reference (sinusoid channels plus spline
channels) instead of a plain :class:`~rise_jax.scenarios.references.Sinusoids`.

**End effector.** Instead of joint channels, a scenario may give the tool's world path
(the model's ``[tool]`` point, m) as waypoints or a CSV file; the joints then come from
inverse kinematics (:mod:`rise_jax.scenarios.inverse_kinematics`), and loading needs the arm
(``load_scenario(path, n_joints, model=..., nominal=...)``)::

    [end_effector]
    waypoints = { t = [0.0, 1.0, 2.0], x = [...], y = [...], z = [...] }
    theta0 = [0.0, 0.6, 0.8]   # optional, rad: the first solve's start (default zeros)
    interpolation = "smooth"   # optional: "smooth" (default), "stop" or "monotone"

or, instead of ``waypoints`` (exactly one of the two)::

    [end_effector]
    csv = "tool.csv"           # relative to this file; header t,x,y,z

The CSV file is read like a channel's: the header row ``t,x,y,z`` (``time`` is accepted
for ``t``), then four finite numbers per row (s, m, m, m), times strictly increasing, at
least 2 rows; a header with other columns (an orientation, say) is refused, since only
the tool position is tracked. Each coordinate is a spline through its samples with the
given ``interpolation``, like a data channel. The CoM and yaw reference channels are
given as usual; ``joint`` channels are not (the IK gives them). The joints are solved for the hover pose (roll = pitch = 0, the
nominal CoM at the reference) on a grid over [0, ``duration``] (the last waypoint time
when the file gives no duration), and hold their end values after it. A point out of
reach is a ``ValueError`` naming the first time it fails.

All numbers must be finite; waypoint and CSV samples (times and values) at most 1e9 in
size (``MAX_SAMPLE``), which keeps the spline through them finite, and ``frequency_hz``
at most 2.86e307 Hz, so that omega = 2 pi frequency_hz is finite. Any problem raises one
``ValueError`` whose message names the file, the channel and the field (and the entry, or
the CSV file and line), and says how to fix it.

Shipped scenarios (``rise_jax/data/scenarios``, see :func:`shipped_scenario`):
``paper_circle.toml`` (section V's scenario 2, identical to ``paper_scenario(2)`` for the
paper's 2-joint arm) and ``figure_eight.toml`` (a figure-eight in x-y with a yaw sweep).
"""

from __future__ import annotations

import csv
import math
from importlib import resources
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.files.textfiles import finite_number as _number
from rise_jax.files.textfiles import read_toml
from rise_jax.robot.field_bounds import MAX_FREQUENCY_HZ
from rise_jax.scenarios.inverse_kinematics import end_effector_reference
from rise_jax.scenarios.references import (
    Reference,
    Scenario,
    Sinusoids,
    disturbance_channel_names,
    reference_channel_names,
    sinusoids,
)
from rise_jax.scenarios.resample import DENSE_SPACING, dense_spacing, least_squares_knots
from rise_jax.scenarios.splines import DEGREE, INTERPOLATIONS, MIN_POINTS, interpolating_spline

__all__ = ["load_scenario", "parse_scenario", "shipped_scenario", "SHIPPED_SCENARIOS"]

SHIPPED_SCENARIOS = ("paper_circle", "figure_eight")

_TOP_KEYS = ("duration", "reference", "disturbance", "end_effector")
_END_EFFECTOR_KEYS = ("waypoints", "csv", "theta0", "interpolation")
_TOOL_WAYPOINT_KEYS = ("t", "x", "y", "z")
_CHANNEL_KEYS = ("offset", "terms")
_DATA_KEYS = ("waypoints", "csv")
_OPTION_KEY = "interpolation"  # with a data channel or [end_effector]: one of INTERPOLATIONS
_FIT_KEYS = ("resample", "tolerance")  # with a data channel: a least-squares fit onto knots (rise_jax.scenarios.resample)
_WAYPOINT_KEYS = ("t", "value")
_CSV_COLUMNS = ("t", "value")  # header of a channel's CSV file
_TERM_KEYS = ("amplitude", "omega", "frequency_hz", "phase")
# Waypoint and CSV samples (times in s, values in channel units) are at most this in size:
# far beyond any vehicle, and small enough that the spline through them stays finite.
MAX_SAMPLE = 1e9


def shipped_scenario(name: str) -> Path:
    """Path of a scenario file shipped with the package, e.g. ``shipped_scenario("figure_eight")``."""
    stem = name[:-5] if name.endswith(".toml") else name
    if stem not in SHIPPED_SCENARIOS:
        raise ValueError(f"unknown shipped scenario {name!r}; choose one of {', '.join(SHIPPED_SCENARIOS)}")
    return Path(str(resources.files("rise_jax.data") / "scenarios" / f"{stem}.toml"))


def load_scenario(path, n_joints: int, dtype=None, model=None, nominal=None) -> tuple[Scenario, float | None]:
    """Read and validate a scenario file for an arm of ``n_joints`` joints.

    Returns ``(scenario, duration)``; ``duration`` (s) is None when the file gives none.
    Raises one ``ValueError`` naming the file, the channel and the field. CSV files are
    read relative to the scenario file's folder. ``model`` and ``nominal`` (the arm and
    its nominal parameters) are needed by an ``[end_effector]`` scenario only.
    """
    doc = read_toml(path, "scenario")
    return parse_scenario(
        doc, n_joints, source=str(path), dtype=dtype, base_dir=Path(path).parent, model=model, nominal=nominal
    )


def parse_scenario(
    doc: dict, n_joints: int, source: str = "<scenario>", dtype=None, base_dir=None, model=None, nominal=None
) -> tuple[Scenario, float | None]:
    """Validate a parsed scenario document (the TOML as a dict); see the module docstring.

    ``base_dir``: the folder relative CSV paths are read from (default: the working folder).
    ``model``, ``nominal``: the arm, for an ``[end_effector]`` scenario (inverse kinematics).
    """

    def fail(where, field, msg):
        raise ValueError(f"{source}: {where}: field '{field}': {msg}")

    if isinstance(n_joints, bool) or not isinstance(n_joints, int) or n_joints < 0:
        raise ValueError(f"{source}: n_joints must be a non-negative integer, got {n_joints!r}")
    if not isinstance(doc, dict):
        raise ValueError(f"{source}: a scenario document is a table of 'duration', [reference], [disturbance]")

    for key in doc:
        if key not in _TOP_KEYS:
            hint = ""
            if key in ("references", "disturbances", "ref", "dist"):
                hint = f" (did you mean [{'reference' if key.startswith('ref') else 'disturbance'}]?)"
            fail(
                "top level",
                key,
                f"unknown key{hint}; the top level has only 'duration', [reference], [disturbance], [end_effector]",
            )

    duration = None
    if "duration" in doc:
        duration = _number(doc["duration"], lambda m: fail("top level", "duration", m))
        if duration <= 0:
            fail("top level", "duration", f"must be > 0 (seconds), got {duration:g}; or leave it out")

    groups = {
        "reference": reference_channel_names(n_joints),
        "disturbance": disturbance_channel_names(n_joints),
    }
    base = Path(".") if base_dir is None else Path(base_dir)
    built = {
        group: _parse_group(doc, group, names, groups, n_joints, fail, dtype, base) for group, names in groups.items()
    }
    scenario = Scenario(reference=built["reference"], disturbance=built["disturbance"])
    if "end_effector" in doc:
        scenario = _end_effector(doc, scenario, duration, n_joints, model, nominal, fail, dtype, base)
    return scenario, duration


def _end_effector(doc, scenario, duration, n_joints, model, nominal, fail, dtype, base) -> Scenario:
    """The scenario with its joint channels from inverse kinematics of [end_effector]."""
    spec = doc["end_effector"]
    example = "waypoints = { t = [0.0, 2.0], x = [0.0, 0.1], y = [0.0, 0.0], z = [-0.3, -0.3] }"
    if not isinstance(spec, dict):
        fail("top level", "end_effector", f"must be a table [end_effector] with {example}; got {spec!r}")
    for key in spec:
        if key not in _END_EFFECTOR_KEYS:
            fail(
                "end_effector",
                key,
                "unknown key; [end_effector] has 'waypoints' or 'csv', and optionally 'theta0', 'interpolation'",
            )
    given = [name for name in reference_channel_names(n_joints)[4:] if name in doc.get("reference", {})]
    if given:
        fail(f"reference.{given[0]}", given[0], "the joints come from [end_effector] (inverse kinematics); remove it")
    if model is None or nominal is None:
        fail(
            "top level",
            "end_effector",
            "joint references from an end-effector path need the arm: "
            "load_scenario(path, n_joints, model=model, nominal=nominal_params)",
        )
    if model.n_joints != n_joints:
        fail("top level", "end_effector", f"the model has {model.n_joints} joints, the scenario is for {n_joints}")
    if "waypoints" in spec and "csv" in spec:
        fail("end_effector", "csv", "give either 'waypoints' or 'csv', not both")
    interpolation = _interpolation(spec, "end_effector", fail)
    if "csv" in spec:
        columns = _read_csv(spec["csv"], "end_effector", fail, base, _TOOL_WAYPOINT_KEYS)
        samples = [(columns[0], columns[c]) for c in (1, 2, 3)]
    else:
        waypoints = spec.get("waypoints")
        if not isinstance(waypoints, dict):
            fail("end_effector", "waypoints", f"missing or not a table; e.g. {example}, or csv = 'tool.csv'")
        for key in waypoints:
            if key not in _TOOL_WAYPOINT_KEYS:
                fail(
                    "end_effector",
                    f"waypoints.{key}",
                    "unknown key; waypoints have only 't' (s) and 'x', 'y', 'z' (m)",
                )
        for key in _TOOL_WAYPOINT_KEYS:
            if key not in waypoints:
                fail("end_effector", f"waypoints.{key}", f"missing; e.g. {example}")
        samples = [
            _parse_waypoints({"t": waypoints["t"], "value": waypoints[c]}, f"end_effector ({c})", fail) for c in "xyz"
        ]
    source_field = "csv" if "csv" in spec else "waypoints"
    theta0 = None
    if "theta0" in spec:
        values = spec["theta0"]
        if not isinstance(values, list) or len(values) != n_joints:
            fail("end_effector", "theta0", f"must be a list of {n_joints} numbers (rad), got {values!r}")
        theta0 = [_number(v, lambda m: fail("end_effector", "theta0", m)) for v in values]
    tool = interpolating_spline(samples, DEGREE, interpolation=interpolation)
    t_end = duration if duration is not None else samples[0][0][-1]
    if not t_end > 0:
        field = "csv" if source_field == "csv" else "waypoints.t"
        fail("end_effector", field, "the last sample must be after t = 0 when the file gives no duration")
    try:
        reference, _ = end_effector_reference(model, nominal, tool, scenario.reference, t_end, theta0=theta0)
    except ValueError as e:
        fail("end_effector", source_field, str(e))
    if dtype is not None:
        reference = Reference(*(type(part)(*(a.astype(dtype) for a in part)) for part in reference))
    return scenario._replace(reference=reference)


def _parse_group(doc, group, names, groups, n_joints, fail, dtype, base) -> Sinusoids | Reference:
    table = doc.get(group, {})
    if not isinstance(table, dict):
        fail("top level", group, f"must be a table of channels ([{group}.<channel>]), got {table!r}")
    data_allowed = group == "reference"
    offsets = [0.0] * len(names)
    channels: list[list[tuple[float, float, float]]] = [[] for _ in names]
    samples: list[tuple[list[float], list[float]] | None] = [None] * len(names)
    options: list[str | None] = [None] * len(names)
    for channel, spec in table.items():
        where = f"{group}.{channel}"
        if channel not in names:
            fail(group, channel, _unknown_channel_message(group, channel, names, groups, n_joints))
        if not isinstance(spec, dict):
            data = " or 'waypoints' / 'csv'" if data_allowed else ""
            fail(
                where,
                channel,
                f"must be a table with 'offset' and/or 'terms'{data} ([{where}]), got {spec!r}",
            )
        _check_channel_keys(spec, where, data_allowed, fail)
        index = names.index(channel)
        given_data = [key for key in _DATA_KEYS if key in spec]
        if given_data:
            given_waves = [key for key in _CHANNEL_KEYS if key in spec]
            if given_waves:
                fail(
                    where,
                    given_waves[0],
                    f"a channel is either sinusoids ('offset', 'terms') or data ('{given_data[0]}'), not both; "
                    "add the sinusoid to the samples instead",
                )
            if len(given_data) > 1:
                fail(where, "csv", "give either 'waypoints' or 'csv', not both")
            options[index] = _interpolation(spec, where, fail)
            if given_data[0] == "waypoints":
                samples[index] = _parse_waypoints(spec["waypoints"], where, fail)
            else:
                t, value = _read_csv(spec["csv"], where, fail, base, _CSV_COLUMNS)
                samples[index] = (t, value)
            samples[index] = _fitted(samples[index], spec, options[index], where, given_data[0], fail)
            continue
        for key in _FIT_KEYS:
            if key in spec:
                fail(where, key, "is for a data channel ('waypoints' or 'csv'); a sinusoid needs none")
        if _OPTION_KEY in spec:
            fail(where, _OPTION_KEY, "is for a data channel ('waypoints' or 'csv'); a sinusoid needs none")
        if "offset" in spec:
            offsets[index] = _number(spec["offset"], lambda m: fail(where, "offset", m))
        terms = spec.get("terms", [])
        if not isinstance(terms, list):
            fail(
                where,
                "terms",
                f"must be a list of tables, e.g. terms = [{{ amplitude = 1.0, omega = 1.0 }}], got {terms!r}",
            )
        channels[index] = [_parse_term(term, f"{where}, term {k}", fail) for k, term in enumerate(terms, start=1)]
    waves = sinusoids(channels, offsets, dtype=dtype)
    if all(sample is None for sample in samples):
        return waves
    spline = interpolating_spline(samples, DEGREE, dtype=dtype, interpolation=options)
    return Reference(sinusoids=waves, spline=spline)


def _check_channel_keys(spec, where, data_allowed, fail):
    for key in spec:
        if key in _CHANNEL_KEYS or (data_allowed and key in (*_DATA_KEYS, _OPTION_KEY, *_FIT_KEYS)):
            continue
        if key in _DATA_KEYS:
            msg = "waypoints and csv are for reference channels; a disturbance channel is 'offset' and 'terms'"
        elif key == _OPTION_KEY:
            msg = "interpolation is for reference data channels; a disturbance channel is 'offset' and 'terms'"
        elif data_allowed:
            msg = (
                "unknown key; a channel table has only 'offset' and 'terms' (sinusoids), "
                "or one of 'waypoints' and 'csv' (a spline through data) with an optional 'interpolation'"
            )
        else:
            msg = "unknown key; a channel table has only 'offset' and 'terms'"
        fail(where, key, msg)


def _parse_waypoints(spec, where, fail) -> tuple[list[float], list[float]]:
    example = "waypoints = { t = [0.0, 2.0], value = [0.0, 1.0] }"
    if not isinstance(spec, dict):
        fail(where, "waypoints", f"must be a table of two lists, e.g. {example}; got {spec!r}")
    for key in spec:
        if key not in _WAYPOINT_KEYS:
            fail(where, f"waypoints.{key}", "unknown key; waypoints have only 't' (s) and 'value'")
    columns = {}
    for key in _WAYPOINT_KEYS:
        field = f"waypoints.{key}"
        if key not in spec:
            fail(where, field, f"missing; e.g. {example}")
        values = spec[key]
        if not isinstance(values, list):
            fail(where, field, f"must be a list of numbers, got {values!r}")
        columns[key] = [
            _number(v, lambda m, k=k: fail(where, field, f"entry {k}: {m}")) for k, v in enumerate(values, start=1)
        ]
        for k, v in enumerate(columns[key], start=1):
            if abs(v) > MAX_SAMPLE:
                fail(where, field, f"entry {k}: must be at most {MAX_SAMPLE:g} in size, got {v:g}")
    t, value = columns["t"], columns["value"]
    if len(value) != len(t):
        fail(where, "waypoints.value", f"has {len(value)} entries but 't' has {len(t)}; give one value per time")
    if len(t) < MIN_POINTS:
        fail(
            where,
            "waypoints.t",
            f"the spline needs at least {MIN_POINTS} waypoints, got {len(t)}; for a constant use 'offset'",
        )
    for k in range(1, len(t)):
        if not t[k] > t[k - 1]:
            fail(
                where,
                "waypoints.t",
                f"entry {k + 1} (t = {t[k]:g}) is not after entry {k} (t = {t[k - 1]:g}); "
                "times must be strictly increasing",
            )
    return t, value


def _fitted(samples, spec, interpolation, where, source, fail):
    """The samples to interpolate: as given, or with ``resample`` the least-squares knots
    (rise_jax.scenarios.resample), checked against ``tolerance``. Samples closer than DENSE_SPACING
    without ``resample`` are refused: a spline through them differentiates their noise."""
    t, value = samples
    if "resample" not in spec:
        if "tolerance" in spec:
            fail(where, "tolerance", "is the largest |fit - sample| of 'resample'; add resample = STEP (s)")
        smallest = dense_spacing(t)
        if smallest is not None:
            fail(where, source, f"samples {smallest:.3g} s apart, far below the {DENSE_SPACING:g} s a reference "
                 "needs: a spline through every sample differentiates their noise; add resample = 0.01 and "
                 "tolerance = (the largest |fit - sample| you accept, channel units) to fit knots by least squares")  # fmt: skip
        return samples
    step = _number(spec["resample"], lambda m: fail(where, "resample", m))
    if "tolerance" not in spec:
        fail(where, "tolerance", "missing; resample needs the largest |fit - sample| accepted (channel units)")
    tolerance = _number(spec["tolerance"], lambda m: fail(where, "tolerance", m))
    if not tolerance > 0:
        fail(where, "tolerance", f"must be > 0 (channel units), got {tolerance:g}")
    try:
        knots, values = least_squares_knots(t, value, step)
    except ValueError as e:
        fail(where, "resample", str(e))
    spline = interpolating_spline([(knots, values)], DEGREE, interpolation=interpolation)
    fit = np.asarray(jax.vmap(spline)(jnp.asarray(t)))[:, 0]
    residual = np.abs(fit - np.asarray(value))
    worst = int(np.argmax(residual))
    if residual[worst] > tolerance:
        fail(where, "tolerance", f"the fit with resample = {step:g} s misses the sample at t = {t[worst]:.6g} s by "
             f"{residual[worst]:.3g} (tolerance {tolerance:g}); use a shorter resample step or a larger tolerance")  # fmt: skip
    return knots.tolist(), values.tolist()


def _interpolation(spec, where, fail) -> str:
    """The ``interpolation`` option of a data channel or [end_effector] (default "smooth")."""
    value = spec.get(_OPTION_KEY, "smooth")
    if not isinstance(value, str) or value not in INTERPOLATIONS:
        allowed = ", ".join(f"'{o}'" for o in INTERPOLATIONS)
        fail(where, _OPTION_KEY, f"must be one of {allowed}, got {value!r}")
    return value


def _read_csv(name, where, fail, base, columns) -> list[list[float]]:
    """The columns of a CSV file with the header ``columns`` (the first one the time, s)."""
    if not isinstance(name, str) or not name.strip():
        fail(where, "csv", f"must be a file name (a string, relative to the scenario file), got {name!r}")
    path = base / name
    problem, rows = None, []
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f)
            rows = [(reader.line_num, row) for row in reader]
    except OSError as exc:
        problem = f"cannot read {path} ({exc.strerror or exc})"
    except UnicodeDecodeError:
        problem = f"{path} is not a text file (a CSV file is UTF-8 text)"
    except csv.Error as exc:
        problem = f"{path} is not valid CSV ({exc})"
    if problem is not None:
        fail(where, "csv", problem)
    rows = [(line, [cell.strip() for cell in row]) for line, row in rows if any(cell.strip() for cell in row)]
    header = ",".join(columns)
    if not rows:
        fail(where, "csv", f"{path} is empty; it needs the header row '{header}' and at least {MIN_POINTS} rows")
    line, first = rows[0]
    names = [cell.lower() for cell in first]
    if names[:1] == ["time"]:
        names[0] = "t"
    if names != list(columns):
        missing = [c for c in columns if c not in names]
        extra = [c for c in names if c not in columns]
        detail = ""
        if missing:
            detail = f" (missing column{'s' if len(missing) > 1 else ''} {', '.join(map(repr, missing))})"
        elif extra:
            detail = f" (unknown column{'s' if len(extra) > 1 else ''} {', '.join(map(repr, extra))}"
            detail += "; only these columns are read)"
        fail(
            where,
            "csv",
            f"{path}, line {line}: the first row must be the header '{header}', got {','.join(first)!r}{detail}",
        )
    table: list[list[float]] = [[] for _ in columns]
    t = table[0]
    for line, row in rows[1:]:
        at = f"{path}, line {line}"
        if len(row) != len(columns):
            fail(
                where,
                "csv",
                f"{at}: expected {len(columns)} columns ({', '.join(columns)}), got {len(row)}: {','.join(row)!r}",
            )
        numbers = [_csv_number(cell, f"{at}: column '{c}'", where, fail) for c, cell in zip(columns, row)]
        if t and not numbers[0] > t[-1]:
            fail(
                where,
                "csv",
                f"{at}: t = {numbers[0]:g} is not after the previous row's t = {t[-1]:g}; "
                "times must be strictly increasing",
            )
        for column, number in zip(table, numbers):
            column.append(number)
    if len(t) < MIN_POINTS:
        fail(where, "csv", f"{path}: the spline needs at least {MIN_POINTS} rows after the header, got {len(t)}")
    return table


def _csv_number(cell: str, at: str, where, fail) -> float:
    try:
        x = float(cell)
    except ValueError:
        x = None
    if x is None:
        fail(where, "csv", f"{at} must be a number, got {cell!r}")
    if not math.isfinite(x):
        fail(where, "csv", f"{at} must be finite, got {cell!r}")
    if abs(x) > MAX_SAMPLE:
        fail(where, "csv", f"{at} must be at most {MAX_SAMPLE:g} in size, got {cell!r}")
    return x


def _parse_term(term, where, fail) -> tuple[float, float, float]:
    if not isinstance(term, dict):
        fail(where, "terms", f"each term must be a table {{ amplitude = ..., omega = ... }}, got {term!r}")
    for key in term:
        if key not in _TERM_KEYS:
            fail(
                where,
                key,
                "unknown key; a term has 'amplitude', exactly one of 'omega' (rad/s) or "
                "'frequency_hz' (Hz), and optionally 'phase' (rad)",
            )
    if "amplitude" not in term:
        fail(where, "amplitude", "missing; every term needs an amplitude (use 0 to switch it off)")
    amplitude = _number(term["amplitude"], lambda m: fail(where, "amplitude", m))
    has_omega, has_freq = "omega" in term, "frequency_hz" in term
    if has_omega and has_freq:
        fail(where, "omega", "give either 'omega' (rad/s) or 'frequency_hz' (Hz), not both")
    if not (has_omega or has_freq):
        fail(where, "omega", "missing; give 'omega' (rad/s) or 'frequency_hz' (Hz)")
    field = "omega" if has_omega else "frequency_hz"
    value = _number(term[field], lambda m: fail(where, field, m))
    if value < 0:
        fail(where, field, f"must be >= 0, got {value:g}; flip the sign of the amplitude (or the phase) instead")
    if not has_omega and value > MAX_FREQUENCY_HZ:
        fail(where, field, f"must be at most {MAX_FREQUENCY_HZ:.4g} Hz (so that omega = 2 pi frequency_hz is finite), "
             f"got {value:g}")  # fmt: skip
    omega = value if has_omega else 2.0 * math.pi * value
    phase = _number(term.get("phase", 0.0), lambda m: fail(where, "phase", m))
    return amplitude, omega, phase


def _unknown_channel_message(group, channel, names, groups, n_joints) -> str:
    msg = f"unknown {group} channel for a {n_joints}-joint arm; the {group} channels are {', '.join(names)}"
    other = "disturbance" if group == "reference" else "reference"
    if channel in groups[other]:
        msg += f" ('{channel}' is a {other} channel only)"
    elif channel.startswith("joint"):
        msg += f" (the arm has {n_joints} joint{'s' if n_joints != 1 else ''})"
    return msg

