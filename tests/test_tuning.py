"""Gain tuning: parametrisation, batch-loss gradients, checkpointing, resume, baselines.

The paper's arm (0.3 s, 3 draws) is used where the test is about its gains or gradient;
the loop, checkpoint, resume and failure-aware loss tests run the arm-less multirotor of
tests/data/no_arm.toml (0.2-0.3 s, 2 draws), whose programs compile in a fraction of the arm's time.
"""

import csv
import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rise_jax
from rise_jax.controllers.gains import default_gains
from rise_jax.scenarios.references import paper_scenario
from rise_jax.loop.rollout import SimSettings
from rise_jax.batch.uncertainty import UncertaintySpec
from tuning.loss import LossConfig
from tuning.optimize import Problem, RunFiles, TuneConfig, Tuner, has_checkpoint, run_fingerprint, run_tuning
from tuning.parametrize import Bounds, GainParametrization

SETTINGS = SimSettings(duration=0.3, saturate=True, checkpoint_every=100)
NO_ARM = Path(__file__).parent / "data" / "no_arm.toml"
ROOT = Path(__file__).resolve().parents[1]
quiet = lambda *_: None  # noqa: E731


@pytest.fixture(scope="module")
def problem():
    model, nominal = rise_jax.paper_model()
    return Problem(model, nominal, paper_scenario(2), "rise", default_gains("rise"), SETTINGS, UncertaintySpec())


@pytest.fixture(scope="module")
def tuner(problem):
    config = TuneConfig(iterations=4, draws=3, heldout_draws=3, eval_every=2, lr=0.1)
    return Tuner(problem, config, GainParametrization("rise", problem.initial_gains, enforce_theorem2=True))


def _small_problem(gains_factor: float = 1.0, duration: float = 0.2) -> Problem:
    """The arm-less multirotor; ``gains_factor`` scales its PD gains (0.1: a detuned start)."""
    model, nominal = rise_jax.load_model(NO_ARM)
    gains = dict(default_gains("rise", model, nominal))
    for name in ("K_up", "K_ud", "K_fp", "K_fd"):
        gains[name] = gains[name] * gains_factor
    settings = SimSettings(duration=duration, saturate=True)
    return Problem(model, nominal, paper_scenario(2, model.n_joints), "rise", gains, settings, scenario_name="2")


@pytest.fixture(scope="module")
def small():
    """A 2-draw tuner of the arm-less multirotor (its compiled functions shared by with_config)."""
    problem = _small_problem()
    config = TuneConfig(iterations=4, draws=2, heldout_draws=2, eval_every=2, lr=0.1)
    return Tuner(problem, config, GainParametrization("rise", problem.initial_gains))


@pytest.fixture(scope="module")
def saved_run(small, tmp_path_factory):
    """An output folder holding the checkpoint of a 1-iteration Adam run of ``small``."""
    out = tmp_path_factory.mktemp("saved") / "run"
    run_tuning(small.with_config(iterations=1), RunFiles(out, "rise"), log=quiet)
    return out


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


@pytest.mark.slow  # 7 entries x 2 evaluations; the fast FD check is test_closed_loop's gradient test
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


def _light_first_draw(tuner):
    """(z, params, disturbances, keys): the tuner's training draws with the first draw's base at
    5 % of its mass, so its thrust command crosses 0 within a few steps."""
    draws, keys, _ = tuner.training_draws(0)
    params = draws.params._replace(base_mass=draws.params.base_mass.at[0].multiply(0.05))
    return tuner.param.initial_z, params, draws.disturbance, keys


def test_divergent_draw_does_not_poison_the_gradient(small):
    """The arm-less multirotor's loss program (``small``, shared with the run tests below):
    one draw that fails leaves the other's status and the gradient finite."""
    problem, tuner = small.problem, small
    z, params, disturbances, keys = _light_first_draw(tuner)
    loss, grad, info = tuner.batch_loss(z, params, disturbances, keys)
    ok = np.asarray(info.ok)
    assert not ok[0] and ok[1:].all()
    assert np.all(np.isfinite(np.asarray(grad)))
    # The failed draw pays at least the horizon it lost, and the loss is the mean of all draws.
    lost = 1.0 - float(info.metrics.completed_fraction[0])
    assert lost > 0 and float(info.costs[0]) >= problem.loss.failure_cost * lost
    assert float(loss) == pytest.approx(float(np.mean(np.asarray(info.costs))))


