"""Scenario files: a reference trajectory and a disturbance, as sums of sinusoids, in TOML.

A scenario file describes what a rollout tracks and what disturbs it. Every channel is

    x_c(t) = offset + sum_k amplitude_k * sin(omega_k * t + phase_k)

(see :mod:`rise_jax.references`), so its time derivatives are exact. Format::

    duration = 15.0            # optional, s (> 0); a default horizon for the rollout

    [reference.x]              # desired CoM of the whole system, m
    offset = 0.0               # optional, default 0
    terms = [ { amplitude = 1.0, omega = 0.6283185307, phase = 1.5707963 } ]

    [reference.joint1]         # rad
    terms = [ { amplitude = 0.785, frequency_hz = 0.1, phase = 1.5708 } ]

    [disturbance.z]            # generalised force in q coordinates, N
    offset = 1.0

Reference channels: ``x``, ``y``, ``z`` (desired position of the whole system's CoM, m),
``yaw`` (rad), ``joint1`` .. ``jointN`` (rad). Disturbance channels (a generalised force
in q coordinates): ``x``, ``y``, ``z`` (N), ``roll``, ``pitch``, ``yaw`` (N m, in Euler
coordinates), ``joint1`` .. ``jointN`` (N m). N is the number of joints of the arm the
scenario is loaded for; a channel that is not given is zero.

A channel table has only ``offset`` (a number) and ``terms`` (a list of tables; the
``[[reference.x.terms]]`` array-of-tables syntax works too). Each term has

* ``amplitude`` (required; in the channel's unit),
* exactly one of ``omega`` (rad/s) or ``frequency_hz`` (Hz, omega = 2 pi frequency_hz),
  both >= 0,
* ``phase`` (rad, optional, default 0); ``phase = 1.5707963267948966`` (pi/2) turns the
  sine into a cosine.

All numbers must be finite. Any problem raises one ``ValueError`` whose message names
the file, the channel and the field, and says how to fix it.

Shipped scenarios (``rise_jax/data/scenarios``, see :func:`shipped_scenario`):
``paper_circle.toml`` (section V's scenario 2, identical to ``paper_scenario(2)`` for the
paper's 2-joint arm) and ``figure_eight.toml`` (a figure-eight in x-y with a yaw sweep).
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

from rise_jax.references import Scenario, Sinusoids, disturbance_channel_names, reference_channel_names, sinusoids
from rise_jax.textfiles import finite_number as _number
from rise_jax.textfiles import read_toml

__all__ = ["load_scenario", "parse_scenario", "shipped_scenario", "SHIPPED_SCENARIOS"]

SHIPPED_SCENARIOS = ("paper_circle", "figure_eight")

_TOP_KEYS = ("duration", "reference", "disturbance")
_CHANNEL_KEYS = ("offset", "terms")
_TERM_KEYS = ("amplitude", "omega", "frequency_hz", "phase")


def shipped_scenario(name: str) -> Path:
    """Path of a scenario file shipped with the package, e.g. ``shipped_scenario("figure_eight")``."""
    stem = name[:-5] if name.endswith(".toml") else name
    if stem not in SHIPPED_SCENARIOS:
        raise ValueError(f"unknown shipped scenario {name!r}; choose one of {', '.join(SHIPPED_SCENARIOS)}")
    return Path(str(resources.files("rise_jax.data") / "scenarios" / f"{stem}.toml"))


def load_scenario(path, n_joints: int, dtype=None) -> tuple[Scenario, float | None]:
    """Read and validate a scenario file for an arm of ``n_joints`` joints.

    Returns ``(scenario, duration)``; ``duration`` (s) is None when the file gives none.
    Raises one ``ValueError`` naming the file, the channel and the field.
    """
    return parse_scenario(read_toml(path, "scenario"), n_joints, source=str(path), dtype=dtype)


def parse_scenario(
    doc: dict, n_joints: int, source: str = "<scenario>", dtype=None
) -> tuple[Scenario, float | None]:
    """Validate a parsed scenario document (the TOML as a dict); see the module docstring."""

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
            fail("top level", key, f"unknown key{hint}; the top level has only 'duration', [reference], [disturbance]")

    duration = None
    if "duration" in doc:
        duration = _number(doc["duration"], lambda m: fail("top level", "duration", m))
        if duration <= 0:
            fail("top level", "duration", f"must be > 0 (seconds), got {duration:g}; or leave it out")

    groups = {
        "reference": reference_channel_names(n_joints),
        "disturbance": disturbance_channel_names(n_joints),
    }
    built = {group: _parse_group(doc, group, names, groups, n_joints, fail, dtype) for group, names in groups.items()}
    return Scenario(reference=built["reference"], disturbance=built["disturbance"]), duration


def _parse_group(doc, group, names, groups, n_joints, fail, dtype) -> Sinusoids:
    table = doc.get(group, {})
    if not isinstance(table, dict):
        fail("top level", group, f"must be a table of channels ([{group}.<channel>]), got {table!r}")
    offsets = [0.0] * len(names)
    channels: list[list[tuple[float, float, float]]] = [[] for _ in names]
    for channel, spec in table.items():
        where = f"{group}.{channel}"
        if channel not in names:
            fail(group, channel, _unknown_channel_message(group, channel, names, groups, n_joints))
        if not isinstance(spec, dict):
            fail(
                where,
                channel,
                f"must be a table with 'offset' and/or 'terms' ([{where}]), got {spec!r}",
            )
        for key in spec:
            if key not in _CHANNEL_KEYS:
                fail(where, key, "unknown key; a channel table has only 'offset' and 'terms'")
        index = names.index(channel)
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
    return sinusoids(channels, offsets, dtype=dtype)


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

