"""The start of a tuning run: the first iteration's programs compile side by side before it
(``Tuner.compile_first``), and the run is the same, bit for bit, as one that compiles each
program at its first call (``RISE_JAX_SERIAL_COMPILE=1``)."""

from pathlib import Path

import jax
import numpy as np
import pytest

import rise_jax
from rise_jax.controllers.gains import default_gains
from rise_jax.loop.rollout import SimSettings
from rise_jax.scenarios.references import paper_scenario
from tuning.optimize import SERIAL_COMPILE_ENV, Problem, RunFiles, TuneConfig, Tuner, run_tuning
from tuning.parametrize import GainParametrization

NO_ARM = Path(__file__).parent / "data" / "no_arm.toml"
# The names jit gives the tuner's programs (tuning/loss.py, Tuner.heldout_rate_fn).
PROGRAMS = ("jit(loss_and_grad)", "jit(evaluate)", "jit(value_and_jacobian)", "jit(factors)")


def _tuner(**config) -> Tuner:
    model, nominal = rise_jax.load_model(NO_ARM)
    gains = default_gains("rise", model, nominal)
    problem = Problem(model, nominal, paper_scenario(2, model.n_joints), "rise", gains,
                      SimSettings(duration=0.2, saturate=True), scenario_name="2")  # fmt: skip
    config = TuneConfig(**{"iterations": 2, "draws": 2, "heldout_draws": 2, "eval_every": 1, **config})
    return Tuner(problem, config, GainParametrization("rise", gains))


def _run(tuner: Tuner, out: Path):
    """(result, timeline): the timeline holds ("compile", program) for every compile of one of
    the tuner's programs (a load from the persistent cache included) and ("log", line)."""
    timeline = []

    def listen(event, _duration, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration" and kwargs.get("fun_name") in PROGRAMS:
            timeline.append(("compile", kwargs["fun_name"]))

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        result = run_tuning(tuner, RunFiles(out, "rise"), log=lambda line: timeline.append(("log", line)))
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    return result, timeline


def _compiled_before_first_iteration(timeline) -> list[str]:
    first = next(i for i, (kind, text) in enumerate(timeline) if kind == "log" and text.startswith("["))
    assert not [text for kind, text in timeline[first:] if kind == "compile"], timeline
    return sorted(text for kind, text in timeline[:first] if kind == "compile")


def test_side_by_side_compile_gives_the_lazy_run_bit_for_bit(tmp_path, monkeypatch):
    """Adam: the same iterates, losses and best gains as the run that compiles at each first
    call; every program compiles once, all before the first iteration, and each is announced once."""
    monkeypatch.setenv(SERIAL_COMPILE_ENV, "1")
    lazy, lazy_timeline = _run(_tuner(), tmp_path / "lazy")
    monkeypatch.delenv(SERIAL_COMPILE_ENV)
    ahead, timeline = _run(_tuner(), tmp_path / "ahead")

    assert _compiled_before_first_iteration(timeline) == sorted(PROGRAMS)
    lines = [text for kind, text in timeline if kind == "log"]
    for label in ("training loss", "held-out evaluation", "control-rate check"):
        assert sum(f"compiling the {label} (2 draws)" in line for line in lines) == 1, lines
    # The lazy run compiles its training loss after the held-out evaluation has run.
    assert [text for kind, text in lazy_timeline if kind == "compile"][-1] == "jit(loss_and_grad)"

    np.testing.assert_array_equal(ahead["z"], lazy["z"])
    np.testing.assert_array_equal(ahead["best"]["z"], lazy["best"]["z"])
    timeless = lambda history: [{k: v for k, v in row.items() if k != "wall_time_s"} for row in history]
    assert timeless(ahead["history"]) == timeless(lazy["history"])
    for name in lazy["best_gains"]:
        np.testing.assert_array_equal(np.asarray(ahead["best_gains"][name]), np.asarray(lazy["best_gains"][name]))


@pytest.mark.parametrize("method", ["random"])
def test_derivative_free_run_compiles_its_programs_before_the_first_generation(tmp_path, method):
    """Random search scores its candidates with the held-out evaluation's program (equal batch
    sizes): compiled once, before the first generation, with the control-rate programs."""
    tuner = _tuner(method=method, popsize=2, iterations=2)
    _, timeline = _run(tuner, tmp_path / "run")
    assert _compiled_before_first_iteration(timeline) == sorted(set(PROGRAMS) - {"jit(loss_and_grad)"})
    assert tuner.compile_first(0, log=lambda line: None) == 0  # nothing left to compile
