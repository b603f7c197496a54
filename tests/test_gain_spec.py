"""Each controller module's GAIN_SPEC against what is derived from it: the shipped gains
files, array shapes per joint count, the CLI's --controller choices. No rollouts."""

import json
from importlib import resources

import numpy as np
import pytest

from rise_jax.cli.main import build_parser, commands
from rise_jax.controllers import CONTROLLER_FACTORIES, CONTROLLERS, REGISTRY, gain_spec
from rise_jax.controllers.gains import DEFAULT_FILES, GAIN_SPECS, GainsError, default_gains, validate_gains
from rise_jax.controllers.spec import SUBSYSTEMS, Gain, GainSpec, channel_names


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_spec_matches_the_shipped_gains_file(controller):
    spec = gain_spec(controller)
    assert spec.controller == controller
    raw = json.loads((resources.files("rise_jax.data") / "gains" / DEFAULT_FILES[controller]).read_text())
    assert raw["controller"] == controller
    assert [k for k in raw if k != "controller"] == list(spec.names)  # same names, same order
    gains = default_gains(controller)
    assert set(gains) == set(spec.names)
    for name in spec.names:
        assert np.shape(gains[name]) == spec.shape(name, 2)


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("n_joints", [1, 2, 3])
def test_shapes_follow_the_joint_count(controller, n_joints):
    spec = gain_spec(controller)
    sizes = {"u": (2,), "f": (4 + n_joints,), "scalar": ()}
    assert {name: spec.shape(name, n_joints) for name in spec.names} == {
        name: sizes[group] for name, group in spec.groups.items()
    }
    assert {len(channel_names(n_joints)[s]) for s in SUBSYSTEMS} == {2, 4 + n_joints}
    ones = {name: np.ones(spec.shape(name, n_joints)) for name in spec.names}
    assert set(validate_gains(controller, ones, n_joints)) == set(spec.names)
    vector = next(name for name in spec.names if spec.shape(name, n_joints))
    with pytest.raises(GainsError, match=f"entry {vector} must have"):
        validate_gains(controller, {**ones, vector: np.ones(spec.shape(vector, n_joints)[0] + 1)}, n_joints)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_both_subsystems_have_the_same_law_gains(controller):
    spec = gain_spec(controller)
    u, f = (spec.law_names(s) for s in SUBSYSTEMS)
    assert set(u) == set(f)
    assert sorted(list(u.values()) + list(f.values())) == sorted(spec.names)


def test_registry_is_the_one_list_of_controllers():
    assert CONTROLLERS == tuple(REGISTRY) == tuple(GAIN_SPECS) == tuple(DEFAULT_FILES) == tuple(CONTROLLER_FACTORIES)
    for name, (builder, spec) in REGISTRY.items():
        assert CONTROLLER_FACTORIES[name] is builder
        assert GAIN_SPECS[name] == spec.groups
    with pytest.raises(ValueError, match="unknown controller 'pid'; choose one of rise, dob, asmc"):
        gain_spec("pid")


def test_cli_controller_choices_are_the_registry():
    parser = build_parser(commands())
    subparsers = next(a for a in parser._actions if a.choices and hasattr(a, "add_parser"))
    choices = {
        command: tuple(action.choices)
        for command, sub in subparsers.choices.items()
        for action in sub._actions
        if "--controller" in action.option_strings and action.choices is not None
    }
    assert {"gains", "simulate"} <= set(choices)
    assert set(choices.values()) == {CONTROLLERS}


def test_a_spec_needs_no_registration():
    spec = GainSpec(
        controller="pd",
        default_file="pd.json",
        gains=(Gain("K_up", "u", "kp"), Gain("K_fp", "f", "kp"), Gain("w", "f", "w", scalar=True)),
    )
    assert spec.groups == {"K_up": "u", "K_fp": "f", "w": "scalar"}
    assert [spec.shape(n, 3) for n in spec.names] == [(2,), (7,), ()]
    assert spec.law_names("f") == {"kp": "K_fp", "w": "w"}
    assert "pd" not in CONTROLLERS


@pytest.mark.parametrize(
    "gains",
    [
        (Gain("K", "u", "k"), Gain("K", "f", "k")),  # a name twice
        (Gain("K_u", "u", "k"), Gain("L_u", "u", "k")),  # a role twice in one subsystem
        (Gain("K", "x", "k"),),  # no such subsystem
        (Gain("rho", "u", "rho", scalar=True, input_level=True),),  # a scalar has no channel inertia
    ],
)
def test_a_malformed_spec_is_refused(gains):
    with pytest.raises(ValueError, match="bad: "):
        GainSpec(controller="bad", default_file="bad.json", gains=gains)
