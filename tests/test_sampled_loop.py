"""The sampled loop's eigenvalues predict what the rollout does, and their gradient is the finite difference's."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax.analysis.sampled_loop import analysis_window, make_loop_spectrum, spectral_radius
from rise_jax.batch.uncertainty import UncertaintySpec
from rise_jax.cli.check_gains import format_growth
from rise_jax.loop.realism import Realism, load_realism, realism_for_key
from rise_jax.loop.rollout import OK, SimSettings, make_rollout
from rise_jax.scenarios.references import Scenario, paper_scenario
from tuning.loss import LossConfig
from tuning.optimize import Problem, TuneConfig, Tuner, restore_stability
from tuning.parametrize import GainParametrization


def _lagging(tau_up, tau_down):
    return Realism(name=f"hex lag {tau_up}/{tau_down}", rotors="hex_x", time_constants=(tau_up, tau_down))


def _spectrum_and_status(model, nominal, realism, duration=4.0):
    settings = SimSettings(duration=duration, record=False, realism=realism)
    gains = rise_jax.default_gains("rise", model, nominal)
    scenario = paper_scenario(2, model.n_joints)
    key = jax.random.key(0)
    # The profile's motor constants as arguments (they are traced), not constants of the
    # program: every lag below runs one compiled spectrum and one compiled rollout.
    args = (nominal, nominal, gains, scenario, key)
    vehicle = realism.default_params(model)
    spectrum = jax.jit(make_loop_spectrum(model, "rise", settings))(*args, realism_params=vehicle)
    metrics = jax.jit(make_rollout(model, "rise", settings))(*args, realism_params=vehicle).metrics
    return spectrum, int(metrics.status)


CHECK_GAINS_DRAWS = 16  # the draws of tests/test_theory.py's check-gains runs


def _lanes(tree, count=CHECK_GAINS_DRAWS):
    """``tree`` in every lane of a ``count`` batch, strongly typed (as sampled draws are)."""
    return jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.asarray(x).dtype), (count, *jnp.shape(x))), tree)


def test_ideal_plant_is_stable_with_one_period_window(paper):
    model, nominal = paper
    realism = Realism()
    settings = SimSettings(duration=1.0, record=False, realism=realism)
    gains = rise_jax.default_gains("rise", model, nominal)
    scenario = paper_scenario(2, model.n_joints)
    # The spectrum as check-gains computes it (rise_jax.cli.check_gains.sampled_loop_growth,
    # run by tests/test_theory.py on 16 draws: one window at t = 0 there, the ideal profile),
    # vmapped over the draws with each draw's noise key and profile numbers; every lane here
    # flies the nominal plant, so the suite compiles that program once for both files.
    spectrum = make_loop_spectrum(model, "rise", settings)

    def one(params, nominal, gains, scenario, key):
        vehicle = realism_for_key(settings.realism, model, params.base_mass.dtype, key)
        return spectrum(params, nominal, gains, scenario, key, realism_params=vehicle)

    axes = (0, None, None, Scenario(reference=None, disturbance=0), 0)
    lanes = scenario._replace(disturbance=_lanes(scenario.disturbance))
    keys = jnp.zeros((CHECK_GAINS_DRAWS, 2), jnp.uint32)  # the ideal profile has no noise to draw
    batch = jax.jit(jax.vmap(one, in_axes=axes))(_lanes(nominal), nominal, gains, lanes, keys)
    result = jax.tree.map(lambda x: x[0], batch)
    # The rollout as the lag tests run theirs (its program is shared with other tests too).
    run = jax.jit(make_rollout(model, "rise", settings))
    status = int(run(nominal, nominal, gains, scenario, jax.random.key(0), realism_params=realism.default_params(model))
                 .metrics.status)  # fmt: skip
    assert int(result.window) == 1
    assert float(result.growth_rate) < 0 and float(result.radius) < 1
    assert status == OK
    # e2(0) carries itself: its structural eigenvalue 1 is left out, so no |lambda| is 1 to rounding.
    assert float(jnp.max(jnp.abs(result.eigenvalues))) < 1 - 1e-7


@pytest.mark.parametrize(
    "lag, flies",
    [((0.010, 0.020), True), ((0.040, 0.040), False)],
    ids=["10-20ms-flies", "40ms-falls"],
)
def test_motor_lag_growth_rate_predicts_the_rollout(paper, lag, flies):
    """Table I on the paper's vehicle with hexarotor motor lag: the growth rate's sign says
    whether the rollout survives (10/20 ms flies, 40/40 ms loses attitude within 4 s)."""
    model, nominal = paper
    spectrum, status = _spectrum_and_status(model, nominal, _lagging(*lag))
    assert (float(spectrum.growth_rate) < 0) == flies, float(spectrum.growth_rate)
    assert (status == OK) == flies


def test_windows_along_the_flight_stop_where_it_fails(paper):
    """Windows every 0.5 s: the first is the t = 0 analysis; Table I at 40/40 ms loses its
    attitude at 0.80 s, so the windows at 1.0 and 1.5 s are nan and the growth rate is the
    largest over the windows flown."""
    model, nominal = paper
    settings = SimSettings(duration=2.0, record=False, realism=_lagging(0.04, 0.04))
    gains = rise_jax.default_gains("rise", model, nominal)
    scenario = paper_scenario(2, model.n_joints)
    # Called as _spectrum_and_status calls it, so at_start is the lag tests' compiled spectrum.
    args = (nominal, nominal, gains, scenario, jax.random.key(0))
    vehicle = settings.realism.default_params(model)
    along = jax.jit(make_loop_spectrum(model, "rise", settings, every=0.5, count=4))(*args, realism_params=vehicle)
    at_start = jax.jit(make_loop_spectrum(model, "rise", settings))(*args, realism_params=vehicle)
    np.testing.assert_allclose(np.asarray(along.times), [0.0, 0.5, 1.0, 1.5])
    rates = np.asarray(along.growth_rates)
    np.testing.assert_allclose(rates[0], float(at_start.growth_rate), rtol=1e-9)
    assert np.all(np.isfinite(rates[:2])) and np.all(np.isnan(rates[2:])), rates
    assert float(along.growth_rate) == pytest.approx(np.max(rates[:2]))
    with pytest.raises(ValueError, match="past the 2 s horizon"):
        make_loop_spectrum(model, "rise", settings, every=0.5, count=5)


def test_window_covers_three_samples_of_the_slowest_sensor(paper):
    model, _ = paper
    lab = load_realism("lab")  # motion capture at 120 Hz, the control loop at 1 kHz
    assert analysis_window(model, SimSettings(realism=lab)) == 25
    assert analysis_window(model, SimSettings(realism=Realism())) == 1
    with pytest.raises(ValueError, match="positive number of control periods"):
        make_loop_spectrum(model, "rise", SimSettings(), window=0)


def _defective_loop_map(rng, n=12, delay=5):
    """A map shaped like the sampled loop's over a window shorter than its latency: a random
    block with a dominant complex pair, and a delay line the loop is sampled into whose
    oldest entry reaches nothing within the window (a nilpotent Jordan block: eigenvalue 0
    ``delay`` times, one eigenvector)."""
    a = 0.3 * rng.standard_normal((n, n))
    a[:2, :2] = [[0.9, -0.5], [0.5, 0.9]]  # |lambda| = 1.03: the slowest mode
    phi = np.zeros((n + delay, n + delay))
    phi[:n, :n] = a
    phi[n + 1:, n:-1] += np.eye(delay - 1)  # the shift register
    phi[n, :n] = rng.standard_normal(n)  # the loop is sampled into the line
    return phi


def test_spectral_radius_gradient_on_a_defective_map():
    """The eigenvector matrix of a map with a delay line is singular, so the derivative through
    all eigenvalues (jnp.linalg.eigvals) is nan; the radius's own, from the dominant
    eigenvalue's left and right eigenvectors, equals the central difference."""
    rng = np.random.default_rng(0)
    phi = _defective_loop_map(rng)
    assert np.linalg.cond(np.linalg.eig(phi)[1]) > 1e8  # defective: what breaks the general derivative
    assert not np.all(np.isfinite(jax.grad(lambda a: jnp.max(jnp.abs(jnp.linalg.eigvals(a))))(phi)))
    radius = float(spectral_radius(phi))
    assert radius == pytest.approx(np.max(np.abs(np.linalg.eigvals(phi))), rel=1e-12)
    grad = np.asarray(jax.jit(jax.grad(spectral_radius))(phi))
    direction = rng.standard_normal(phi.shape)
    h = 1e-7
    fd = (np.max(np.abs(np.linalg.eigvals(phi + h * direction))) - np.max(np.abs(np.linalg.eigvals(phi - h * direction)))) / (2 * h)
    np.testing.assert_allclose(np.sum(grad * direction), fd, rtol=1e-6)


