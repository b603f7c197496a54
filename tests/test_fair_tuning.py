"""The fair tuning comparison (experiments/fair_tuning.py) and the tuner options it rests on:
a selection stream apart from the held-out one, evaluations counted in the budget, and
CMA-ES restarts.

The arm-less multirotor of tests/data/no_arm.toml at 0.2 s and 2 draws: the problem of
test_tuning's ``small`` tuner, so the suite compiles its programs once, and no test here
is about the numbers it tunes to.
"""

import hashlib
import math
from pathlib import Path

import jax
import numpy as np
import pytest

import rise_jax
from experiments import fair_tuning
from rise_jax.controllers.gains import default_gains
from rise_jax.loop.rollout import SimSettings
from rise_jax.scenarios.references import paper_scenario
from tuning import optimize
from tuning.optimize import Problem, RunFiles, TuneConfig, Tuner, run_tuning
from tuning.parametrize import GainParametrization
from tuning.tuner import HELD_OUT_STREAM, SELECTION_STREAM

NO_ARM = Path(__file__).parent / "data" / "no_arm.toml"
quiet = lambda *_: None


@pytest.fixture(scope="module")
def tuner():
    model, nominal = rise_jax.load_model(NO_ARM)
    gains = default_gains("rise", model, nominal)
    settings = SimSettings(duration=0.2, saturate=True)
    problem = Problem(model, nominal, paper_scenario(2, model.n_joints), "rise", gains, settings, scenario_name="2")
    config = TuneConfig(iterations=4, draws=2, heldout_draws=2, eval_every=2)
    return Tuner(problem, config, GainParametrization("rise", gains))


def _digest(draws) -> str:
    """A hash of one draw set's plant parameters (Draws.params leaves)."""
    leaves = [np.asarray(x) for x in jax.tree.leaves(draws.params)]
    return hashlib.sha256(b"".join(x.tobytes() for x in leaves)).hexdigest()


def test_selection_stream_and_counted_evaluations(tuner):
    selecting = tuner.with_config(selection_stream=SELECTION_STREAM, count_evaluations=True)
    assert _digest(selecting.heldout[0]) == _digest(tuner._draws(SELECTION_STREAM, 2)[0])
    assert _digest(selecting.heldout[0]) != _digest(tuner.heldout[0])
    assert _digest(tuner.heldout[0]) == _digest(tuner._draws(HELD_OUT_STREAM, 2)[0])
    selecting.evaluate_heldout(tuner.problem.initial_gains)
    tuner.with_config().evaluate_heldout(tuner.problem.initial_gains)
    assert selecting.rollouts == 2
    with pytest.raises(ValueError, match="selection_stream must be"):
        TuneConfig(selection_stream=HELD_OUT_STREAM)
    with pytest.raises(ValueError, match="count_evaluations must be"):
        TuneConfig(count_evaluations=1)
    with pytest.raises(ValueError, match="cma_restarts must be"):
        TuneConfig(cma_restarts=-1)


def test_cma_restart_doubles_the_population_within_the_budget(tuner, tmp_path, monkeypatch):
    """With every generation a stall, one restart: 2 candidates, then 4, in 8 x 2 rollouts."""
    monkeypatch.setattr(optimize, "CMA_STALL_GENERATIONS", 0)
    lines = []
    config = {"method": "cmaes", "popsize": 2, "iterations": 8, "eval_every": 1}
    result = run_tuning(tuner.with_config(cma_restarts=1, **config), RunFiles(tmp_path / "r", "rise"), log=lines.append)
    assert result["restarts"] == 1 and result["popsize"] == 4
    assert result["rollouts"] == (2 + 4) * 2 and len(result["history"]) == 2
    assert any(line.startswith("CMA-ES restart 1: population 4") for line in lines)
    plain = run_tuning(tuner.with_config(**config), RunFiles(tmp_path / "p", "rise"), log=quiet)
    assert plain["restarts"] == 0 and plain["rollouts"] == 8 * 2 and len(plain["history"]) == 4


def test_fair_comparison_common_draws_counted_budget_and_selection_apart(tuner, tmp_path, monkeypatch):
    trained, evaluated = [], []
    loss_and_grad, train_cost, evaluate = Tuner.loss_and_grad, Tuner.train_cost, Tuner.evaluate_heldout

    def spy_train(original):
        def spy(self, x, iteration):
            trained.append(
                (self.config.method, self.config.seed, iteration, _digest(self.training_draws(iteration)[0]))
            )
            return original(self, x, iteration)

        return spy

    def spy_evaluate(self, gains):
        evaluated.append((self.config.method, self.config.seed, self.config.selection_stream, _digest(self.heldout[0])))
        return evaluate(self, gains)

    monkeypatch.setattr(Tuner, "loss_and_grad", spy_train(loss_and_grad))
    monkeypatch.setattr(Tuner, "train_cost", spy_train(train_cost))
    monkeypatch.setattr(Tuner, "evaluate_heldout", spy_evaluate)
    result = fair_tuning.compare(tuner, ["adam", "cmaes"], [0, 1], generations=2, out=tmp_path, log=quiet)
    records = result["records"]
    lam = 4 + math.floor(3 * math.log(tuner.param.size))
    scoring = _digest(tuner.heldout[0])  # the base tuner's held-out stream scores every run
    for r in records:
        steps = 2 * lam if r["method"] == "adam" else 2
        assert r["initial_popsize"] == lam and r["draw_sets"] == list(range(steps)), r["method"]
        # Held-out (selection) evaluations are in the budget: initial + one per lambda steps / per generation.
        assert r["evaluations"] == 3 and r["rollouts"] == steps * (lam if r["method"] == "cmaes" else 1) * 2 + 3 * 2
        assert r["rollouts"] == r["evaluation_rollouts"] + steps * (lam if r["method"] == "cmaes" else 1) * 2
        assert r["curve"][-1][2] == r["final_heldout_cost"] and r["curve"][0][0] == 2
    # Common random numbers: for each seed, draw set k is the same draws for both methods.
    for seed in (0, 1):
        sets = {}
        for method, s, k, digest in trained:
            if s == seed:
                sets.setdefault(k, set()).add((method, digest))
        assert {m for m, _ in sets[0] | sets[1]} == {"adam", "cmaes"}
        assert all(len({d for _, d in v}) == 1 for v in sets.values())
    # The runs' own evaluations (Adam's selection and returns) only ever saw the selection draws.
    runs = [e for e in evaluated if e[2] is not None]
    assert len(runs) == sum(r["evaluations"] for r in records)
    for method, seed, stream, digest in runs:
        assert stream == SELECTION_STREAM and digest != scoring
        assert digest == _digest(tuner.with_config(seed=seed, selection_stream=SELECTION_STREAM).heldout[0])
    assert {e[3] for e in evaluated if e[2] is None} == {scoring}
    summary = result["summary"]
    assert summary["best_baseline"] == "cmaes" and summary["methods"]["cmaes"]["reached_target"] >= 1
    fair_tuning.write_outputs(tmp_path, result, "test")
    for name in ("table.md", "table.csv", "summary.json", "best_heldout_vs_rollouts.png", "seeds/adam_seed1.json"):
        assert (tmp_path / name).is_file(), name
    again = fair_tuning.rescore(tuner, tmp_path, tuner.config.seed, log=quiet)  # from the files alone
    assert [r["final_report"] for r in again["records"]] == [r["final_report"] for r in records]
    assert again["summary"]["methods"] == summary["methods"]
