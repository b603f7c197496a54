"""One call from a notebook: ``rise_jax.simulate(...)`` -> metrics, trajectory, plot.

It resolves the same inputs as ``rise-jax simulate`` (model and scenario files, gains
files or dicts, the paper's defaults) and runs one jitted closed-loop rollout: the same
program as the command's, so with JAX's compilation cache on (``rise_jax.cli.cache``) the two
share it, and a repeated call in a new process loads the traced program instead of tracing
(:func:`rise_jax.files.programs.compile_program`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from rise_jax.batch.uncertainty import scale_params
from rise_jax.controllers import ControlSettings
from rise_jax.controllers.gains import load_gains_control
from rise_jax.files.programs import compile_program
from rise_jax.loop.metrics import rollout_dict
from rise_jax.loop.problem import load_problem, resolve_gains
from rise_jax.loop.realism import Realism, load_realism
from rise_jax.loop.rollout import Metrics, SimSettings, Trajectory, make_rollout
from rise_jax.reports.animation import animate
from rise_jax.reports.plots import plot_tracking_errors


@dataclass(frozen=True)
class SimulationResult:
    """What :func:`simulate` returns.

    Attributes:
        metrics: the metrics.json dict (status as text, units in the keys).
        raw_metrics: the same as arrays (:class:`rise_jax.loop.rollout.Metrics`).
        trajectory: per-control-step signals (:class:`rise_jax.loop.rollout.Trajectory`), numpy.
        controller: the controller's name.
        settings: the rollout settings used.
        model, nominal: the :class:`rise_jax.robot.model.ArmModel` and nominal
            :class:`rise_jax.robot.model.PhysicalParams` simulated (for :meth:`animate`).
    """

    metrics: dict
    raw_metrics: Metrics
    trajectory: Trajectory
    controller: str
    settings: SimSettings
    model: object = None
    nominal: object = None

    def plot(self, path="errors.png", title: str = "") -> Path:
        """Tracking errors (CoM, attitude, joints) against time, saved as a PNG; returns the path."""
        plot_tracking_errors({self.controller: self.trajectory}, path, title=title or self.controller)
        return Path(path)

    def animate(self, path="flight.gif", fps: float = 20.0, speed: float = 1.0, **options) -> Path:
        """A 3-D animation of the flight, a GIF or an MP4 by the suffix of ``path``; returns the path.

        :func:`rise_jax.reports.animation.animate` with this result's model; ``options`` are its
        keywords (start, end, rotors, metrics, title, figsize, dpi).
        """
        if self.model is None:
            raise ValueError("this result has no model; use rise_jax.reports.animation.animate(result, model, params, path)")
        return animate(self, self.model, self.nominal, path, fps=fps, speed=speed, **options)


def simulate(
    model=None,
    controller: str = "rise",
    scenario="2",
    gains=None,
    duration: float | None = None,
    scale: float = 0.0,
    disturbance: bool = True,
    settings: SimSettings | None = None,
    x64: bool = True,
    realism=None,
    seed: int = 0,
) -> SimulationResult:
    """Simulate one closed-loop rollout.

    Args:
        model: None (the paper's arm), a model TOML path, or an (ArmModel, PhysicalParams) pair.
        controller: "rise", "dob" or "asmc".
        scenario: "1" or "2" (the paper's), a scenario TOML path, or a Scenario.
        gains: None (the controller's shipped gains), a gains JSON path, or a dict of arrays.
            A file's "control" entry (the command filter it was tuned with) is used
            unless ``settings`` is given.
        duration: s; default the scenario file's, else 15.
        scale: the true plant's masses and inertias are (1 + scale) x nominal (0.3: the paper's).
        disturbance: False drops the scenario's disturbance.
        settings: rollout settings (dt, control period, sign, ...); ``duration`` overrides its duration.
        x64: enable float64 (the default; our MuJoCo checks are in float64).
        realism: None (the settings' profile, by default ideal), a profile name ("ideal",
            "lab", "harsh"), a profile TOML path, or a :class:`rise_jax.loop.realism.Realism`.
        seed: seeds the sensor noise of the profile.
    Returns:
        A :class:`SimulationResult`.
    Raises:
        ValueError: bad input, with one line saying what is wrong.
    """
    if x64:
        jax.config.update("jax_enable_x64", True)
    if not 1.0 + scale > 0 or not np.isfinite(scale):
        raise ValueError(f"scale {scale} makes masses non-positive or infinite; use a finite value > -1")
    problem = load_problem(model, scenario, disturbance)
    resolved = resolve_gains(controller, gains, problem.model, problem.nominal)
    # a gains file's "control" entry (its command filter) applies unless settings are given
    carried = load_gains_control(gains) if isinstance(gains, (str, Path)) else {}
    base = settings if settings is not None else SimSettings(control=ControlSettings(**carried))
    run_settings = base.replace(duration=duration or (problem.duration if settings is None else base.duration))
    if realism is not None:
        run_settings = run_settings.replace(realism=realism if isinstance(realism, Realism) else load_realism(realism))
    run = jax.jit(make_rollout(problem.model, controller, run_settings))
    true_params = scale_params(problem.nominal, 1.0 + scale)
    args = (true_params, problem.nominal, resolved, problem.scenario, jax.random.PRNGKey(seed))
    compiled = compile_program(run, args, (problem.model, controller, run_settings))
    result = jax.block_until_ready(compiled(*args))
    trajectory = jax.tree.map(np.asarray, result.trajectory)
    return SimulationResult(rollout_dict(result.metrics, run_settings), result.metrics, trajectory, controller,
                            run_settings, problem.model, problem.nominal)  # fmt: skip
