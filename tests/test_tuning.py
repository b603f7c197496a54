"""Gain tuning (issue #5): parametrisation, batch-loss gradients, checkpointing, resume, baselines."""

import csv
import json
from pathlib import Path
from types import SimpleNamespace

import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax.gains import default_gains
from rise_jax.references import paper_scenario
from rise_jax.rollout import SimSettings
from rise_jax.uncertainty import UncertaintySpec
from tuning.loss import LossConfig
from tuning.optimize import Problem, RunFiles, TuneConfig, Tuner, run_tuning
from tuning.parametrize import Bounds, GainParametrization

SETTINGS = SimSettings(duration=0.3, saturate=True, checkpoint_every=100)


@pytest.fixture(scope="module")
def problem():
    model, nominal = rise_jax.paper_model()
    return Problem(model, nominal, paper_scenario(2), "rise", default_gains("rise"), SETTINGS, UncertaintySpec())


@pytest.fixture(scope="module")
def tuner(problem):
    config = TuneConfig(iterations=4, draws=3, heldout_draws=3, eval_every=2, lr=0.1)
    return Tuner(problem, config, GainParametrization("rise", problem.initial_gains, enforce_theorem2=True))


def test_parametrization_round_trip_bounds_freeze_and_theorem2():
    gains = default_gains("rise")
    param = GainParametrization(
        "rise", gains, frozen=("K_up",), bounds={"K_fp": Bounds(50.0, 1000.0)}, enforce_theorem2=True
    )
    back = param.to_gains(param.initial_z)
    assert "K_up" not in param.names and np.array_equal(back["K_up"], gains["K_up"])
    np.testing.assert_allclose(back["K_ud"], gains["K_ud"], rtol=1e-9)
    # Table I's joint Lambda_f2 = 0.1 violates 2 Lambda_2 > 1: projected and reported.
    assert "Lambda_f2" in param.projected
    assert np.all(2 * np.asarray(back["Lambda_f2"]) > 1)
    # Any z keeps positivity, the bounds and Theorem 2.
    rng = np.random.default_rng(0)
    for _ in range(20):
        g = param.to_gains(jnp.asarray(rng.normal(scale=5.0, size=param.size)))
        assert all(np.all(np.asarray(v) > 0) for v in g.values())
        assert np.all((np.asarray(g["K_fp"]) >= 50.0) & (np.asarray(g["K_fp"]) <= 1000.0))
        assert np.all(2 * np.asarray(g["Lambda_u2"]) > 1) and np.all(2 * np.asarray(g["Lambda_f2"]) > 1)


def test_float32_z_gives_float32_gains():
    """Float64 bounds must not promote a float32 tuning run (its rollout carry is float32)."""
    param = GainParametrization("rise", default_gains("rise"), bounds={"K_fp": Bounds(50.0, 1000.0)}, enforce_theorem2=True)
    gains = param.to_gains(param.initial_z.astype(jnp.float32))
    assert {str(np.asarray(v).dtype) for name, v in gains.items() if name in param.names} == {"float32"}


def test_batch_loss_gradient_matches_finite_differences(tuner):
    """d(mean loss)/dz, smooth sign, f64: central differences to 1e-4 relative on several entries."""
    z = tuner.param.initial_z
    loss, grad, info = tuner.loss_and_grad(z, 0)
    assert bool(jnp.all(info.ok))
    value = lambda zz: float(tuner.loss_and_grad(zz, 0)[0])  # noqa: E731
    for i in (0, 3, 7, 12, 20, 33, 45):
        h = 1e-5
        fd = (value(z.at[i].add(h)) - value(z.at[i].add(-h))) / (2 * h)
        assert abs(float(grad[i]) - fd) <= 1e-4 * max(abs(fd), 1e-10), (i, float(grad[i]), fd)


