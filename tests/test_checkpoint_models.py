"""A tuning run's fingerprint covers every number of the model, its rotors included."""

import dataclasses
from pathlib import Path

import rise_jax
from rise_jax.gains import default_gains
from rise_jax.references import paper_scenario
from rise_jax.rollout import SimSettings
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
