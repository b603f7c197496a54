"""Fuzzing of the input files.

Property-based: a random mutation of a valid model, gains or scenario file -- a number
replaced by an odd value, a line dropped or duplicated, the text truncated, a key renamed,
bytes inserted -- either loads, or is rejected with one clear line (``rise-jax simulate``
exit 2 through the real parse and prepare path); it never raises anything else.

Deterministic: every numeric field of ten valid inputs (model TOML, URDF and its companion,
three gains files, a scenario, a realism profile, two scenario families) is replaced by a
huge integer, a huge float and a tiny float, and the model files get finite but wrong
geometry; each case loads with every number finite, or is rejected with one line naming
the file and the field, and per input each mutator kind must do both.

The default budgets are small; ``-m slow`` runs larger ones.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import re
import subprocess
import sys
import warnings
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
import pytest
from cli_helpers import run_cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rise_jax.cli import common
from rise_jax.cli.main import build_parser, commands, main
from rise_jax.cli.simulate import prepare
from rise_jax.controllers.gains import load_gains
from rise_jax.loop.realism import load_realism
from rise_jax.robot.model import load_model, paper_model
from rise_jax.scenarios.scenario_family import load_family
from rise_jax.scenarios.scenario_file import load_scenario

DATA = resources.files("rise_jax.data")
VALID = {
    "model": (DATA / "paper_arm.toml").read_text(),
    "scenario": (DATA / "scenarios" / "figure_eight.toml").read_text(),
    "gains": (DATA / "gains" / "rise_table1.json").read_text(),
}
FLAG = {"model": "--model", "scenario": "--scenario", "gains": "--gains"}
SUFFIX = {"model": ".toml", "scenario": ".toml", "gains": ".json"}
ODD_NUMBERS = ["0", "-1", "1e300", "-1e300", "1e-300", "nan", "inf", "-inf", "\"x\"", "[]", "[1, 2]", "true", "3", "{}"]
NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?(?:e-?\d+)?")
RUNS = {"count": 0, "loaded": 0, "rejected": 0}


def _mutations():
    replace_number = st.tuples(st.just("number"), st.integers(0, 10_000), st.sampled_from(ODD_NUMBERS))
    drop_line = st.tuples(st.just("drop"), st.integers(0, 10_000), st.just(""))
    duplicate_line = st.tuples(st.just("duplicate"), st.integers(0, 10_000), st.just(""))
    truncate = st.tuples(st.just("truncate"), st.integers(0, 10_000), st.just(""))
    rename = st.tuples(st.just("rename"), st.integers(0, 10_000), st.sampled_from(["mass", "axis", "K_up", "omega", "zz"]))
    insert = st.tuples(st.just("insert"), st.integers(0, 10_000), st.sampled_from(["\x00", "\xff", "[", "]", "=", "\"", ","]))
    return st.lists(st.one_of(replace_number, drop_line, duplicate_line, truncate, rename, insert), min_size=1, max_size=3)


def _apply(text: str, mutations) -> str:
    for kind, where, value in mutations:
        lines = text.splitlines(keepends=True) or [""]
        i = where % len(lines)
        if kind == "number":
            spans = [m.span() for m in NUMBER.finditer(text)]
            if spans:
                a, b = spans[where % len(spans)]
                text = text[:a] + value + text[b:]
        elif kind == "drop":
            text = "".join(lines[:i] + lines[i + 1 :])
        elif kind == "duplicate":
            text = "".join(lines[: i + 1] + lines[i:])
        elif kind == "truncate":
            text = text[: where % (len(text) + 1)]
        elif kind == "rename":
            words = list(re.finditer(r"[A-Za-z_][A-Za-z_0-9]*(?=\s*[=:\"])", text))
            if words:
                m = words[where % len(words)]
                text = text[: m.start()] + value + text[m.end() :]
        else:
            k = where % (len(text) + 1)
            text = text[:k] + value + text[k:]
    return text


def _prepare(kind: str, path, tmp_path) -> None:
    parser = build_parser(commands())
    argv = ["simulate", FLAG[kind], str(path), "--duration", "0.01", "--out", str(tmp_path / "out")]
    prepare(parser.parse_args(argv))


def _check(kind: str, mutations, tmp_path) -> None:
    text = _apply(VALID[kind], mutations)
    path = tmp_path / f"fuzzed{SUFFIX[kind]}"
    path.write_bytes(text.encode("utf-8", "surrogatepass"))
    RUNS["count"] += 1
    try:
        _prepare(kind, path, tmp_path)
    except common.UsageError as exc:
        message = str(exc)
        assert message and "\n" not in message, repr(message)
        RUNS["rejected"] += 1
    else:
        RUNS["loaded"] += 1


def _fuzz(kind: str, budget: int):
    @settings(max_examples=budget, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])  # fmt: skip
    @given(mutations=_mutations())
    def run(tmp_path, mutations):
        _check(kind, mutations, tmp_path)

    return run


@pytest.mark.parametrize("kind", sorted(VALID))
def test_mutated_input_files_load_or_exit_2(kind, tmp_path):
    _fuzz(kind, 25)(tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("kind", sorted(VALID))
def test_mutated_input_files_load_or_exit_2_large_budget(kind, tmp_path):
    _fuzz(kind, 400)(tmp_path)


def test_the_valid_files_load(tmp_path):
    for kind in VALID:
        path = tmp_path / f"valid{SUFFIX[kind]}"
        path.write_text(VALID[kind])
        _prepare(kind, path, tmp_path)
    assert json.loads(VALID["gains"])["controller"] == "rise"


def test_the_mutator_changes_files():
    assert _apply("mass = 2.4\n", [("number", 0, "nan")]) == "mass = nan\n"
    assert _apply("a = 1\nb = 2\n", [("drop", 0, "")]) == "b = 2\n"
    assert _apply("mass = 2.4\n", [("rename", 0, "zz")]) == "zz = 2.4\n"


# --- every numeric field, every odd value: deterministic mutators, counted ----------------
#
# Each input below is a valid file. A mutator kind replaces ONE numeric field (one number
# in the text: a TOML or JSON value, a number in a URDF attribute) by one of its values:
# every field gets one value of each kind, taken in turn over the fields (the default run),
# or every value (``-m slow``). ``wrong_geometry`` makes each of a list of finite but wrong
# geometry edits. Every case must end in exactly one of two ways:
#
# * loaded, and every number in what was loaded is finite (a non-finite number is allowed
#   only where the valid file's load has the same documented "none", e.g. an absent
#   sensor rate), or
# * rejected with one ValueError line that names the file and the field, with no numpy
#   warning before it (the command would print that before its one line).
#
# Anything else (another exception, a message of several lines, a non-finite number
# loaded) fails the test. Per input and per mutator kind both outcomes must occur, so a
# mutator that stops applying (or a loader that starts accepting everything) fails too.

TESTS = Path(__file__).parent
ROOT = TESTS.parent
HUGE = "9" * 400  # no float holds it
MUTATOR_VALUES = {
    "huge_int": (HUGE, "-" + HUGE, "1" + "0" * 300),  # 400 digits either sign; 10^300 (a float holds it)
    "huge_float": ("1e308", "-1e308"),
    "tiny_float": ("1e-308", "5e-324", "-0.0"),
}
MUTATOR_KINDS = (*MUTATOR_VALUES, "wrong_geometry")

# A numeric token of TOML or JSON outside strings and comments (strings and comments are
# matched first and skipped): a value, never a digit inside a key such as joint1.
_TOKENS = re.compile(
    r'"(?:[^"\\\n]|\\.)*"|\'[^\'\n]*\'|#[^\n]*'
    r"|(?P<number>(?<![\w.+-])[+-]?\d[\d_]*(?:\.\d[\d_]*)?(?:[eE][+-]?\d+)?(?![\w.]))"
)
_KEY = {"toml": re.compile(r"([A-Za-z_]\w*)\s*="), "json": re.compile(r'"(\w+)"\s*:')}
# XML: comments and the declaration are skipped; numbers are read from these attributes.
_XML = re.compile(r"<!--.*?-->|<\?.*?\?>|<(?P<tag>\w+)(?P<attrs>[^>]*)>", re.S)
_XML_ATTR = re.compile(r'(?P<name>\w+)="(?P<value>[^"]*)"')
_XML_NUMERIC = {"xyz", "rpy", "value", "ixx", "ixy", "ixz", "iyy", "iyz", "izz", "lower", "upper", "effort", "velocity"}


class Field(NamedTuple):
    start: int
    end: int
    names: tuple[str, ...]  # words of which the error line must contain one (the key; for XML also the tag)


def numeric_fields(text: str, syntax: str, after: str = "") -> list[Field]:
    """Every numeric field of a TOML, JSON or URDF text, in order (those after ``after``)."""
    start = text.index(after) if after else 0
    return [field for field in _numeric_fields(text, syntax) if field.start >= start]


def _numeric_fields(text: str, syntax: str) -> list[Field]:
    fields = []
    if syntax == "xml":
        for element in _XML.finditer(text):
            if element.group("tag") is None:
                continue
            base = element.start("attrs")
            for attr in _XML_ATTR.finditer(element.group("attrs")):
                if attr.group("name") not in _XML_NUMERIC:
                    continue
                offset = base + attr.start("value")
                for number in re.finditer(r"\S+", attr.group("value")):
                    names = (attr.group("name"), element.group("tag"))
                    fields.append(Field(offset + number.start(), offset + number.end(), names))
        return fields
    # Keys are looked up in the text with its comments blanked: the last key before a number names it.
    blank = re.sub(r"#[^\n]*", lambda m: " " * len(m.group()), text) if syntax == "toml" else text
    for token in _TOKENS.finditer(text):
        if token.group("number") is None:
            continue
        keys = _KEY[syntax].findall(blank, 0, token.start())
        fields.append(Field(token.start(), token.end(), (keys[-1],) if keys else ()))
    return fields


def _with_joint2(text: str, old: str, new: str) -> str:
    head, tail = text.rsplit("[[joints]]", 1)
    assert old in tail, old
    return head + "[[joints]]" + tail.replace(old, new, 1)


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


MODEL_TOML = (DATA / "paper_arm.toml").read_text() + """
[limits]
thrust_min = 0.0
thrust_max = 58.3
torque_max = [4.0, 4.0, 1.0]
joint_torque_max = [5.0, 5.0]