@pytest.mark.slow
def test_growth_rate_gradient_matches_finite_differences(paper):
    """d sigma / d log(attitude K_fd) by autodiff (through the eigenvalues of a forward-mode
    Jacobian over a window of several periods, each period rematerialised in the backward
    pass) against central differences, on the lab vehicle: sensors, Kalman filters and the
    20/40 ms lagging hexarotor in the map."""
    model, nominal = paper
    settings = SimSettings(duration=1.0, record=False, realism=load_realism("lab"))
    gains = rise_jax.default_gains("rise", model, nominal)
    scenario = paper_scenario(2, model.n_joints)
    spectrum = make_loop_spectrum(model, "rise", settings, window=3)
    mask = jnp.zeros(4 + model.n_joints).at[1:4].set(1.0)

    def growth(s):
        g = dict(gains, K_fd=gains["K_fd"] * jnp.exp(s * mask))
        return spectrum(nominal, nominal, g, scenario, jax.random.key(3)).growth_rate

    value_and_grad = jax.jit(jax.value_and_grad(growth))
    _, grad = value_and_grad(0.0)
    h = 1e-4
    fd = (float(jax.jit(growth)(h)) - float(jax.jit(growth)(-h))) / (2 * h)
    np.testing.assert_allclose(float(grad), fd, rtol=1e-4)