def test_divergent_draw_does_not_poison_the_gradient(problem, tuner):
    z = tuner.param.initial_z
    draws, keys = tuner.training_draws(0)
    params = draws.params._replace(link_mass=draws.params.link_mass.at[0].multiply(40.0))
    params = params._replace(base_mass=params.base_mass.at[0].multiply(0.05))
    fn = tuner.train_fn()
    loss, grad, info = fn(z, problem.nominal, params, problem.scenario, draws.disturbance, keys)
    ok = np.asarray(info.ok)
    assert not ok[0] and ok[1:].all()
    assert np.all(np.isfinite(np.asarray(grad)))
    # The failed draw pays at least the horizon it lost, and the loss is the mean of all draws.
    lost = 1.0 - float(info.metrics.completed_fraction[0])
    assert lost > 0 and float(info.costs[0]) >= problem.loss.failure_cost * lost
    assert float(loss) == pytest.approx(float(np.mean(np.asarray(info.costs))))


def test_failing_draw_has_a_gradient_that_lowers_its_cost(problem, tuner):
    """Failure-aware loss: a failed draw's cost (tracking up to the failure + safety margins +
    lost horizon) has a finite, nonzero gradient, and a step against it lowers that cost."""
    z = tuner.param.initial_z
    draws, keys = tuner.training_draws(0)
    # A heavy first link on a light base: the thrust command crosses 0 after ~10 steps.
    params = draws.params._replace(
        link_mass=draws.params.link_mass.at[0, 0].multiply(10.0), base_mass=draws.params.base_mass.at[0].multiply(0.5)
    )
    fn = tuner.train_fn()
    args = (problem.nominal, params, problem.scenario, draws.disturbance, keys)
    _, _, info = fn(z, *args)
    assert not bool(info.ok[0]) and bool(info.used[0])
    g = np.asarray(info.grads[0])
    assert np.all(np.isfinite(g)) and np.linalg.norm(g) > 0
    assert float(info.metrics.safety_violation[0].sum()) > 0  # the margins saw it coming
    _, _, after = fn(z - 0.02 * g / np.linalg.norm(g), *args)
    assert float(after.costs[0]) < float(info.costs[0])


def test_draw_cost_adds_margins_and_lost_horizon():
    from tuning.loss import draw_cost

    n = 2
    metrics = SimpleNamespace(
        integrated_squared_error=jnp.zeros(9 + n).at[0].set(0.5),
        integrated_squared_effort=jnp.zeros(4 + n),
        safety_violation=jnp.asarray([0.0, 0.25, 0.0]),
        completed_fraction=jnp.asarray(0.75),
    )
    config = LossConfig(margin_weight=2.0, failure_cost=4.0)
    assert float(draw_cost(metrics, config, n)) == pytest.approx(0.5 + 2.0 * 0.25 + 4.0 * 0.25)


@pytest.mark.slow
def test_adam_repairs_gains_that_fail_on_some_draws():
    """Shipped DOB gains under saturation fail on 2 of these 3 per-body draws within 0.5 s
    (the nominal CoM estimate is wrong at t = 0); with the failure-aware loss three Adam
    steps make all three survive. (With a zero-gradient failure cost they could not.)"""
    from tuning.optimize import _optimizer

    model, nominal = rise_jax.paper_model()
    settings = SimSettings(duration=0.5, final_window=0.25, saturate=True, checkpoint_every=100)
    problem = Problem(model, nominal, paper_scenario(2), "dob", default_gains("dob"), settings, UncertaintySpec())
    config = TuneConfig(iterations=3, draws=3, heldout_draws=1, lr=0.1)
    tuner = Tuner(problem, config, GainParametrization("dob", problem.initial_gains))
    z, opt = tuner.param.initial_z, _optimizer(config)
    state = opt.init(z)
    successes = []
    for _ in range(4):
        _, grad, info = tuner.loss_and_grad(z, 0)  # the same three draws every step
        successes.append(int(np.sum(np.asarray(info.ok))))
        updates, state = opt.update(grad, state, z)
        z = z + updates
    assert successes[0] <= 1 and successes[-1] == 3, successes


