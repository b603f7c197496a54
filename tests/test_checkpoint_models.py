"""A tuning run's fingerprint covers every number of the model, its rotors included, and the
rollout settings that change what a rollout computes."""

import dataclasses
import math
from pathlib import Path

import rise_jax
from rise_jax.controllers import ControlSettings
from rise_jax.controllers.gains import default_gains
from rise_jax.loop.realism import Realism
from rise_jax.loop.rollout import Judging, Memory, Numerics, SimSettings, Vehicle
from rise_jax.scenarios.references import paper_scenario
from tuning.checkpoint import _hash_leaves, _model_leaves, run_fingerprint
from tuning.loss import LossConfig
from tuning.parametrize import GainParametrization
from tuning.tuner import Problem, TuneConfig

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "hexarotor_arm" / "robot.urdf"


def test_a_model_with_rotors_has_a_fingerprint_that_covers_them():
    model, nominal = rise_jax.load_model(str(EXAMPLE))
    assert model.rotors is not None
    with_rotors = _hash_leaves(_model_leaves(model), nominal)
    without = _hash_leaves(_model_leaves(dataclasses.replace(model, rotors=None)), nominal)
    stronger = dataclasses.replace(model.rotors, thrust_max=model.rotors.thrust_max * 1.01)
    other = _hash_leaves(_model_leaves(dataclasses.replace(model, rotors=stronger)), nominal)
    assert len({with_rotors, without, other}) == 3
    renamed = dataclasses.replace(model, name="another name")
    assert _hash_leaves(_model_leaves(renamed), nominal) == with_rotors  # names are not numbers


def test_options_at_their_defaults_are_not_in_the_fingerprint():
    """A checkpoint that does not name an option which runs as before at its default
    (the tool-point weight, the selection stream, counted evaluations, CMA restarts) resumes."""

    model, nominal = rise_jax.paper_model()
    gains = default_gains("rise")
    problem = Problem(model, nominal, paper_scenario(2), "rise", gains, SimSettings(duration=0.05))
    param = GainParametrization("rise", gains)
    plain = run_fingerprint(problem, TuneConfig(), param)
    for key in ("selection_stream", "count_evaluations", "cma_restarts", "loss.tool_weight"):
        assert key not in plain
    assert run_fingerprint(problem, TuneConfig(cma_restarts=2), param)["cma_restarts"] == 2
    weighted = dataclasses.replace(problem, loss=LossConfig(tool_weight=10.0))
    assert run_fingerprint(weighted, TuneConfig(), param)["loss.tool_weight"] == 10.0


# The settings entries of run_fingerprint as the release before the settings groups wrote
# them: a checkpoint written then must resume, so these must not change.
PINNED_DEFAULT = {
    "settings.duration": 15.0, "settings.dt": 0.001, "settings.control_every": 1, "settings.final_window": 5.0,
    "settings.control.filter_wn": 100.0, "settings.control.filter_zeta": 1.0,
    "settings.control.attitude_reference": "auto", "settings.realism.name": "ideal", "settings.realism.sensor": None,
    "settings.realism.estimator": None, "settings.realism.rotors": None, "settings.realism.time_constants": None,
    "settings.realism.joint_time_constant": 0.0, "settings.realism.joint_speed_limit": "inf",
    "settings.realism.spread.motor_time_constant": 0.0, "settings.realism.spread.noise": [1.0, 1.0],
    "settings.realism.spread.latency": [0, 0], "settings.realism.source": "<built in>", "settings.saturate": False,
    "settings.noise_q": 0.0, "settings.noise_qd": 0.0, "settings.thrust_margin": 0.25, "settings.tilt_margin": 0.4,
    "settings.max_position_error": 2.0,
}  # fmt: skip
PINNED_OTHER = {
    "settings.duration": 0.3, "settings.dt": 0.0005, "settings.control_every": 2, "settings.final_window": 0.1,
    "settings.control.filter_wn": 80.0, "settings.control.filter_zeta": 0.8,
    "settings.control.attitude_reference": "raw", "settings.realism.name": "pinned", "settings.realism.sensor": None,
    "settings.realism.estimator": None, "settings.realism.rotors": "hex_x",
    "settings.realism.time_constants": [0.02, 0.04], "settings.realism.joint_time_constant": 0.005,
    "settings.realism.joint_speed_limit": 4.8, "settings.realism.spread.motor_time_constant": 0.0,
    "settings.realism.spread.noise": [1.0, 1.0], "settings.realism.spread.latency": [0, 0],
    "settings.realism.source": "<built in>", "settings.saturate": True, "settings.noise_q": 0.0001,
    "settings.noise_qd": 0.001, "settings.thrust_margin": 0.3, "settings.tilt_margin": 0.5,
    "settings.max_position_error": "inf",
}  # fmt: skip