@pytest.mark.slow
def test_tuner_restores_a_diverging_loop_to_a_decaying_one(paper):
    """Table I on the 40/40 ms lagging hexarotor diverges (sigma > 0 on every draw); the
    tuner's restoration (tuning.optimize.restore_stability) moves the gains until the
    slowest mode decays on every training draw, and the 4 s rollout then flies."""
    model, nominal = paper
    settings = SimSettings(duration=4.0, record=False, saturate=True, realism=_lagging(0.04, 0.04))
    gains = rise_jax.default_gains("rise", model, nominal)
    problem = Problem(model, nominal, paper_scenario(2, model.n_joints), "rise", gains, settings,
                      UncertaintySpec(magnitude=0.1), LossConfig(stability_weight=0.1))  # fmt: skip
    tuner = Tuner(problem, TuneConfig(draws=2, heldout_draws=2), GainParametrization("rise", gains))
    z0 = tuner.param.initial_z
    assert np.all(tuner.stability(z0, 0)[0] > 0)
    z, steps, met = restore_stability(tuner, z0, 0)
    sigma = tuner.stability(z, 0)[0]
    assert 0 < steps <= 20 and met and np.all(sigma < 0), sigma
    restored = tuner.param.to_gains(z)
    metrics = jax.jit(make_rollout(model, "rise", settings))(nominal, nominal, restored, problem.scenario,
                                                             jax.random.key(0)).metrics  # fmt: skip
    assert int(metrics.status) == OK


def test_check_gains_line_calls_a_growing_mode_a_screen_not_a_verdict():
    """format_growth: 'decays on every draw' when every growth rate is negative; otherwise how
    many draws grow, as a linearised screen that points to the flights."""
    starts, flown = np.array([0.0, 2.0]), np.array([True, True, True])
    decaying = format_growth(np.array([-0.1, -0.2, -0.3]), np.array([-0.1, -0.2]), starts, flown, "lab", 0.001, 9)
    assert decaying.endswith("decays on every draw") and "max -0.1 /s" in decaying
    growing = format_growth(np.array([0.4, -0.2, 1.5]), np.array([1.5, -0.2]), starts, flown[:3] & [True, False, True],
                            "harsh", 0.001, 9)  # fmt: skip
    assert "grows on 2 draws (linearised screen; fly them with montecarlo)" in growing
    assert "1 flights failed before the last window" in growing and "(at t = 0 s)" in growing
    assert "UNSTABLE" not in growing