def test_short_adam_run_lowers_heldout_cost_and_resume_continues(tmp_path, tuner):
    tuner.rollouts = 0
    full = run_tuning(tuner, RunFiles(tmp_path / "full", "rise"), log=lambda *_: None)
    assert full["best"]["cost"] < tuner.evaluate_heldout(tuner.param.to_gains(tuner.param.initial_z))["mean_cost"]
    assert full["rollouts"] == 4 * 3

    # Interrupted after 2 iterations, then resumed: the same history and the same gains.
    files = RunFiles(tmp_path / "resumed", "rise")
    run_tuning(tuner.with_config(iterations=2), files, log=lambda *_: None)
    resumed = run_tuning(tuner.with_config(iterations=4), files, resume=True, log=lambda *_: None)
    got = [r["train_loss"] for r in resumed["history"]]
    want = [r["train_loss"] for r in full["history"]]
    np.testing.assert_allclose(got, want, rtol=1e-12)
    for name in full["best_gains"]:
        np.testing.assert_allclose(resumed["best_gains"][name], full["best_gains"][name], rtol=1e-12)
    with open(files.out / "history.csv") as f:
        assert [int(r["iteration"]) for r in csv.DictReader(f)] == [0, 1, 2, 3]


@pytest.mark.parametrize("method", ["cmaes", "random"])
def test_derivative_free_baselines_respect_the_rollout_budget(tmp_path, tuner, method):
    other = tuner.with_config(method=method, popsize=2, iterations=4)
    result = run_tuning(other, RunFiles(tmp_path / method, "rise"), log=lambda *_: None)
    assert 0 < result["rollouts"] <= 4 * 3
    assert np.isfinite(result["best"]["cost"])


def test_cvar_is_the_mean_of_the_worst_draws():
    from tuning.loss import aggregate

    costs = jnp.asarray([1.0, 5.0, 2.0, 4.0, 3.0])
    value, tail = aggregate(costs, LossConfig(cvar_alpha=0.4))
    assert float(value) == pytest.approx(4.5)
    assert np.asarray(tail).tolist() == [0, 1, 0, 1, 0]