[tool]
link = 2
offset = [0.13, 0.0, 0.0]

[rotors]
preset = "quad_x"
thrust_max = 15.0
time_constant_up = 0.0125
"""
MODEL_ROTORS = (DATA / "paper_arm.toml").read_text() + """
[rotors]
yaw_coefficient = 0.016
thrust_max = 15.0
time_constant_up = 0.0125

[[rotors.rotor]]
position = [0.1768, 0.1768, 0.0]
axis = [0.0, 0.0, 1.0]
spin = "cw"
thrust_min = 0.0
time_constant_down = 0.025
[[rotors.rotor]]
position = [-0.1768, 0.1768, 0.0]
spin = "ccw"
[[rotors.rotor]]
position = [-0.1768, -0.1768, 0.0]
spin = "cw"
[[rotors.rotor]]
position = [0.1768, -0.1768, 0.0]
spin = "ccw"
"""
URDF = (TESTS / "data" / "paper_arm.urdf").read_text()
COMPANION = """gravity = 9.81

[limits]
thrust_min = 0.0
thrust_max = 58.3
torque_max = [4.0, 4.0, 1.0]

[tool]
link = "forearm"
offset = [0.13, 0.0, 0.0]

[rotors]
preset = "quad_x"
thrust_max = 15.0
time_constant_up = 0.0125
"""
SCENARIO = (DATA / "scenarios" / "figure_eight.toml").read_text().replace(
    "[reference.z]\nterms = [ { amplitude = 0.1, omega = 0.6283185307179586 } ]",
    '[reference.z]\nwaypoints = { t = [0.0, 2.0, 5.0], value = [0.0, 0.5, 0.5] }\ninterpolation = "monotone"',
)
FAMILY_CIRCLE = """duration = 10.0