def test_failing_draw_has_a_gradient_that_lowers_its_cost(small):
    """Failure-aware loss: a failed draw's cost (tracking up to the failure + safety margins +
    lost horizon) has a finite, nonzero gradient, and a step against it lowers that cost
    (the arm-less multirotor on a light base, ``small``'s loss program)."""
    tuner = small
    z, params, disturbances, keys = _light_first_draw(tuner)
    _, _, info = tuner.batch_loss(z, params, disturbances, keys)
    assert not bool(info.ok[0]) and bool(info.used[0])
    g = np.asarray(info.grads[0])
    assert np.all(np.isfinite(g)) and np.linalg.norm(g) > 0
    assert float(info.metrics.safety_violation[0].sum()) > 0  # the margins saw it coming
    _, _, after = tuner.batch_loss(z - 0.02 * g / np.linalg.norm(g), params, disturbances, keys)
    assert float(after.costs[0]) < float(info.costs[0])


def test_draw_cost_adds_margins_and_lost_horizon():
    from tuning.loss import draw_cost

    n = 2
    metrics = SimpleNamespace(
        integrated_squared_error=jnp.zeros(9 + n).at[0].set(9.0).at[3].set(7.0).at[6].set(0.3),  # true CoM, base, roll
        integrated_squared_com_estimate_error=jnp.zeros(3).at[0].set(0.5),
        integrated_squared_effort=jnp.zeros(4 + n),
        integrated_squared_ee_error=jnp.asarray([0.01, 0.02, 0.0]),
        safety_violation=jnp.asarray([0.0, 0.25, 0.0]),
        completed_fraction=jnp.asarray(0.75),
    )
    config = LossConfig(margin_weight=2.0, failure_cost=4.0, attitude_weight=1.0)
    rest = 0.3 + 2.0 * 0.25 + 4.0 * 0.25  # attitude, margins, lost horizon; the base position never counts
    assert float(draw_cost(metrics, config, n)) == pytest.approx(0.5 + rest)  # the estimated CoM by default
    true = LossConfig(margin_weight=2.0, failure_cost=4.0, attitude_weight=1.0, position_error="true")
    assert float(draw_cost(metrics, true, n)) == pytest.approx(9.0 + rest)
    tool = LossConfig(margin_weight=2.0, failure_cost=4.0, attitude_weight=1.0, tool_weight=10.0)
    assert float(draw_cost(metrics, tool, n)) == pytest.approx(0.5 + rest + 10.0 * 0.03)  # the tool point's term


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


def test_short_adam_run_lowers_heldout_cost_and_resume_continues_bit_for_bit(tmp_path, small):
    """4 iterations in one go, and 2 + 2 with a resume in between: the same z, gains and history."""
    full = run_tuning(small, RunFiles(tmp_path / "full", "rise"), log=quiet)
    assert full["best"]["cost"] < small.evaluate_heldout(small.problem.initial_gains)["mean_cost"]
    assert full["rollouts"] == 4 * 2

    files = RunFiles(tmp_path / "resumed", "rise")
    run_tuning(small.with_config(iterations=2), files, log=quiet)  # "interrupted" after 2
    resumed = run_tuning(small.with_config(iterations=4), files, resume=True, log=quiet)  # extended to 4
    assert np.array_equal(resumed["z"], full["z"])
    for name in full["best_gains"]:
        assert np.array_equal(np.asarray(resumed["best_gains"][name]), np.asarray(full["best_gains"][name])), name
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]  # noqa: E731
    assert json.dumps(strip(resumed["history"])) == json.dumps(strip(full["history"]))
    assert resumed["rollouts"] == full["rollouts"] and resumed["best"]["iteration"] == full["best"]["iteration"]
    with open(files.out / "history.csv") as f:
        assert [int(r["iteration"]) for r in csv.DictReader(f)] == [0, 1, 2, 3]
    # Only the committed checkpoint's arrays file is left; no temporary files.
    names = sorted(p.name for p in files.out.iterdir())
    assert [n for n in names if n.endswith(".npz")] == [json.loads(files.checkpoint.read_text())["arrays"]["file"]]
    assert not [n for n in names if n.endswith(".tmp")]


