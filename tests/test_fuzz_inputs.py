"""Property-based fuzzing of the three input file kinds (model, gains, scenario).

A random mutation of a valid file -- a number replaced by an odd value, a line dropped or
duplicated, the text truncated, a key renamed, bytes inserted -- either loads, or is
rejected with one clear line (``rise-jax simulate`` exit 2 through the real parse and
prepare path); it never raises anything else. The default budget is small; ``-m slow``
runs a larger one.
"""

from __future__ import annotations

import json
import re
from importlib import resources

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rise_jax.cli import common
from rise_jax.cli.main import build_parser, commands
from rise_jax.cli.simulate import prepare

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