[reference.x]
offset = [-0.2, 0.2]
terms = [ { amplitude = [0.5, 1.0], omega = [0.5, 0.8], phase = [0.0, 6.283185307179586] } ]
max_speed = 1.0
max_acceleration = 1.0

[reference.yaw]
terms = [ { amplitude = 0.3, frequency_hz = [0.05, 0.1] } ]

[disturbance.z]
offset = [0.5, 1.5]

[end_effector]
theta0 = [0.0, 0.6]

[end_effector.circle]
centre = [[0.15, 0.2], 0.0, [-0.4, -0.3]]
radius = [0.02, 0.05]
frequency_hz = [0.1, 0.2]
phase = [0.0, 6.283185307179586]
"""

# Finite but wrong geometry: (what, the edited valid text). Each edit must still apply.
_M, _U = MODEL_TOML, URDF
MODEL_GEOMETRY = {
    "axis not unit (normalised)": _edit(_M, "axis = [0.0, 1.0, 0.0]", "axis = [0.0, 2.0, 0.0]"),
    "zero axis": _edit(_M, "axis = [0.0, 1.0, 0.0]", "axis = [0.0, 0.0, 0.0]"),
    "axis of length 1e-300": _with_joint2(_M, "axis = [0.0, 1.0, 0.0]", "axis = [0.0, 1e-300, 0.0]"),
    "origin 1e6 m away": _with_joint2(_M, "origin_xyz = [0.25, 0.0, 0.0]", "origin_xyz = [1e6, 0.0, 0.0]"),
    "origin 999 m away (within the bound)": _with_joint2(_M, "origin_xyz = [0.25, 0.0, 0.0]", "origin_xyz = [999.0, 0.0, 0.0]"),
    "rpy of 100 turns": _edit(_M, "origin_rpy = [0.0, 1.5707963267948966, 0.0]", "origin_rpy = [0.0, 628.3185307179587, 0.0]"),
    "negative principal moment": _edit(_M, "inertia = [0.005, 0.01, 0.01]", "inertia = [-0.005, 0.01, 0.01]"),
    "inertia not positive definite": _edit(_M, "inertia = [0.005, 0.01, 0.01]", "inertia = [[0.01, 0.02, 0.0], [0.02, 0.01, 0.0], [0.0, 0.0, 0.01]]"),
    "inertia not symmetric": _edit(_M, "inertia = [0.005, 0.01, 0.01]", "inertia = [[0.01, 0.001, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.01]]"),
    "triangle inequality broken": _edit(_M, "inertia = [0.025, 0.025, 0.05]", "inertia = [0.001, 0.001, 0.05]"),
    "com 500 m out (within the bound)": _with_joint2(_M, "com = [0.065, 0.0, 0.0]", "com = [500.0, 0.0, 0.0]"),
    "com 1e4 m out": _with_joint2(_M, "com = [0.065, 0.0, 0.0]", "com = [1e4, 0.0, 0.0]"),
    "com on the joint axis of a massless-inertia link": _with_joint2(
        _with_joint2(_M, "com = [0.065, 0.0, 0.0]", "com = [0.0, 0.0, 0.0]"), "inertia = [0.0, 2.3e-4, 2.3e-4]", "inertia = [0.0, 0.0, 0.0]"),
    "negative mass": _with_joint2(_M, "mass = 0.16", "mass = -0.16"),
    "tool 1e6 m out": _edit(_M, "offset = [0.13, 0.0, 0.0]", "offset = [1e6, 0.0, 0.0]"),
    "tool on link 3 of 2": _edit(_M, "link = 2", "link = 3"),
}  # fmt: skip
ROTOR_GEOMETRY = {
    "rotor axis zero": _edit(MODEL_ROTORS, 'axis = [0.0, 0.0, 1.0]\nspin = "cw"', 'axis = [0.0, 0.0, 0.0]\nspin = "cw"'),
    "rotor axis not unit (normalised)": _edit(MODEL_ROTORS, 'axis = [0.0, 0.0, 1.0]\nspin = "cw"', 'axis = [0.0, 0.0, 3.0]\nspin = "cw"'),
    "all rotors at one point": re.sub(r"position = \[[^]]*\]", "position = [0.0, 0.0, 0.0]", MODEL_ROTORS),
}  # fmt: skip
URDF_GEOMETRY = {
    "axis not unit (normalised)": _edit(_U, '<axis xyz="0 1 0"/>', '<axis xyz="0 2 0"/>'),
    "zero axis": _edit(_U, '<axis xyz="0 1 0"/>', '<axis xyz="0 0 0"/>'),
    "origin 1e6 m away": _edit(_U, '<origin xyz="0.25 0 0"/>', '<origin xyz="1e6 0 0"/>'),
    "rpy of 100 turns": _edit(_U, 'rpy="0 1.5707963267948966 0"', 'rpy="0 628.3185307179587 0"'),
    "negative principal moment": _edit(_U, 'ixx="0.005"', 'ixx="-0.005"'),
    "inertia not positive definite": _edit(_U, 'ixx="0.005" ixy="0"', 'ixx="0.005" ixy="0.05"'),
    "inertial origin 500 m out (within the bound)": _edit(_U, '<origin xyz="0.065 0 0"/>', '<origin xyz="500 0 0"/>'),
    "inertial origin 1e4 m out": _edit(_U, '<origin xyz="0.065 0 0"/>', '<origin xyz="1e4 0 0"/>'),
    "negative mass": _edit(_U, '<mass value="0.16"/>', '<mass value="-0.16"/>'),
    "negative effort": _edit(_U, 'effort="5"', 'effort="-5"'),
}  # fmt: skip
COMPANION_GEOMETRY = {
    "tool 1e6 m out": _edit(COMPANION, "offset = [0.13, 0.0, 0.0]", "offset = [1e6, 0.0, 0.0]"),
    "tool 10 m out (within the bound)": _edit(COMPANION, "offset = [0.13, 0.0, 0.0]", "offset = [10.0, 0.0, 0.0]"),
}


@functools.lru_cache(maxsize=1)
def _paper():
    return paper_model()


def _load_model(path):
    # Every mutated model is a new static argument of the jitted mass-matrix check
    # (rise_jax.physics.dynamics.zero_pose_mass_diagonal): evaluated eagerly, it skips ~1 s of
    # compilation per case and computes the same numbers.
    with jax.disable_jit():
        return load_model(path)


def _load_realism(path):
    realism = load_realism(path)
    return realism, realism.default_params(_paper()[0])


class Input(NamedTuple):
    text: str  # the valid file that is mutated
    name: str  # its file name
    syntax: str  # "toml", "json" or "xml"
    load: Callable  # path -> what is loaded
    fields: int  # its numeric fields (asserted, so a field regex that stops matching fails)
    geometry: dict  # wrong_geometry cases: what -> edited text
    others: dict = {}  # unmutated files written next to it: name -> text
    target: str = ""  # the file that is loaded, when not this one
    after: str = ""  # only the fields after this text are mutated


INPUTS = {
    "model": Input(MODEL_TOML, "arm.toml", "toml", _load_model, 50, MODEL_GEOMETRY),
    "model_rotors": Input(MODEL_ROTORS, "arm.toml", "toml", _load_model, 20, ROTOR_GEOMETRY, after="[rotors]"),
    "urdf": Input(URDF, "arm.urdf", "xml", _load_model, 46, URDF_GEOMETRY, {"arm.limits.toml": COMPANION}),
    "urdf_companion": Input(COMPANION, "arm.limits.toml", "toml", _load_model, 11, COMPANION_GEOMETRY,
                            {"arm.urdf": URDF}, "arm.urdf"),
    "gains_rise": Input(VALID["gains"], "g.json", "json", lambda p: load_gains(p, 2, warn=False), 50, {}),
    "gains_asmc": Input((DATA / "gains" / "asmc.json").read_text(), "g.json", "json",
                        lambda p: load_gains(p, 2, warn=False), 32, {}),
    "gains_dob": Input((DATA / "gains" / "dob.json").read_text(), "g.json", "json",
                       lambda p: load_gains(p, 2, warn=False), 32, {}),
    "scenario": Input(SCENARIO, "s.toml", "toml", lambda p: load_scenario(p, 2), 34, {}),
    "realism": Input((DATA / "realism" / "harsh.toml").read_text(), "r.toml", "toml", _load_realism, 23, {}),
    "family_waypoints": Input((ROOT / "examples" / "hexarotor_arm" / "pick_and_place_family.toml").read_text(),
                              "f.toml", "toml", lambda p: load_family(p, 3), 62, {}),
    "family_circle": Input(FAMILY_CIRCLE, "f.toml", "toml", lambda p: load_family(p, 2), 29, {}),
}  # fmt: skip


def _numbers(obj, path="", out=None) -> dict:
    """Every number in a loaded object (arrays, NamedTuples, dataclasses, dicts), by path."""
    out = {} if out is None else out
    if obj is None or isinstance(obj, (str, bool, type)):
        return out
    if isinstance(obj, (int, float, np.ndarray, np.generic, jax.Array)):
        try:
            value = np.asarray(obj, dtype=np.float64)
        except OverflowError:  # a Python integer beyond a float: not finite either
            value = np.asarray(np.inf)
        out[path] = value
    elif isinstance(obj, tuple) and hasattr(obj, "_fields"):
        for name, item in zip(obj._fields, obj):
            _numbers(item, f"{path}.{name}", out)
    elif isinstance(obj, (tuple, list)):
        for i, item in enumerate(obj):
            _numbers(item, f"{path}[{i}]", out)
    elif isinstance(obj, dict):
        for key, item in obj.items():
            _numbers(item, f"{path}[{key!r}]", out)
    elif dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            _numbers(getattr(obj, f.name), f"{path}.{f.name}", out)
    return out


def _write(tmp_path, item: Input, text: str) -> tuple[Path, Path]:
    """(the mutated file, the file to load)."""
    for name, other in item.others.items():
        (tmp_path / name).write_text(other)
    path = tmp_path / item.name
    path.write_text(text)
    return path, tmp_path / (item.target or item.name)


def _outcome(item: Input, text: str, names, tmp_path, baseline) -> str:
    """The case's outcome, "loaded" or "rejected"; an AssertionError for anything else."""
    path, target = _write(tmp_path, item, text)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        try:
            loaded = item.load(target)
        except ValueError as exc:
            loaded, error = None, exc
        else:
            error = None
    if error is not None:
        # A warning would be printed before the command's one line.
        noise = [f"{w.filename}:{w.lineno}: {w.message}" for w in caught if issubclass(w.category, RuntimeWarning)]
        assert not noise, f"warnings before the error: {noise}"
        message = str(error)
        assert message and "\n" not in message, f"not one line: {message!r}"
        assert path.name in message, f"the file is not named: {message}"
        assert not names or any(name in message for name in names), f"none of {names} named: {message}"
        return "rejected"
    for where, value in _numbers(loaded).items():
        bad = ~np.isfinite(value)
        if np.any(bad):
            base = baseline.get(where)
            allowed = base is not None and base.shape == value.shape and np.all(~np.isfinite(base)[bad])
            assert allowed, f"loaded a non-finite number at {where}: {value}"
    return "loaded"