def test_random_search_resumes_bit_for_bit(tmp_path, small):
    config = dict(method="random", popsize=2)
    full = run_tuning(small.with_config(iterations=6, **config), RunFiles(tmp_path / "full", "rise"), log=quiet)
    files = RunFiles(tmp_path / "resumed", "rise")
    run_tuning(small.with_config(iterations=2, **config), files, log=quiet)
    resumed = run_tuning(small.with_config(iterations=6, **config), files, resume=True, log=quiet)
    assert np.array_equal(resumed["z"], full["z"]) and resumed["rollouts"] == full["rollouts"] == 6 * 2
    assert [r["train_loss"] for r in resumed["history"]] == [r["train_loss"] for r in full["history"]]


def test_cmaes_resume_rebuilds_the_stored_distribution(tmp_path, small):
    """CMA-ES resumes from its stored mean, step size and covariance (its evolution paths
    restart), within the same rollout budget."""
    from tuning.optimize import _cma_strategy

    config = dict(method="cmaes", popsize=2)
    files = RunFiles(tmp_path / "run", "rise")
    run_tuning(small.with_config(iterations=4, **config), files, log=quiet)
    doc, arrays = files.load_checkpoint(run_fingerprint(small.problem, small.with_config(**config).config, small.param))
    assert not np.allclose(arrays["cma_C"], np.eye(small.param.size))  # it has adapted
    es = _cma_strategy(arrays["cma_mean"], doc["cma_sigma"], arrays["cma_C"], small.config, np.random.default_rng(0))
    assert np.array_equal(es.mean, arrays["cma_mean"]) and es.sigma == doc["cma_sigma"]
    np.testing.assert_allclose((es.sm.B * es.sm.D**2) @ es.sm.B.T, arrays["cma_C"], rtol=1e-9, atol=1e-12)
    resumed = run_tuning(small.with_config(iterations=8, **config), files, resume=True, log=quiet)
    assert [r["iteration"] for r in resumed["history"]] == [0, 1, 2, 3] and resumed["rollouts"] == 8 * 2


def test_tpe_resume_re_adds_the_told_trials(tmp_path, small):
    """optuna's TPE: every candidate is told (the checkpoint keeps them all), and a resumed
    run's study holds the stored trials before it asks for more."""
    from tuning.optimize import _tpe_study

    config = dict(method="tpe", popsize=2)
    files = RunFiles(tmp_path / "run", "rise")
    first = run_tuning(small.with_config(iterations=4, **config), files, log=quiet)
    doc, arrays = files.load_checkpoint(run_fingerprint(small.problem, small.with_config(**config).config, small.param))
    assert doc["tpe_trials"] == 4 and arrays["tpe_z"].shape == (4, small.param.size)
    assert float(np.min(arrays["tpe_cost"])) == pytest.approx(min(r["train_loss"] for r in first["history"]))
    study, _ = _tpe_study(np.asarray(small.param.initial_z), small.config, arrays["tpe_z"], arrays["tpe_cost"])
    assert len(study.trials) == 4 and study.best_value == pytest.approx(float(np.min(arrays["tpe_cost"])))
    resumed = run_tuning(small.with_config(iterations=8, **config), files, resume=True, log=quiet)
    assert [r["iteration"] for r in resumed["history"]] == [0, 1, 2, 3] and resumed["rollouts"] == 8 * 2


@pytest.mark.parametrize("method", ["cmaes", "tpe", "random"])
def test_derivative_free_baselines_beat_a_detuned_start_within_the_budget(tmp_path, method):
    """PD gains at a tenth of the shipped ones: within 12 x 2 rollouts (3 generations of 4)
    both baselines find gains at least 10 % better on the held-out draws."""
    problem = _small_problem(gains_factor=0.1)
    config = TuneConfig(method=method, iterations=12, draws=2, heldout_draws=2, eval_every=1, popsize=4)
    tuner = Tuner(problem, config, GainParametrization("rise", problem.initial_gains))
    start = tuner.evaluate_heldout(problem.initial_gains)["mean_cost"]
    result = run_tuning(tuner, RunFiles(tmp_path / method, "rise"), log=quiet)
    assert result["rollouts"] == 12 * 2 and len(result["history"]) == 3
    assert result["best"]["iteration"] >= 0 and result["best"]["cost"] < 0.9 * start, (result["best"]["cost"], start)
    best = tuner.evaluate_heldout(result["best_gains"])["mean_cost"]
    assert best == pytest.approx(result["best"]["cost"], rel=1e-12)  # the written gains are the best ones