def test_tune_cli_writes_report(tmp_path, capsys):
    from rise_jax.cli import main

    out = tmp_path / "tune"
    # The arm-less multirotor keeps the compiles short; the paper's arm is tuned in the
    # tests above through the same Tuner.
    argv = ["tune", "--model", str(Path(__file__).parent / "data" / "no_arm.toml"), "--duration", "0.2", "--draws", "2", "--heldout-draws", "2",
            "--iterations", "2", "--eval-every", "1", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    report = json.loads((out / "report.json").read_text())
    for side in ("initial", "tuned"):
        for key in ("mean_cost", "p95_cost", "success_rate", "success_ci", "median_final_rms_position_error_m"):
            assert key in report[side]
    assert report["rollouts_used"] == 4 and report["wall_time_s"] > 0
    assert (out / "gains.json").exists() and (out / "learning_curves.png").stat().st_size > 1000
    capsys.readouterr()
    for bad, needle in ((["--draws", "0"], "--draws"), (["--cvar", "2"], "--cvar"), (["--resume"], "no checkpoint"),
                        (["--freeze", "K_zz"], "unknown gain"), (["--bound", "K_up=abc"], "LOWER:UPPER"),
                        (["--enforce-lemma2", "--controller", "dob"], "RISE controller only"),
                        (["--enforce-lemma2", "--freeze", "Lambda_u3"], "Lambda_u3 free"),
                        (["--tilt-margin", "2"], "tilt_margin"), (["--margin-weight", "-1"], "weights")):  # fmt: skip
        code = main(["tune", "--out", str(tmp_path / "bad")] + bad)
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and needle in err[0], (bad, err)


def test_array_lower_bounds_hold_per_entry_and_report_projected_entries():
    gains = default_gains("rise")
    floor = np.asarray([0.05, 0.5, 0.02, 0.02, 0.001, 0.2])  # Lambda_f3: Table I is below it on entries 1 and 5
    param = GainParametrization("rise", gains, bounds={"Lambda_f3": Bounds(floor)})
    assert param.projected_entries == {"Lambda_f3": [1, 5]}
    back = np.asarray(param.to_gains(param.initial_z)["Lambda_f3"])
    np.testing.assert_allclose(back[[0, 2, 3, 4]], np.asarray(gains["Lambda_f3"])[[0, 2, 3, 4]], rtol=1e-9)
    rng = np.random.default_rng(1)
    for _ in range(20):
        g = param.to_gains(jnp.asarray(rng.normal(scale=5.0, size=param.size)))
        assert np.all(np.asarray(g["Lambda_f3"]) >= floor)
    with pytest.raises(ValueError, match="shape"):
        GainParametrization("rise", gains, bounds={"Lambda_f3": Bounds(floor[:3])})


def test_lemma2_floors_hold_at_every_iterate(problem):
    """--enforce-lemma2: with Lambda_3 floored at 1.1 x Lemma 2's bound evaluated at Lambda_2's
    lower bound, theory.check_conditions passes Lemma 2 on every channel for any z."""
    from rise_jax.theory import check_conditions, nd_for_draws
    from tuning.lemma2 import lemma2_floors
    from tuning.optimize import training_draw_set

    config = TuneConfig(draws=2)
    draws, _ = training_draw_set(problem, config)
    bounds, info = lemma2_floors(problem, draws, time_step=0.05)
    param = GainParametrization("rise", problem.initial_gains, bounds=bounds, enforce_theorem2=True)
    assert info["lambda2_at"]["Lambda_u2"] == [0.51, 0.51]
    np.testing.assert_allclose(info["lambda3_lower"]["Lambda_u3"], 1.1 * np.asarray(info["required_lambda3"]["Lambda_u3"]))
    assert "Lambda_u3" in param.projected_entries  # Table I's 0.1 is below the x-y floor
    times = np.arange(0.0, problem.settings.duration + 0.025, 0.05)
    n_d, n_d_dot = nd_for_draws(problem.model, problem.nominal, problem.scenario.reference, draws, times)
    rng = np.random.default_rng(2)
    for z in [param.initial_z] + [jnp.asarray(rng.normal(scale=3.0, size=param.size)) for _ in range(5)]:
        checks = check_conditions(param.to_gains(z), n_d, n_d_dot, problem.model.n_joints)
        assert all(c.lemma2 and c.theorem2 for c in checks), [c for c in checks if not c.lemma2]
    with pytest.raises(ValueError, match="upper bound"):
        lemma2_floors(problem, draws, bounds={"Lambda_u3": Bounds(1e-6, 1e-3)}, time_step=0.05)
    with pytest.raises(ValueError, match="free"):
        lemma2_floors(problem, draws, frozen=("Lambda_f3",), time_step=0.05)


def test_with_config_shares_compiled_functions(tuner):
    other = tuner.with_config(iterations=7, method="cmaes", lr=0.3)
    assert other.config.iterations == 7 and other.config.method == "cmaes" and tuner.config.method == "adam"
    assert other.train_fn() is tuner.train_fn() and other.evaluate_fn is tuner.evaluate_fn
    assert other.heldout is tuner.heldout and other.rollouts == 0
    reseeded = tuner.with_config(seed=5)
    assert reseeded.evaluate_fn is tuner.evaluate_fn
    assert not np.allclose(np.asarray(reseeded.heldout[0].params.base_mass), np.asarray(tuner.heldout[0].params.base_mass))
    with pytest.raises(ValueError, match="method"):
        tuner.with_config(method="sgd")


def test_memory_fit_labels_extrapolation():
    from experiments.tuning_memory import fit

    records = [{"draws": d, "hwm_mb": 1000.0 + 10.0 * d, "run_peak_mb": 900.0 + 12.0 * d} for d in (4, 8, 16)]
    out = fit(records, 64)
    assert out["kind"].startswith("EXTRAPOLATION")
    assert out["hwm_mb"]["per_draw_mb"] == pytest.approx(10.0) and out["hwm_mb"]["at_64_draws_mb"] == pytest.approx(1640.0)
    assert out["run_peak_mb"]["at_64_draws_mb"] == pytest.approx(900.0 + 12.0 * 64)
    assert fit(records + [{"draws": 64, "hwm_mb": 1640.0, "run_peak_mb": 1668.0}], 64)["kind"] == "measured point in the fit"
    assert fit(records[:1], 64) is None
