"""A tuning run's fingerprint covers every number of the model, its rotors included."""

import dataclasses
from pathlib import Path

import rise_jax
from tuning.checkpoint import _hash_leaves, _model_leaves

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