def test_resume_refuses_a_checkpoint_made_with_other_settings(saved_run, small):
    other = small.with_config(method="cmaes", lr=0.2, draws=3, popsize=2)
    with pytest.raises(ValueError) as info:
        run_tuning(other, RunFiles(saved_run, "rise"), resume=True, log=quiet)
    message = str(info.value)
    assert message.startswith(f"--resume: the checkpoint in {saved_run} was made with different settings: ")
    assert "method (adam -> cmaes)" in message and "lr (0.1 -> 0.2)" in message and "draws (2 -> 3)" in message
    assert "popsize (8 -> 2)" in message and "iterations" not in message and "\n" not in message
    assert message.endswith("rerun with the original settings or choose another --out")
    # The problem is part of it too: another horizon, loss or model.
    longer = Tuner(_small_problem(duration=0.3), small.config, small.param)
    with pytest.raises(ValueError, match=r"settings\.duration \(0\.2 -> 0\.3\)"):
        run_tuning(longer, RunFiles(saved_run, "rise"), resume=True, log=quiet)
    fingerprint = run_fingerprint(small.problem, small.config, small.param)
    paper = rise_jax.paper_model()
    changed = [
        run_fingerprint(Problem(**{**vars(small.problem), "loss": LossConfig(cvar_alpha=0.5)}), small.config, small.param),
        run_fingerprint(Problem(**{**vars(small.problem), "nominal": paper[1]}), small.config, small.param),
        run_fingerprint(small.problem, small.config, GainParametrization("rise", small.problem.initial_gains, frozen=("K_up",))),
    ]  # fmt: skip
    for other_print, field in zip(changed, ("loss.cvar_alpha", "model", "free_gains")):
        assert {k for k in fingerprint if fingerprint[k] != other_print.get(k)} >= {field}


def test_no_checkpoint_is_a_clear_error(tmp_path, small):
    assert not has_checkpoint(tmp_path)
    with pytest.raises(ValueError, match="no checkpoint in"):
        run_tuning(small, RunFiles(tmp_path, "rise"), resume=True, log=quiet)


def _empty_json(out):
    (out / "checkpoint.json").write_text("")


