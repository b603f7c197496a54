"""Gains files (rise_jax/controllers/gains.py): shipped defaults, Table I, round trip, validation, Theorem 2."""

import argparse
import json
import re
import warnings
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from rise_jax.cli import common
from rise_jax.controllers.gains import (
    CONTROLLERS,
    GAIN_SPECS,
    GainsError,
    channel_names,
    default_gains,
    load_gains,
    load_gains_control,
    save_gains,
    theorem2_violations,
    validate_gains,
    warn_theorem2,
)

DATA = Path(__file__).resolve().parents[1] / "rise_jax" / "data" / "gains"

# Table I of the seed paper (RISE gains for the 2-joint arm).
TABLE_I = {
    "K_up": [6, 6],
    "K_ud": [4, 4],
    "K_fp": 1e2 * np.array([1, 4.8, 4.8, 8, 5, 5]),
    "K_fd": 1e1 * np.array([5, 4, 4, 4, 10, 10]),
    "K_u": [0.5, 0.5],
    "rho_u": 0.1,
    "K_f": 1e-1 * np.array([1, 6, 6, 6, 1, 1]),
    "rho_f": 0.05,
    "Lambda_u1": [20, 20],
    "Lambda_u2": [3, 3],
    "Lambda_u3": [0.1, 0.1],
    "Lambda_f1": [2, 45, 45, 45, 1.5, 1.5],
    "Lambda_f2": 1e-1 * np.array([30, 8, 8, 8, 1, 1]),
    "Lambda_f3": 1e-2 * np.array([100, 4, 4, 4, 1, 1]),
}

JOINT_VIOLATIONS = ("Lambda_f2[joint1]", "Lambda_f2[joint2]")