def _values(kind: str, k: int, every_value: bool) -> tuple[str, ...]:
    """The values of ``kind`` that field ``k`` gets: all, or one, taken in turn (seeded by
    the field's index, so every value is used and the cases are the same on every run)."""
    values = MUTATOR_VALUES[kind]
    return values if every_value else (values[k % len(values)],)


def _cases(item: Input, every_value: bool):
    """(mutator kind, label, mutated text, names the error must mention) of one input."""
    for kind in MUTATOR_VALUES:
        for k, field in enumerate(numeric_fields(item.text, item.syntax, item.after)):
            for value in _values(kind, k, every_value):
                text = item.text[: field.start] + value + item.text[field.end :]
                yield kind, f"field {k} ({'/'.join(field.names)}, {item.text[field.start:field.end]!r}) = {value[:12]}", text, field.names  # fmt: skip
    for what, text in item.geometry.items():
        yield "wrong_geometry", what, text, ()


def _mutate_every_field(name: str, tmp_path, every_value: bool) -> dict:
    item = INPUTS[name]
    fields = numeric_fields(item.text, item.syntax, item.after)
    assert len(fields) == item.fields, f"{name}: {len(fields)} numeric fields, expected {item.fields}"
    _, target = _write(tmp_path, item, item.text)
    baseline = _numbers(item.load(target))
    counts = {kind: {"loaded": 0, "rejected": 0} for kind in MUTATOR_KINDS}
    for kind, label, text, names in _cases(item, every_value):
        try:
            counts[kind][_outcome(item, text, names, tmp_path, baseline)] += 1
        except Exception as exc:  # the case and what went wrong, then fail
            raise AssertionError(f"{name}: {kind}: {label}: {type(exc).__name__}: {exc}") from exc
    return counts