def _truncated_json(out):
    text = (out / "checkpoint.json").read_text()
    (out / "checkpoint.json").write_text(text[: len(text) // 2])


def _folder_in_place(out):
    (out / "checkpoint.json").unlink()
    (out / "checkpoint.json").mkdir()


def _arrays_file(out):
    return out / json.loads((out / "checkpoint.json").read_text())["arrays"]["file"]


def _truncated_npz(out):
    data = _arrays_file(out).read_bytes()
    _arrays_file(out).write_bytes(data[: len(data) // 2])


def _missing_npz(out):
    _arrays_file(out).unlink()


def _other_npz(out):
    """A valid arrays file, but not the one the json recorded (a torn pair of writes)."""
    path = _arrays_file(out)
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["z"] = arrays["z"] + 1.0
    np.savez(path.with_suffix(".tmp.npz"), **arrays)
    path.with_suffix(".tmp.npz").replace(path)


@pytest.mark.parametrize(
    "damage, why",
    [
        (_empty_json, "the file is empty"),
        (_truncated_json, "not valid JSON"),
        (_folder_in_place, "it is a folder"),
        (_truncated_npz, "does not match the sha256"),
        (_missing_npz, "its arrays file"),
        (_other_npz, "does not match the sha256"),
    ],
)
def test_damaged_checkpoint_is_a_clear_error(tmp_path, saved_run, small, damage, why):
    out = tmp_path / "run"
    shutil.copytree(saved_run, out)
    damage(out)
    assert has_checkpoint(out)
    with pytest.raises(ValueError) as info:
        run_tuning(small, RunFiles(out, "rise"), resume=True, log=quiet)
    message = str(info.value)
    assert message.startswith(f"checkpoint {out / 'checkpoint.json'} is unreadable (") and why in message, message
    assert message.endswith("; delete it and start without --resume") and "\n" not in message


def test_checkpoint_files_are_json_and_npz_without_pickle(saved_run):
    doc = json.loads((saved_run / "checkpoint.json").read_text())
    assert doc["format"] == 1 and doc["method"] == "adam" and doc["iteration"] == 0
    assert {"fingerprint", "history", "best", "rollouts", "wall_time_s", "arrays"} <= set(doc)
    assert doc["fingerprint"]["scenario"] == "2" and doc["fingerprint"]["lr"] == 0.1
    with np.load(_arrays_file(saved_run), allow_pickle=False) as npz:
        assert {"z", "best_z", "opt_state_0"} <= set(npz.files)
    assert not list(saved_run.glob("*.pkl"))
    best = json.loads((saved_run / "best_gains.json").read_text())
    assert best["controller"] == "rise"


def test_traced_sign_width_equals_the_static_one():
    """A rollout's ``sign_eps`` argument (traced under jit) does what ControlSettings.sign_eps
    does; without it the rollout is the one ControlSettings describes; with the exact sign
    a width is an error."""
    from dataclasses import replace

    from rise_jax.controllers import ControlSettings
    from rise_jax.loop.rollout import make_rollout

    model, nominal = rise_jax.load_model(NO_ARM)
    gains, scenario = default_gains("rise", model, nominal), paper_scenario(2, model.n_joints)
    smooth = SimSettings(duration=0.2, record=False, control=ControlSettings(sign="smooth", sign_eps=0.05))
    static = jax.jit(make_rollout(model, "rise", smooth))(nominal, nominal, gains, scenario).metrics
    other_width = smooth.replace(control=replace(smooth.control, sign_eps=1.0))
    traced = jax.jit(lambda eps: make_rollout(model, "rise", other_width)(nominal, nominal, gains, scenario, sign_eps=eps))
    for a, b in zip(static, traced(0.05).metrics):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-15)
    assert float(traced(1.0).metrics.tracking_cost) != pytest.approx(float(static.tracking_cost), rel=1e-6)
    with pytest.raises(ValueError, match="exact sign"):
        make_rollout(model, "rise", SimSettings(duration=0.2, record=False))(nominal, nominal, gains, scenario, sign_eps=0.05)


def test_annealed_run_compiles_the_loss_and_the_evaluation_once(tmp_path):
    """Three iterations at three smooth-sign widths, a held-out evaluation after each: one
    compiled training loss and one compiled evaluation; the log says so, with an ETA."""
    problem = _small_problem()
    config = TuneConfig(iterations=3, draws=2, heldout_draws=2, eval_every=1, eps=0.1, eps_final=0.02)
    tuner = Tuner(problem, config, GainParametrization("rise", problem.initial_gains))
    lines = []
    result = run_tuning(tuner, RunFiles(tmp_path, "rise"), log=lines.append)
    assert [r["eps"] for r in result["history"]] == pytest.approx([0.1, math.sqrt(0.1 * 0.02), 0.02])
    assert tuner.loss_fn._cache_size() == 1 and tuner.evaluate_fn._cache_size() == 1
    assert sum("compiling the training loss" in line for line in lines) == 1
    assert sum("compiling the held-out evaluation" in line for line in lines) == 1
    progress = [line for line in lines if line.startswith("[")]
    assert len(progress) == 3 and all("elapsed" in line and "eta" in line for line in progress)
    assert progress[0].endswith("eta -") and not progress[1].endswith("eta -")


@pytest.mark.slow
def test_two_device_run_compiles_the_loss_and_the_evaluation_once(tmp_path):
    """The CLI runs one JAX device per core: z comes back from the first step replicated
    over the draw mesh; the tuner places every iterate so, and nothing recompiles."""
    script = tmp_path / "script.py"
    script.write_text(textwrap.dedent(f"""
        import jax, tempfile
        jax.config.update("jax_enable_x64", True)
        import rise_jax
        from rise_jax.controllers.gains import default_gains
        from rise_jax.scenarios.references import paper_scenario
        from rise_jax.loop.rollout import SimSettings
        from tuning.optimize import Problem, RunFiles, TuneConfig, Tuner, run_tuning
        from tuning.parametrize import GainParametrization
        assert jax.device_count() == 2
        model, nominal = rise_jax.load_model({str(NO_ARM)!r})
        gains = default_gains("rise", model, nominal)
        problem = Problem(model, nominal, paper_scenario(2, 0), "rise", gains, SimSettings(duration=0.2, saturate=True))
        config = TuneConfig(iterations=3, draws=2, heldout_draws=2, eval_every=1, eps=0.1, eps_final=0.02)
        tuner = Tuner(problem, config, GainParametrization("rise", gains))
        run_tuning(tuner, RunFiles(tempfile.mkdtemp(), "rise"), log=lambda *_: None)
        print(tuner.loss_fn._cache_size(), tuner.evaluate_fn._cache_size())
    """))
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env.update(XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    if jax.config.jax_compilation_cache_dir:
        env["JAX_COMPILATION_CACHE_DIR"] = jax.config.jax_compilation_cache_dir
    proc = subprocess.run([sys.executable, str(script)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split()[-2:] == ["1", "1"]


@pytest.mark.parametrize(
    "changes, needle",
    [
        ({"lr": math.inf}, "lr must be a finite number > 0"),
        ({"lr": math.nan}, "lr must be a finite number > 0"),
        ({"lr": 0.0}, "lr must be"),
        ({"eps": math.inf}, "eps must be a finite number > 0"),
        ({"eps_final": math.nan}, "eps_final must be"),
        ({"sigma0": -1.0}, "sigma0 must be"),
        ({"random_scale": math.inf}, "random_scale must be"),
        ({"clip_norm": math.inf}, "clip_norm must be"),
        ({"iterations": 2.5}, "iterations must be an integer"),
        ({"draws": True}, "draws must be an integer"),
        ({"seed": -1}, "seed must be an integer >= 0"),
        ({"lr_schedule": "cos"}, "unknown lr_schedule"),
        ({"fresh_draws": "no"}, "fresh_draws"),
        ({"method": "cmaes", "popsize": 1, "iterations": 4}, "popsize >= 2"),
        ({"method": "random", "popsize": 8, "iterations": 4}, "must be >= popsize"),
    ],
)
def test_tune_config_rejects_nonsense(changes, needle):
    with pytest.raises(ValueError, match=needle):
        TuneConfig(**changes)


@pytest.mark.parametrize(
    "changes, needle",
    [
        ({"cvar_alpha": math.nan}, "cvar_alpha"),
        ({"cvar_alpha": 1.5}, "cvar_alpha"),
        ({"failure_cost": math.inf}, "failure_cost"),
        ({"effort_weight": -1.0}, "effort_weight"),
        ({"margin_weight": math.nan}, "margin_weight"),
        ({"position_weight": (1.0, 1.0)}, "position_weight"),
        ({"position_weight": (1.0, math.inf, 1.0)}, "position_weight"),
    ],
)
def test_loss_config_rejects_nonsense(changes, needle):
    with pytest.raises(ValueError, match=needle):
        LossConfig(**changes)


def test_bounds_must_be_finite():
    gains = default_gains("rise")
    for bad in (Bounds(math.inf), Bounds(1.0, math.inf), Bounds(math.nan)):
        with pytest.raises(ValueError, match="finite"):
            GainParametrization("rise", gains, bounds={"K_fp": bad})


def test_cvar_is_the_mean_of_the_worst_draws():
    from tuning.loss import aggregate

    costs = jnp.asarray([1.0, 5.0, 2.0, 4.0, 3.0])
    value, tail = aggregate(costs, LossConfig(cvar_alpha=0.4))
    assert float(value) == pytest.approx(4.5)
    assert np.asarray(tail).tolist() == [0, 1, 0, 1, 0]


def test_tune_cli_writes_report_and_resumes_only_the_same_run(tmp_path, capsys):
    from cli_helpers import run_cli
    from rise_jax.cli.main import main

    out = tmp_path / "tune"
    # The arm-less multirotor keeps the compiles short; the paper's arm is tuned in the
    # tests above through the same Tuner. (Flag validation: tests/test_cli.py.)
    argv = ["tune", "--model", str(NO_ARM), "--duration", "0.2", "--draws", "2", "--heldout-draws", "2",
            "--eval-every", "1", "--out", str(out)]  # fmt: skip
    code, stdout, stderr = run_cli(main, argv + ["--iterations", "2"], capsys)
    assert code == 0, stderr
    report = json.loads((out / "report.json").read_text())
    for side in ("initial", "tuned"):
        for key in ("mean_cost", "p95_cost", "success_rate", "success_ci"):
            assert key in report[side]
    assert report["rollouts_used"] == 4 and report["wall_time_s"] > 0
    assert (out / "gains.json").exists() and (out / "learning_curves.png").stat().st_size > 1000
    assert "compiling the training loss" in stdout + stderr and "eta" in stdout + stderr
    assert has_checkpoint(out) and not list(out.glob("*.pkl"))

    code, _, stderr = run_cli(main, argv + ["--iterations", "2", "--resume", "--lr", "0.1"], capsys)
    err = stderr.strip().splitlines()
    assert code == 2 and len(err) == 1 and "different settings: lr (0.05 -> 0.1)" in err[0], err
    (out / "checkpoint.json").write_text("{")
    code, _, stderr = run_cli(main, argv + ["--iterations", "2", "--resume"], capsys)
    err = stderr.strip().splitlines()
    assert code == 2 and len(err) == 1 and "is unreadable (not valid JSON" in err[0], err
    code, _, stderr = run_cli(main, ["tune", "--out", str(tmp_path / "bad"), "--freeze", "K_zz"], capsys)
    err = stderr.strip().splitlines()
    assert code == 2 and len(err) == 1 and "unknown gain" in err[0], err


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
    from rise_jax.analysis.theory import check_conditions, nd_for_draws
    from tuning.lemma2 import lemma2_floors
    from tuning.optimize import training_draw_set

    config = TuneConfig(draws=2)
    draws, _ = training_draw_set(problem, config)
    # 5 times over the 0.3 s horizon: the N_d program test_theory compiles (one per grid length).
    step = 0.075
    bounds, info = lemma2_floors(problem, draws, time_step=step)
    param = GainParametrization("rise", problem.initial_gains, bounds=bounds, enforce_theorem2=True)
    assert info["lambda2_at"]["Lambda_u2"] == [0.51, 0.51]
    np.testing.assert_allclose(info["lambda3_lower"]["Lambda_u3"], 1.1 * np.asarray(info["required_lambda3"]["Lambda_u3"]))
    assert "Lambda_u3" in param.projected_entries  # Table I's 0.1 is below the x-y floor
    times = np.arange(0.0, problem.settings.duration + 0.5 * step, step)
    assert times.shape == (5,)
    n_d, n_d_dot = nd_for_draws(problem.model, problem.nominal, problem.scenario.reference, draws, times)
    rng = np.random.default_rng(2)
    for z in [param.initial_z] + [jnp.asarray(rng.normal(scale=3.0, size=param.size)) for _ in range(5)]:
        checks = check_conditions(param.to_gains(z), n_d, n_d_dot, problem.model.n_joints)
        assert all(c.lemma2 and c.theorem2 for c in checks), [c for c in checks if not c.lemma2]
    with pytest.raises(ValueError, match="upper bound"):
        lemma2_floors(problem, draws, bounds={"Lambda_u3": Bounds(1e-6, 1e-3)}, time_step=step)
    with pytest.raises(ValueError, match="free"):
        lemma2_floors(problem, draws, frozen=("Lambda_f3",), time_step=step)


def test_with_config_shares_compiled_functions(tuner):
    other = tuner.with_config(iterations=8, method="cmaes", lr=0.3, eps=0.2)
    assert other.config.iterations == 8 and other.config.method == "cmaes" and tuner.config.method == "adam"
    assert other.loss_fn is tuner.loss_fn and other.evaluate_fn is tuner.evaluate_fn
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


def test_adam_returns_to_the_best_gains_when_the_held_out_cost_worsens(tmp_path, small):
    """With huge steps the iterate walks off; at the next evaluation Adam continues from the
    best gains with half the step, and the checkpoint keeps the step scale for a resume."""
    lines = []
    tuner = small.with_config(iterations=4, eval_every=1, lr=3.0, revert_factor=1.01)
    files = RunFiles(tmp_path / "run", "rise")
    result = run_tuning(tuner, files, log=lines.append)
    reverts = [line for line in lines if "back to the best gains" in line]
    assert reverts, lines
    doc, _ = files.load_checkpoint(run_fingerprint(small.problem, tuner.config, small.param))
    assert doc["step_scale"] == 0.5 ** len(reverts)
    costs = [float(r["heldout_cost"]) for r in result["history"]]
    assert result["best"]["cost"] == min([tuner.evaluate_heldout(small.problem.initial_gains)["mean_cost"]] + costs)