@pytest.fixture
def no_warnings():
    """Turn a Theorem 2 warning into an error inside the test (others, e.g. JAX's, pass)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*Theorem 2")
        yield


def raw_defaults(controller, n_joints=2):
    """The shipped gains as a JSON-ready dict (with the 'controller' entry)."""
    gains = default_gains(controller, n_joints)
    doc = {"controller": controller}
    for name, value in gains.items():
        value = np.asarray(value)
        doc[name] = float(value) if value.ndim == 0 else value.tolist()
    return doc


def write_json(tmp_path, doc, name="gains.json"):
    path = tmp_path / name
    path.write_text(json.dumps(doc) if not isinstance(doc, str) else doc)
    return path


# ---------------------------------------------------------------- shipped defaults


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_default_gains_load_and_validate(controller, no_warnings):
    gains = default_gains(controller)
    assert set(gains) == set(GAIN_SPECS[controller])
    sizes = {"u": 2, "f": 6, "scalar": None}
    for name, group in GAIN_SPECS[controller].items():
        value = gains[name]
        assert isinstance(value, jnp.ndarray)
        assert value.shape == (() if group == "scalar" else (sizes[group],)), name
        assert np.all(np.asarray(value) > 0) and np.all(np.isfinite(np.asarray(value))), name
    again = validate_gains(controller, dict(gains), 2)
    for name in gains:
        np.testing.assert_array_equal(again[name], np.asarray(gains[name]))


def test_rise_default_is_table_i():
    gains = default_gains("rise")
    assert set(gains) == set(TABLE_I)
    for name, expected in TABLE_I.items():
        expected = np.asarray(expected, dtype=np.float64)
        np.testing.assert_allclose(np.asarray(gains[name]), expected, rtol=1e-12, err_msg=name)


def gains_for_joints(controller, n_joints):
    """The shipped gains with the joint entries repeated or dropped: a valid set for n joints."""
    gains = default_gains(controller)
    out = {}
    for name, group in GAIN_SPECS[controller].items():
        value = np.asarray(gains[name])
        if group == "f":
            value = np.concatenate([value[:4], [value[4 + min(i, 1)] for i in range(n_joints)]])
        out[name] = jnp.asarray(value)
    return out


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_default_gains_by_joint_count(controller):
    """A joint count picks the shipped files only for the paper's 2 joints; any other count
    is refused with a message naming the way to gains for that arm (no silent padding)."""
    for name, value in default_gains(controller, 2).items():
        np.testing.assert_array_equal(np.asarray(value), np.asarray(default_gains(controller)[name]))
    for n in (0, 1, 4):
        with pytest.raises(GainsError, match=rf"for the paper's 2-joint arm, not {n} joints; use default_gains"):
            default_gains(controller, n)


def test_default_gains_unknown_controller():
    with pytest.raises(GainsError, match=r"unknown controller 'pid'; choose one of rise, dob, asmc"):
        default_gains("pid")


# ---------------------------------------------------------------- round trip


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("n_joints", [2, 4, 0])
def test_save_load_round_trip(tmp_path, controller, n_joints):
    gains = gains_for_joints(controller, n_joints)
    # perturb so the round trip is not just the shipped file
    gains = {k: v * (1.0 + 0.01 * i) + 1e-3 for i, (k, v) in enumerate(gains.items())}
    path = tmp_path / f"{controller}.json"
    save_gains(path, controller, gains)
    doc = json.loads(path.read_text())
    assert doc["controller"] == controller
    assert list(doc)[1:] == list(GAIN_SPECS[controller])
    name, loaded = load_gains(path, n_joints, warn=False)
    assert name == controller
    assert set(loaded) == set(gains)
    for k in gains:
        assert isinstance(loaded[k], jnp.ndarray)
        np.testing.assert_array_equal(np.asarray(loaded[k]), np.asarray(gains[k], dtype=np.float64), err_msg=k)
    # asking for the controller explicitly works too
    assert load_gains(path, n_joints, controller=controller, warn=False)[0] == controller


# Where the other shipped files come from (docs/results.md, "Shipped gain files"): the
# hand-tuned RISE file is Table I with four theory-guided changes, and the coordinate
# search (experiments/hand_tune.py) scales each gain of its starting file by one factor of
# {0.5, 2, 4} or leaves it.
HAND_TUNED_CHANGES = {
    "K_u": [3.0, 3.0],
    "K_f": [0.1, 0.6, 0.6, 0.6, 1.0, 1.0],  # joints 0.1 -> 1
    "Lambda_f2": [3.0, 0.8, 0.8, 0.8, 1.0, 1.0],  # joints 0.1 -> 1 (Theorem 2)
    "Lambda_f3": [1.0, 0.3, 0.3, 0.3, 0.3, 0.3],  # attitude and joints -> 0.3 (Lemma 2)
}
SEARCH_STARTS = {"rise_search.json": None, "dob.json": "dob_initial.json", "asmc.json": "asmc_initial.json"}
SEARCH_FACTORS = (0.5, 1.0, 2.0, 4.0)


TUNED_FILES = {"rise_tuned.json", "dob_tuned.json", "asmc_tuned.json", "rise_lab_tuned.json", "rise_lab_wide_tuned.json",
               "asmc_lab_tuned.json"}  # test_tuned_gains.py


def _shipped(filename):
    from importlib import resources

    with resources.as_file(resources.files("rise_jax.data") / "gains" / filename) as path:
        return json.loads(path.read_text()), load_gains(path, 2, warn=False)


def test_shipped_files_load_directly(no_warnings):
    """Every shipped file loads as written (no entry transformed), and each default is its file."""
    from importlib import resources

    from rise_jax.controllers.gains import DEFAULT_FILES

    files = sorted(p.name for p in (resources.files("rise_jax.data") / "gains").iterdir() if p.name.endswith(".json"))
    assert set(DEFAULT_FILES.values()) | set(SEARCH_STARTS) | {"rise_hand_tuned.json"} | TUNED_FILES == set(files)
    for filename in files:
        raw, (name, gains) = _shipped(filename)
        assert name == raw["controller"] and set(gains) == set(raw) - {"controller", "control"}
        for k, v in gains.items():
            np.testing.assert_array_equal(np.asarray(v), np.asarray(raw[k], dtype=np.float64), err_msg=f"{filename} {k}")
    for controller, filename in DEFAULT_FILES.items():
        for k, v in default_gains(controller).items():
            np.testing.assert_array_equal(np.asarray(v), np.asarray(_shipped(filename)[1][1][k]))


def test_rise_table1_file_is_the_paper_table():
    """rise_table1.json read directly against Table I as typed from the paper."""
    name, gains = _shipped("rise_table1.json")[1]
    assert name == "rise" and set(gains) == set(TABLE_I)
    for k, expected in TABLE_I.items():
        np.testing.assert_allclose(np.asarray(gains[k]), np.asarray(expected, np.float64), rtol=1e-12, err_msg=k)


def test_hand_tuned_file_is_table_i_with_four_changes():
    name, gains = _shipped("rise_hand_tuned.json")[1]
    assert name == "rise"
    for k, table in TABLE_I.items():
        expected = HAND_TUNED_CHANGES.get(k, table)
        np.testing.assert_allclose(np.asarray(gains[k]), np.asarray(expected, np.float64), rtol=1e-12, err_msg=k)
    assert theorem2_violations("rise", gains, 2) == []  # what the changes are for


@pytest.mark.parametrize("filename", sorted(SEARCH_STARTS))
def test_searched_files_scale_their_start_by_one_factor_per_gain(filename):
    from pathlib import Path

    start = SEARCH_STARTS[filename]
    if start is None:
        initial = TABLE_I
    else:
        initial = json.loads((Path(__file__).parents[1] / "experiments" / "hand_tune_logs" / start).read_text())
    _, gains = _shipped(filename)[1]
    changed = 0
    for k, v in gains.items():
        ratio = np.asarray(v) / np.asarray(initial[k], np.float64)
        factor = float(np.ravel(ratio)[0])
        np.testing.assert_allclose(ratio, factor, rtol=1e-12, err_msg=k)  # one factor for the whole gain
        assert min(abs(factor - f) for f in SEARCH_FACTORS) < 1e-12, (k, factor)
        changed += factor != 1.0
    assert changed >= 3  # the search did move the gains


def test_controller_argument_fills_in_a_missing_controller_entry(tmp_path):
    doc = raw_defaults("dob")
    del doc["controller"]
    path = write_json(tmp_path, doc)
    assert load_gains(path, 2, controller="dob")[0] == "dob"
    with pytest.raises(GainsError, match=r"missing entry 'controller' \(one of rise, dob, asmc\)"):
        load_gains(path, 2)


# ---------------------------------------------------------------- bad files


def _drop(name):
    def edit(doc):
        del doc[name]

    return edit


def _set(name, value):
    def edit(doc):
        doc[name] = value

    return edit


BAD = {
    "missing_entry": ("rise", _drop("Lambda_f3"), r"rise gains missing entries: Lambda_f3"),
    "missing_scalar": ("rise", _drop("rho_u"), r"missing entries: rho_u"),
    "short_u": ("rise", _set("K_up", [6.0]), r"entry K_up must have 2 entries \(x, y\), got 1"),
    "long_f": (
        "dob",
        _set("K_fd", [1.0] * 7),
        r"entry K_fd must have 6 entries \(z, roll, pitch, yaw, joint1, joint2\), got 7",
    ),
    "scalar_as_list": ("rise", _set("rho_f", [0.05, 0.05]), r"entry rho_f must be a single number"),
    "zero_entry": ("rise", _set("Lambda_u2", [3.0, 0.0]), r"entry Lambda_u2 must be positive and finite"),
    "negative_entry": ("asmc", _set("Gamma_f", [1, 1, 1, -1, 1, 1]), r"entry Gamma_f must be positive and finite"),
    "negative_scalar": ("rise", _set("rho_u", -0.1), r"entry rho_u must be positive and finite"),
    "nan_entry": (
        "rise",
        _set("K_f", [0.1, float("nan"), 0.6, 0.6, 0.1, 0.1]),
        r"entry K_f must be positive and finite",
    ),
    "inf_entry": ("dob", _set("limit_u", [float("inf"), 1.0]), r"entry limit_u must be positive and finite"),
    "not_numbers": ("rise", _set("K_ud", ["four", "four"]), r"entry K_ud must be numbers"),
    "unknown_entry": ("rise", _set("K_extra", [1.0, 1.0]), r"unknown entries for rise: K_extra"),
    "entry_of_other_controller": ("rise", _set("eps_u", [0.1, 0.1]), r"unknown entries for rise: eps_u"),
    "unknown_controller": (
        "rise",
        _set("controller", "pid"),
        r"unknown controller 'pid'; choose one of rise, dob, asmc",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_load_gains_rejects(tmp_path, case):
    controller, edit, pattern = BAD[case]
    doc = raw_defaults(controller)
    edit(doc)
    path = write_json(tmp_path, doc, f"{case}.json")
    with pytest.raises(GainsError, match=pattern) as info:
        load_gains(path, 2, warn=False)
    assert str(info.value).startswith(f"{path}: "), "the message must name the file"
    assert isinstance(info.value, ValueError)


def test_nan_literal_in_json(tmp_path):
    """JSON files may contain NaN (Python's json writes it); it is rejected, naming the entry."""
    text = json.dumps(raw_defaults("rise")).replace('"rho_f": 0.05', '"rho_f": NaN')
    assert "NaN" in text
    with pytest.raises(GainsError, match=r"entry rho_f must be positive and finite, got nan"):
        load_gains(write_json(tmp_path, text), 2, warn=False)


def test_wrong_controller(tmp_path):
    path = write_json(tmp_path, raw_defaults("dob"))
    with pytest.raises(GainsError, match=r"gains are for 'dob', but controller 'rise' was asked for"):
        load_gains(path, 2, controller="rise")


def test_wrong_number_of_joints(tmp_path):
    path = write_json(tmp_path, raw_defaults("rise", n_joints=2))
    with pytest.raises(GainsError, match=r"entry K_fp must have 7 entries \(.*joint3\), got 6"):
        load_gains(path, 3, warn=False)


def test_invalid_json(tmp_path):
    path = write_json(tmp_path, '{"controller": "rise", "K_up": [6, 6],,}')
    with pytest.raises(GainsError, match=rf"^{re.escape(str(path))}: not valid JSON \(.* at line 1\)"):
        load_gains(path, 2)


def test_json_not_an_object(tmp_path):
    path = write_json(tmp_path, "[1, 2, 3]")
    with pytest.raises(GainsError, match=r"a gains file is a JSON object of named entries"):
        load_gains(path, 2)


def test_missing_file(tmp_path):
    path = tmp_path / "nope.json"
    with pytest.raises(GainsError, match=rf"^{re.escape(str(path))}: cannot read gains file \(No such file"):
        load_gains(path, 2)


def test_gains_error_is_a_value_error():
    assert issubclass(GainsError, ValueError)


def test_validate_gains_names_the_source():
    doc = raw_defaults("asmc")
    doc["A_u"] = [1.0, 2.0, 3.0]
    with pytest.raises(GainsError, match=r"^my gains: entry A_u must have 2 entries"):
        validate_gains("asmc", doc, 2, source="my gains")


def test_non_string_controller_is_a_gains_error(tmp_path):
    doc = raw_defaults("rise")
    doc["controller"] = ["rise"]
    with pytest.raises(GainsError, match="controller"):
        load_gains(write_json(tmp_path, doc), 2, warn=False)


def test_binary_file_is_a_gains_error(tmp_path):
    path = tmp_path / "blob.json"
    path.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(GainsError, match=re.escape(str(path))):
        load_gains(path, 2)


# ---------------------------------------------------------------- Theorem 2


def test_theorem2_on_table_i_names_exactly_the_joints():
    bad = theorem2_violations("rise", default_gains("rise"), 2)
    assert [b.split("=")[0] for b in bad] == list(JOINT_VIOLATIONS)
    assert all(b.endswith("=0.1") for b in bad)


def test_theorem2_other_arms_and_controllers():
    bad = theorem2_violations("rise", gains_for_joints("rise", 4), 4)
    assert [b.split("=")[0] for b in bad] == [f"Lambda_f2[joint{i}]" for i in range(1, 5)]
    assert theorem2_violations("rise", gains_for_joints("rise", 0), 0) == []
    for controller in ("dob", "asmc"):
        assert theorem2_violations(controller, default_gains(controller), 2) == []


def test_theorem2_boundary_and_u_channels():
    gains = dict(default_gains("rise"))
    gains["Lambda_f2"] = jnp.asarray([3.0, 0.8, 0.8, 0.8, 0.5, 0.51])  # 2 * 0.5 = 1 is not > 1
    gains["Lambda_u2"] = jnp.asarray([0.2, 3.0])
    bad = theorem2_violations("rise", gains, 2)
    assert [b.split("=")[0] for b in bad] == ["Lambda_u2[x]", "Lambda_f2[joint1]"]


def test_warn_theorem2_warns_naming_the_channels():
    gains = default_gains("rise")
    with pytest.warns(UserWarning, match=r"2\*Lambda_2 > 1") as record:
        warn_theorem2("rise", gains, 2)
    message = str(record[0].message)
    for name in JOINT_VIOLATIONS:
        assert name in message
    assert "Lambda_f2[z]" not in message and "Lambda_u2" not in message


def test_warn_theorem2_silent_when_satisfied(no_warnings):
    gains = dict(default_gains("rise"))
    gains["Lambda_f2"] = jnp.full(6, 0.8)
    warn_theorem2("rise", gains, 2)
    warn_theorem2("dob", default_gains("dob"), 2)


def test_load_gains_warns_and_still_returns(tmp_path):
    path = write_json(tmp_path, raw_defaults("rise"))
    with pytest.warns(UserWarning, match=re.escape("Lambda_f2[joint1]")) as record:
        controller, gains = load_gains(path, 2)
    assert any(all(name in str(w.message) for name in JOINT_VIOLATIONS) for w in record)
    assert controller == "rise"
    np.testing.assert_allclose(np.asarray(gains["Lambda_f2"]), TABLE_I["Lambda_f2"], rtol=1e-12)


def test_load_gains_warn_false_is_silent(tmp_path, no_warnings):
    path = write_json(tmp_path, raw_defaults("rise"))
    load_gains(path, 2, warn=False)
    default_gains("rise")  # warn=False by default


def test_default_gains_warn_true():
    with pytest.warns(UserWarning, match=re.escape("Lambda_f2[joint2]")):
        default_gains("rise", warn=True)


def test_channel_names():
    assert channel_names(2) == {"u": ["x", "y"], "f": ["z", "roll", "pitch", "yaw", "joint1", "joint2"]}
    assert channel_names(0)["f"] == ["z", "roll", "pitch", "yaw"]


@pytest.mark.parametrize("bad", [True, "0.1", [0.1, "x"]])
def test_booleans_and_strings_are_not_gains(tmp_path, bad):
    from rise_jax.controllers.gains import GainsError, default_gains, save_gains

    path = tmp_path / "g.json"
    save_gains(path, "rise", default_gains("rise"))
    doc = json.loads(path.read_text())
    doc["rho_u"] = bad
    path.write_text(json.dumps(doc))
    with pytest.raises(GainsError, match="rho_u"):
        load_gains(path, 2, warn=False)


# --- the command filter a gains file carries ------------------------------------------------


def test_a_gains_file_carries_its_command_filter(tmp_path):
    _, gains = load_gains(DATA / "rise_table1.json", 2)
    path = tmp_path / "g.json"
    save_gains(path, "rise", gains, control={"filter_wn": 20.0, "attitude_reference": "filtered"})
    assert load_gains_control(path) == {"filter_wn": 20.0, "attitude_reference": "filtered"}
    _, again = load_gains(path, 2)  # the gains themselves read as before
    assert all(np.array_equal(np.asarray(again[k]), np.asarray(gains[k])) for k in gains)
    save_gains(path, "rise", gains)  # no control entry: none written, none read
    assert "control" not in json.loads(path.read_text())
    assert load_gains_control(path) == {}


@pytest.mark.parametrize(
    "block, message",
    [
        ({"filter_wn": -1.0}, "control.filter_wn"),
        ({"filter_wn": "fast"}, "control.filter_wn must be a number"),
        ({"filter_wn": True}, "control.filter_wn must be a number"),
        ({"attitude_reference": "sideways"}, "control.attitude_reference"),
        ({"filter_zeta": 0}, "control.filter_zeta"),
        ({"sign": "smooth"}, "unknown keys sign"),
        ([20.0], "entry control must be an object"),
    ],
)
def test_a_bad_control_entry_is_one_clear_error(tmp_path, block, message):
    doc = json.loads((DATA / "rise_table1.json").read_text()) | {"control": block}
    path = tmp_path / "g.json"
    path.write_text(json.dumps(doc))
    for read in (lambda: load_gains(path, 2), lambda: load_gains_control(path)):
        with pytest.raises(GainsError, match=re.escape(message)):
            read()


def test_a_huge_integer_in_the_control_entry_is_refused(tmp_path):
    text = (DATA / "rise_table1.json").read_text().rstrip().rstrip("}") + ', "control": {"filter_wn": ' + "9" * 400 + "}}"
    path = tmp_path / "g.json"
    path.write_text(text)
    with pytest.raises(GainsError, match="control.filter_wn"):
        load_gains_control(path)


def test_flags_win_over_the_gains_file_and_the_file_over_the_defaults(tmp_path):
    _, gains = load_gains(DATA / "rise_table1.json", 2)
    path = tmp_path / "g.json"
    save_gains(path, "rise", gains, control={"filter_wn": 20.0, "attitude_reference": "filtered"})
    parser = argparse.ArgumentParser()
    common.add_problem_flags(parser)
    common.add_rollout_flags(parser)
    parser.add_argument("--gains")

    def control(*argv):
        args = parser.parse_args([*argv])
        return common.rollout_settings(args, 1.0, control=common.gains_control(args)).control

    assert (control().filter_wn, control().attitude_reference) == (100.0, "auto")  # shipped gains: the defaults
    assert (control("--gains", str(path)).filter_wn, control("--gains", str(path)).attitude_reference) == (20.0, "filtered")
    flagged = control("--gains", str(path), "--filter-wn", "30")
    assert (flagged.filter_wn, flagged.attitude_reference) == (30.0, "filtered")
    other = tmp_path / "h.json"
    save_gains(other, "rise", gains)
    args = parser.parse_args([])
    with pytest.raises(common.UsageError, match="ask for different command filters"):
        common.gains_control(args, [str(path), str(other)])
    args = parser.parse_args(["--filter-wn", "30", "--attitude-reference", "raw"])
    assert common.gains_control(args, [str(path), str(other)]) in ({}, {"filter_wn": 20.0, "attitude_reference": "filtered"})