# Inputs with a known loader bug: the test is expected to fail until it is fixed.
KNOWN: dict[str, str] = {}
_PARAMS = [pytest.param(n, marks=pytest.mark.xfail(strict=True, raises=AssertionError, reason=KNOWN[n]))
           if n in KNOWN else n for n in sorted(INPUTS)]  # fmt: skip


def _check_every_field(name, tmp_path, every_value):
    item = INPUTS[name]
    counts = _mutate_every_field(name, tmp_path, every_value)
    print(f"{name}: {counts}")
    for kind in MUTATOR_VALUES:
        total = counts[kind]["loaded"] + counts[kind]["rejected"]
        per_field = len(MUTATOR_VALUES[kind]) if every_value else 1
        assert total == item.fields * per_field, f"{name}: {kind}: {counts}"
    assert sum(counts["wrong_geometry"].values()) == len(item.geometry), f"{name}: {counts}"
    for kind in MUTATOR_KINDS:
        if kind == "wrong_geometry" and not item.geometry:
            continue
        assert counts[kind]["loaded"] >= 1 and counts[kind]["rejected"] >= 1, f"{name}: {kind}: {counts}"


@pytest.mark.parametrize("name", _PARAMS)
def test_every_numeric_field_mutated_loads_finite_or_names_the_field(name, tmp_path):
    """Every field gets each mutator kind once, its values taken in turn over the fields."""
    _check_every_field(name, tmp_path, every_value=False)