def _other_settings(**changes):
    values = {
        "duration": 0.3, "dt": 5e-4, "control_every": 2, "final_window": 0.1, "record": False,
        "control": ControlSettings(sign="smooth", sign_eps=0.05, filter_wn=80.0, filter_zeta=0.8, attitude_reference="raw"),
        "realism": Realism(name="pinned", rotors="hex_x", time_constants=(0.02, 0.04), joint_time_constant=0.005,
                           joint_speed_limit=4.8),
        "saturate": True, "noise_q": 1e-4, "noise_qd": 1e-3, "checkpoint_every": 100, "remat_step": True,
        "thrust_margin": 0.3, "tilt_margin": 0.5, "max_position_error": math.inf,
    }  # fmt: skip
    return SimSettings(**{**values, **changes})


def _settings_print(settings):
    model, nominal = rise_jax.paper_model()
    gains = default_gains("rise")
    problem = Problem(model, nominal, paper_scenario(2), "rise", gains, settings)
    fingerprint = run_fingerprint(problem, TuneConfig(), GainParametrization("rise", gains))
    return {k: v for k, v in fingerprint.items() if k.startswith("settings.")}


def test_the_settings_fingerprint_is_the_one_checkpoints_were_written_with():
    assert _settings_print(SimSettings()) == PINNED_DEFAULT
    assert _settings_print(_other_settings()) == PINNED_OTHER
    grouped = SimSettings(
        numerics=Numerics(duration=0.3, dt=5e-4, control_every=2),
        vehicle=Vehicle(realism=_other_settings().realism, saturate=True, noise_q=1e-4, noise_qd=1e-3),
        memory=Memory(record=False, checkpoint_every=100, remat_step=True),
        judging=Judging(final_window=0.1, thrust_margin=0.3, tilt_margin=0.5, max_position_error=math.inf),
        control=_other_settings().control,
    )  # fmt: skip
    assert _settings_print(grouped) == PINNED_OTHER


def test_the_memory_group_and_the_tuners_own_settings_are_left_out_of_the_fingerprint():
    """How a rollout is computed (SimSettings.memory) never makes a checkpoint another run's;
    every field of the other groups does."""
    base = _other_settings()
    for memory in (Memory(), Memory(record=True, checkpoint_every=7, remat_step=False)):
        assert _settings_print(base.replace(memory=memory)) == PINNED_OTHER
    assert _settings_print(base.replace(control=ControlSettings(sign="exact", dt=0.01, filter_wn=80.0, filter_zeta=0.8,
                                                                attitude_reference="raw"))) == PINNED_OTHER  # fmt: skip
    changes = {"duration": 0.4, "dt": 1e-3, "control_every": 1, "saturate": False, "noise_q": 0.0, "noise_qd": 0.0,
               "final_window": 0.2, "thrust_margin": 0.2, "tilt_margin": 0.3, "max_position_error": 1.0}  # fmt: skip
    for name, value in changes.items():
        assert _settings_print(base.replace(**{name: value}))[f"settings.{name}"] != PINNED_OTHER[f"settings.{name}"]
