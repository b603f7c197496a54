"""The shipped tuned gains (rise_tuned.json, dob_tuned.json, asmc_tuned.json, and
rise_lab_tuned.json and rise_lab_wide_tuned.json for the lab vehicle).

They were produced by ``python -m experiments.tuning_headline`` (docs/results.md). The
fast checks: each file loads, stays inside the control-rate limit on draws it was not
tuned on, and the RISE file keeps Theorem 2 and beats Table I on a short horizon. The
full claim (500 draws, 15 s) is the experiment; a 32-draw, 15 s version runs under -m slow.
"""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax.analysis.control_rate import make_rate_factors
from rise_jax.batch.montecarlo import run_montecarlo
from rise_jax.batch.uncertainty import UncertaintySpec, sample_draws
from rise_jax.controllers import ControlSettings
from rise_jax.controllers.gains import load_gains, load_gains_control, theorem2_violations
from rise_jax.loop.realism import load_realism
from rise_jax.loop.rollout import OK, SimSettings, make_rollout
from rise_jax.scenarios.references import Scenario, paper_scenario

TUNED = {"rise": "rise_tuned.json", "dob": "dob_tuned.json", "asmc": "asmc_tuned.json"}
GAINS_DIR = Path(rise_jax.__file__).parent / "data" / "gains"


def _load(controller):
    return {k: jnp.asarray(v) for k, v in load_gains(GAINS_DIR / TUNED[controller], 2, controller, warn=False)[1].items()}


def _draws(count, seed=11):
    model, nominal = rise_jax.paper_model()
    scenario = paper_scenario(2)
    draws = sample_draws(jax.random.PRNGKey(seed), nominal, scenario.disturbance, UncertaintySpec(), jnp.arange(count))
    return model, nominal, scenario, draws


@pytest.mark.parametrize("controller", list(TUNED))
def test_tuned_gains_stay_inside_the_control_rate_limit(controller):
    """Tuned with c <= 1 on its training draws; on 16 other draws no coordinate comes near 2."""
    model, nominal, scenario, draws = _draws(16)
    settings = SimSettings(duration=1.0)
    rate = jax.jit(jax.vmap(make_rate_factors(model, controller, settings),
                            in_axes=(0, None, None, Scenario(reference=None, disturbance=0))))  # fmt: skip
    factors = np.asarray(rate(draws.params, nominal, _load(controller), scenario._replace(disturbance=draws.disturbance)))
    assert np.max(factors) < 1.25, factors.max(axis=0)


def test_rise_tuned_keeps_theorem2_and_beats_table_i_on_a_short_horizon():
    """4 per-body draws, 3 s, saturation on, exact sign: every draw succeeds with both gain
    sets, and the tuned controllable (estimated-CoM) error is under 0.3 x Table I's on every
    draw (0.05-0.25 x). The criterion can fail: the gain set halfway between the two on
    the log-gain line (0.24-0.46 x) must not meet it."""
    assert theorem2_violations("rise", {k: np.asarray(v) for k, v in _load("rise").items()}, 2) == []
    model, nominal, scenario, draws = _draws(4)
    run = jax.jit(jax.vmap(make_rollout(model, "rise", SimSettings(duration=3.0, saturate=True, record=False)),
                           in_axes=(0, None, None, Scenario(reference=None, disturbance=0))))  # fmt: skip
    batched = scenario._replace(disturbance=draws.disturbance)
    table = run(draws.params, nominal, rise_jax.default_gains("rise"), batched).metrics
    tuned = run(draws.params, nominal, _load("rise"), batched).metrics
    assert np.all(np.asarray(table.status) == OK) and np.all(np.asarray(tuned.status) == OK)
    error = lambda m: np.linalg.norm(np.asarray(m.rms_com_estimate_error), axis=1)  # noqa: E731
    assert np.all(error(tuned) < 0.3 * error(table)), error(tuned) / error(table)
    table_gains, tuned_gains = rise_jax.default_gains("rise"), _load("rise")
    halfway = {k: jnp.sqrt(jnp.asarray(table_gains[k], float) * tuned_gains[k]) for k in table_gains}
    mixed = run(draws.params, nominal, halfway, batched).metrics
    assert not np.all(error(mixed) < 0.3 * error(table)), error(mixed) / error(table)