@pytest.mark.slow
@pytest.mark.parametrize("name", _PARAMS)
def test_every_numeric_field_mutated_with_every_value(name, tmp_path):
    _check_every_field(name, tmp_path, every_value=True)


# Loader bugs the mutators found, one case each: (input, old text, new text, words of the error).
REGRESSIONS = {
    "frequency_hz 1e308 (omega = 2 pi f overflowed)": (
        "scenario", "frequency_hz = 0.05", "frequency_hz = 1e308", ["reference.yaw, term 1", "field 'frequency_hz'"]),
    "family frequency_hz 1e308": (
        "family_circle", "frequency_hz = [0.05, 0.1]", "frequency_hz = [0.05, 1e308]", ["field 'frequency_hz'"]),
    "family circle frequency_hz -1e308": (
        "family_circle", "frequency_hz = [0.1, 0.2]", "frequency_hz = [-1e308, 0.2]",
        ["end_effector.circle", "field 'frequency_hz'"]),
    "waypoint value 1e308 (the spline overflowed)": (
        "scenario", "value = [0.0, 0.5, 0.5]", "value = [0.0, 1e308, 0.5]",
        ["reference.z", "field 'waypoints.value'", "entry 2", "1e+09"]),
    "waypoint time -1e308": (
        "scenario", "t = [0.0, 2.0, 5.0]", "t = [-1e308, 2.0, 5.0]", ["reference.z", "field 'waypoints.t'", "entry 1"]),
    "URDF inertia entry 1e308 (eigvalsh did not converge, no file named)": (
        "urdf", 'ixz="0" iyy="0.01"', 'ixz="1e308" iyy="0.01"', ["link 'upper_arm'", "<inertia>", "1e+06 kg m^2"]),
    "URDF <mass> 1e308": ("urdf", '<mass value="0.41"/>', '<mass value="1e308"/>', ["link 'upper_arm'", "<mass>"]),
    "URDF origin of 400 digits (computed on before the check)": (
        "urdf", '<origin xyz="0.25 0 0"/>', f'<origin xyz="{HUGE} 0 0"/>', ["joint 'elbow'", "<origin> must be finite"]),
    "URDF axis of 400 digits": (
        "urdf", '<axis xyz="0 1 0"/>', f'<axis xyz="0 {HUGE} 0"/>', ["joint 'shoulder'", "<axis xyz=...>", "finite"]),
    "negative joint_torque_max (was named torque_max)": (
        "model", "joint_torque_max = [5.0, 5.0]", "joint_torque_max = [5.0, -1e308]", ["limits", "field 'joint_torque_max'"]),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(REGRESSIONS))
