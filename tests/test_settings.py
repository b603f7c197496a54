"""SimSettings: four groups (numerics, vehicle, memory, judging) and the controller's settings,
built and read under the fields' own names as well as by group."""

import dataclasses
import math

import jax
import pytest

import rise_jax
from rise_jax.controllers import ControlSettings
from rise_jax.loop.realism import IDEAL, Realism, load_realism
from rise_jax.loop.rollout import GROUPS, Judging, Memory, Numerics, SimSettings, Vehicle

FLAT = {
    "numerics": ("duration", "dt", "control_every"),
    "vehicle": ("realism", "saturate", "noise_q", "noise_qd"),
    "memory": ("record", "checkpoint_every", "remat_step"),
    "judging": ("final_window", "thrust_margin", "tilt_margin", "max_position_error"),
}


def test_the_groups_hold_the_fields_they_are_named_for():
    assert {name: tuple(f.name for f in dataclasses.fields(cls)) for name, cls in GROUPS.items()} == FLAT
    assert [f.name for f in dataclasses.fields(SimSettings)] == [*FLAT, "control"]
    for name in ("Numerics", "Vehicle", "Memory", "Judging", "SimSettings"):
        assert getattr(rise_jax, name) is getattr(rise_jax.loop.rollout, name) and name in rise_jax.__all__


def test_flat_keywords_build_the_same_settings_as_groups():
    flat = SimSettings(duration=5.0, saturate=True, record=False)
    grouped = SimSettings(numerics=Numerics(duration=5.0), vehicle=Vehicle(saturate=True), memory=Memory(record=False))
    assert flat == grouped and hash(flat) == hash(grouped)
    assert flat.numerics == Numerics(duration=5.0) and flat.judging == Judging() and flat.control == ControlSettings()
    # a field given by name changes that field of the group passed with it
    both = SimSettings(numerics=Numerics(dt=5e-4, control_every=2), duration=2.0)
    assert both.numerics == Numerics(duration=2.0, dt=5e-4, control_every=2)
    assert SimSettings() == SimSettings(numerics=Numerics(), vehicle=Vehicle(), memory=Memory(), judging=Judging())


def test_every_field_reads_under_its_own_name():
    settings = SimSettings(duration=0.3, dt=5e-4, control_every=2, final_window=0.1, record=False, saturate=True,
                           noise_q=1e-4, noise_qd=1e-3, checkpoint_every=100, remat_step=True, thrust_margin=0.3,
                           tilt_margin=0.5, max_position_error=math.inf)  # fmt: skip
    for group, names in FLAT.items():
        for name in names:
            assert getattr(settings, name) == getattr(getattr(settings, group), name)
    assert settings.realism is IDEAL
    assert settings.control_period == pytest.approx(1e-3) and settings.n_steps == 300
    assert settings.controller_settings.dt == settings.control_period
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.duration = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.numerics = Numerics()


def test_replace_changes_fields_and_groups_and_checks_them():
    base = SimSettings(duration=2.0, checkpoint_every=100)
    assert base.replace(record=False).memory == Memory(record=False, checkpoint_every=100)
    assert base.replace(memory=Memory()).memory == Memory()
    assert base.replace(dt=5e-4).n_steps == 4000 and base.n_steps == 2000
    lab = Realism(name="lab-like", rotors="hex_x")
    assert base.replace(realism=lab).vehicle == Vehicle(realism=lab)
    assert base.replace(control=ControlSettings(sign="smooth")).control.sign == "smooth"
    assert dataclasses.replace(base, duration=3.0) == base.replace(duration=3.0)  # the standard library's too
    with pytest.raises(ValueError, match="shorter than one control period"):
        base.replace(duration=1e-4)
    with pytest.raises(TypeError, match="unexpected keyword argument 'durations'"):
        base.replace(durations=1.0)
    with pytest.raises(TypeError, match="numerics must be a Numerics"):
        SimSettings(numerics=Memory())
    with pytest.raises(TypeError):
        SimSettings(15.0)  # keywords only


@pytest.mark.parametrize(("group", "changes", "message"), [
    (Numerics, {"dt": 0.0}, "dt must be a finite positive number"),
    (Numerics, {"duration": math.inf}, "duration must be a finite positive number"),
    (Numerics, {"control_every": 2.5}, "control_every must be a positive integer"),
    (Numerics, {"duration": 1e-4}, "shorter than one control period"),
    (Numerics, {"dt": 1e-9, "duration": 1.0}, "too many"),
    (Vehicle, {"noise_q": -1.0}, "measurement noise levels"),
    (Vehicle, {"noise_qd": math.inf}, "measurement noise levels"),
    (Memory, {"checkpoint_every": -1}, "checkpoint_every must be a non-negative integer"),
    (Judging, {"final_window": 0.0}, "final_window must be positive"),
    (Judging, {"max_position_error": 0.0}, "max_position_error must be positive"),
    (Judging, {"tilt_margin": 2.0}, "tilt_margin in"),
])  # fmt: skip
def test_each_group_checks_its_own_fields(group, changes, message):
    with pytest.raises(ValueError, match=message):
        group(**changes)
    with pytest.raises(ValueError, match=message):
        SimSettings(**changes)


def test_as_dict_lists_every_field_under_its_own_name():
    settings = SimSettings(duration=2.0, record=False)
    doc = settings.as_dict()
    assert set(doc) == {name for names in FLAT.values() for name in names} | {"control"}
    assert doc["duration"] == 2.0 and doc["record"] is False and doc["control"] == dataclasses.asdict(settings.control)
    assert set(settings.as_dict(without=("memory",))) == set(doc) - set(FLAT["memory"])


def test_settings_are_a_static_argument_of_jit():
    scaled = jax.jit(lambda x, settings: x * settings.n_steps, static_argnums=1)
    assert float(scaled(1.0, SimSettings(duration=2.0))) == 2000.0
    assert float(scaled(1.0, SimSettings(numerics=Numerics(duration=2.0)))) == 2000.0


def test_the_settings_block_of_a_summary_is_the_one_written_before_the_groups():
    """summary.json's "settings" (rise_jax.reports.montecarlo_report.settings_dict), pinned."""
    from rise_jax.reports.montecarlo_report import settings_dict

    settings = SimSettings(numerics=Numerics(duration=0.3, dt=5e-4, control_every=2), vehicle=Vehicle(saturate=True),
                           judging=Judging(final_window=0.1, max_position_error=math.inf),
                           control=ControlSettings(filter_wn=80.0))  # fmt: skip
    assert settings_dict(settings) == {
        "duration_s": 0.3, "dt_s": 0.0005, "control_every": 2, "final_window_s": 0.1, "max_position_error_m": None,
        "saturate": True, "control": {"dt": 0.001, "sign": "exact", "sign_eps": 0.01, "filter_wn": 80.0,
                                      "filter_zeta": 1.0, "attitude_reference": "auto"},
        "realism": "ideal",
    }  # fmt: skip
    assert settings_dict(settings.replace(realism=load_realism("lab")))["realism"] == "lab"