@pytest.mark.slow
def test_rise_tuned_is_twenty_times_below_table_i_at_full_horizon():
    """32 per-body draws, 15 s: all succeed, and the median final-5-s controllable error is
    at least 20 x below Table I's (the 500-draw version is experiments.tuning_headline)."""
    model, nominal, scenario, draws = _draws(32, seed=13)
    run = jax.jit(jax.vmap(make_rollout(model, "rise", SimSettings(duration=15.0, saturate=True, record=False)),
                           in_axes=(0, None, None, Scenario(reference=None, disturbance=0))))  # fmt: skip
    batched = scenario._replace(disturbance=draws.disturbance)
    table = run(draws.params, nominal, rise_jax.default_gains("rise"), batched).metrics
    tuned = run(draws.params, nominal, _load("rise"), batched).metrics
    assert np.all(np.asarray(tuned.status) == OK)
    final = lambda m: np.median(np.linalg.norm(np.asarray(m.final_rms_com_estimate_error), axis=1))  # noqa: E731
    assert final(tuned) * 20 <= final(table), (final(tuned), final(table))


@pytest.mark.parametrize("filename", ["rise_lab_tuned.json", "rise_lab_wide_tuned.json"])
def test_rise_lab_tuned_flies_the_lab_vehicle_with_the_filter_it_carries(filename):
    """The lab files keep Theorem 2, carry their 20 rad/s filtered attitude reference, and
    fly 4 lab draws (per-body +-30 %, 3 s, exact sign) where Table I with the default
    filter fails on every one (one compiled program for both files). The 3000-draw
    certificates, and rise_lab_wide_tuned.json's under harsh, are in docs/results.md."""
    path = GAINS_DIR / filename
    gains = {k: jnp.asarray(v) for k, v in load_gains(path, 2, "rise", warn=False)[1].items()}
    assert theorem2_violations("rise", {k: np.asarray(v) for k, v in gains.items()}, 2) == []
    control = load_gains_control(path)
    assert control == {"filter_wn": 20.0, "attitude_reference": "filtered"}
    model, nominal = rise_jax.paper_model()
    key = jax.random.PRNGKey(5)

    def statuses(gains, control_settings):
        settings = SimSettings(duration=3.0, saturate=True, record=False, realism=load_realism("lab"),
                               control=control_settings)  # fmt: skip
        result = run_montecarlo(model, "rise", nominal, gains, paper_scenario(2), UncertaintySpec(), key, 4, settings,
                                chunk=4)  # fmt: skip
        return np.asarray(result.metrics.status)

    assert np.all(statuses(gains, ControlSettings(**control)) == OK)
    assert np.all(statuses(rise_jax.default_gains("rise"), ControlSettings()) != OK)


def test_asmc_lab_tuned_flies_the_lab_vehicle_where_the_ideal_plants_asmc_fails():
    """asmc_lab_tuned.json carries its 20 rad/s filtered attitude reference and flies 4 lab
    draws (per-body +-30 %, 3 s, exact sign, limits on); asmc_tuned.json, tuned on the
    ideal plant, fails every one of them with the same filter (one compiled program for
    both). The 3000-draw certificate is in docs/results.md."""
    path = GAINS_DIR / "asmc_lab_tuned.json"
    control = load_gains_control(path)
    assert control == {"filter_wn": 20.0, "attitude_reference": "filtered"}
    model, nominal = rise_jax.paper_model()
    settings = SimSettings(duration=3.0, saturate=True, record=False, realism=load_realism("lab"),
                           control=ControlSettings(**control))  # fmt: skip

    def statuses(filename):
        gains = {k: jnp.asarray(v) for k, v in load_gains(GAINS_DIR / filename, 2, "asmc", warn=False)[1].items()}
        result = run_montecarlo(model, "asmc", nominal, gains, paper_scenario(2), UncertaintySpec(),
                                jax.random.PRNGKey(5), 4, settings, chunk=4)  # fmt: skip
        return np.asarray(result.metrics.status)

    assert np.all(statuses("asmc_lab_tuned.json") == OK)
    assert np.all(statuses("asmc_tuned.json") != OK)


@pytest.mark.slow
def test_rise_lab_wide_tuned_flies_harsh_draws():
    """rise_lab_wide_tuned.json, tuned over a wider lab and never on harsh, flies 16 harsh
    draws for 15 s (per-body +-30 %, exact sign, limits on); rise_lab_tuned.json, tuned on
    lab's own spread, loses some of the same draws."""
    model, nominal = rise_jax.paper_model()

    def statuses(filename):
        path = GAINS_DIR / filename
        gains = {k: jnp.asarray(v) for k, v in load_gains(path, 2, "rise", warn=False)[1].items()}
        settings = SimSettings(duration=15.0, saturate=True, record=False, realism=load_realism("harsh"),
                               control=ControlSettings(**load_gains_control(path)))  # fmt: skip
        result = run_montecarlo(model, "rise", nominal, gains, paper_scenario(2), UncertaintySpec(),
                                jax.random.PRNGKey(5151), 16, settings, chunk=16)  # fmt: skip
        return np.asarray(result.metrics.status)

    assert np.all(statuses("rise_lab_wide_tuned.json") == OK)
    assert np.any(statuses("rise_lab_tuned.json") != OK)
