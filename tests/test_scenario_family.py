"""Scenario families: point families equal scenario files, samples stay in their ranges and
under their speed/acceleration caps, draws depend only on their index, bad files fail clearly."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rise_jax.scenarios.scenario_family import default_family, load_family, parse_family, sample_scenarios
from rise_jax.scenarios.scenario_file import load_scenario, shipped_scenario


def test_a_scenario_file_is_a_point_family():
    path = shipped_scenario("figure_eight")
    scenario, _ = load_scenario(path, 2)
    family = load_family(path, 2)
    drawn = sample_scenarios(family, jax.random.key(0), [3])
    for a, b in zip(jax.tree.leaves(scenario), jax.tree.leaves(drawn)):
        np.testing.assert_allclose(np.asarray(b)[0], np.asarray(a), rtol=0, atol=1e-15)


def test_samples_lie_in_their_ranges_and_under_the_caps():
    family = default_family(2)
    batch = sample_scenarios(family, jax.random.key(1), np.arange(64))
    ref, low, high = batch.reference, family.reference.low, family.reference.high
    assert np.all(np.asarray(ref.omega) >= low.omega - 1e-12) and np.all(np.asarray(ref.omega) <= high.omega + 1e-12)
    assert np.all(np.asarray(ref.phase) >= low.phase) and np.all(np.asarray(ref.phase) <= high.phase)
    # Amplitudes may only shrink below their range (the caps), never grow beyond it.
    assert np.all(np.abs(np.asarray(ref.amplitude)) <= np.maximum(np.abs(low.amplitude), np.abs(high.amplitude)) + 1e-12)
    t = jnp.linspace(0.0, 20.0, 2001)
    for i in range(8):
        one = jax.tree.map(lambda x: x[i], ref)
        _, velocity, acceleration = jax.vmap(lambda s: one.derivatives(s, order=2))(t)
        for c in (0, 1):  # x, y carry the 1 m/s and 1 m/s^2 caps
            assert np.max(np.abs(np.asarray(velocity)[:, c])) <= 1.0 + 1e-9
            assert np.max(np.abs(np.asarray(acceleration)[:, c])) <= 1.0 + 1e-9
    # Different draws differ; the same index gives the same trajectory in any batch.
    assert not np.allclose(np.asarray(ref.phase)[0], np.asarray(ref.phase)[1])
    again = sample_scenarios(family, jax.random.key(1), [5, 17])
    np.testing.assert_array_equal(np.asarray(again.reference.phase), np.asarray(ref.phase)[[5, 17]])


def test_a_rollout_vmaps_over_sampled_scenarios(no_arm):
    """Sampled scenarios stack into a batch one vmapped rollout runs; each draw its own flight.
    On the arm-less multirotor (the batching does not depend on the arm; it compiles faster)."""
    from rise_jax.controllers.gains import default_gains
    from rise_jax.loop.rollout import OK, SimSettings, make_rollout

    model, nominal = no_arm
    batch = sample_scenarios(default_family(0), jax.random.key(2), np.arange(3))
    run = jax.jit(jax.vmap(make_rollout(model, "rise", SimSettings(duration=0.05, record=False)), (None, None, None, 0)))
    metrics = run(nominal, nominal, default_gains("rise", model, nominal), batch).metrics
    assert np.all(np.asarray(metrics.status) == OK)
    assert len(set(np.round(np.asarray(metrics.tracking_cost), 15))) == 3


@pytest.mark.parametrize(
    "doc, needle",
    [
        ({"reference": {"x": {"terms": [{"amplitude": [1.0, 0.5], "omega": 1.0}]}}}, "low > high"),
        ({"reference": {"x": {"terms": [{"amplitude": [1.0, 2.0, 3.0], "omega": 1.0}]}}}, "[low, high]"),
        ({"reference": {"x": {"max_speed": 0}}}, "max_speed"),
        ({"reference": {"x": {"speed": 1}}}, "unknown key"),
        ({"reference": {"q": {}}}, "unknown reference channel"),
        ({"reference": {"x": {"terms": [{"amplitude": 1.0, "omega": [-1.0, 1.0]}]}}}, ">= 0"),
        ({"duration": 0}, "duration"),
    ],
)
def test_bad_family_fails_with_one_line(doc, needle):
    with pytest.raises(ValueError) as exc:
        parse_family(doc, 2, source="f.toml")
    assert needle in str(exc.value) and "\n" not in str(exc.value) and str(exc.value).startswith("f.toml")