def test_found_bugs_are_one_line_on_the_field(case, tmp_path):
    name, old, new, words = REGRESSIONS[case]
    item = INPUTS[name]
    text = _edit(item.text, old, new)
    assert _outcome(item, text, (), tmp_path, {}) == "rejected"
    _, target = _write(tmp_path, item, text)
    with pytest.raises(ValueError) as info:
        item.load(target)
    assert all(word in str(info.value) for word in words), str(info.value)


def test_a_csv_sample_beyond_the_bound_names_file_and_line(tmp_path):
    (tmp_path / "j2.csv").write_text("t,value\n0,0\n1,1e300\n2,0\n")
    (tmp_path / "s.toml").write_text('[reference.joint2]\ncsv = "j2.csv"\n')
    with pytest.raises(ValueError, match=r"reference\.joint2.*j2\.csv, line 3: column 'value' must be at most 1e\+09"):
        load_scenario(tmp_path / "s.toml", 2)


# A sample of the mutated files through the command line: exit 2, one line naming the file.
CLI_SAMPLE = {
    "model 400-digit mass": ("model", "--model", "mass = 0.41", f"mass = {HUGE}", "field 'mass'"),
    "URDF origin 1e6 m": ("urdf", "--model", '<origin xyz="0.25 0 0"/>', '<origin xyz="1e6 0 0"/>', "<origin xyz>"),
    "gains -0.0": ("gains_rise", "--gains", '"rho_u": 0.1', '"rho_u": -0.0', "entry rho_u"),
    "scenario frequency_hz 1e308": ("scenario", "--scenario", "frequency_hz = 0.05", "frequency_hz = 1e308",
                                    "field 'frequency_hz'"),
    "realism latency 10^300": ("realism", "--realism", "latency = 6", "latency = 1" + "0" * 300, "field 'latency'"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(CLI_SAMPLE))
def test_a_sample_of_mutated_files_exits_2_with_one_line(case, tmp_path, capsys):
    name, flag, old, new, word = CLI_SAMPLE[case]
    item = INPUTS[name]
    path, target = _write(tmp_path, item, _edit(item.text, old, new))
    out = tmp_path / "out"
    argv = ["simulate", flag, str(target), "--duration", "0.01", "--out", str(out)]
    code, _, err = run_cli(main, argv, capsys)
    lines = err.splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert path.name in lines[0] and word in lines[0], lines[0]
    assert not out.exists()


def test_the_installed_command_reports_a_urdf_inertia_of_1e308_in_one_line(tmp_path):
    """Through the real entry point, with Python's default warning filters: no traceback,
    and no numpy warning before the line."""
    item = INPUTS["urdf"]
    _, target = _write(tmp_path, item, _edit(item.text, 'ixz="0" iyy="0.01"', 'ixz="1e308" iyy="0.01"'))
    command = Path(sys.executable).with_name("rise-jax")
    run = subprocess.run([str(command), "gains", "--model", str(target), "--out", str(tmp_path / "g.json")],
                         capture_output=True, text=True, timeout=120, check=False)  # fmt: skip
    assert run.returncode == 2 and len(run.stderr.splitlines()) == 1, run.stderr
    assert "link 'upper_arm': <inertia>" in run.stderr and "Traceback" not in run.stderr, run.stderr
    assert not (tmp_path / "g.json").exists()
