"""From names and paths to the objects a rollout needs: model, scenario, gains, settings.

The command line and :func:`rise_jax.simulate` resolve their inputs here, so a file that
one accepts the other accepts too. Every error is a ``ValueError`` with one line naming
the file or argument and how to fix it.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from rise_jax.controllers.gains import default_gains, load_gains, load_gains_control, validate_gains
from rise_jax.loop.rollout import SimSettings
from rise_jax.robot.model import ArmModel, PhysicalParams, load_model, paper_model
from rise_jax.scenarios.references import Scenario, paper_scenario
from rise_jax.scenarios.scenario_file import load_scenario

PAPER_SCENARIOS = ("1", "2")
DEFAULT_DURATION = 15.0


class Problem(NamedTuple):
    model: ArmModel
    nominal: PhysicalParams
    scenario: Scenario
    duration: float  # s: the scenario file's, else DEFAULT_DURATION (overridable by the caller)


def resolve_model(model=None) -> tuple[ArmModel, PhysicalParams]:
    """None: the paper's arm; a path: a model TOML file; an (ArmModel, PhysicalParams) pair as is."""
    if model is None:
        return paper_model()
    if isinstance(model, tuple):
        return model
    return load_model(_existing_file(model, "--model", "model"))


def resolve_scenario(
    scenario, n_joints: int, disturbance: bool = True, model=None, nominal=None
) -> tuple[Scenario, float | None]:
    """"1" / "2" (the paper's), a scenario TOML path, or a Scenario; returns (scenario, file duration).

    ``model``, ``nominal``: the arm, needed by a scenario file with ``[end_effector]``.
    """
    if isinstance(scenario, Scenario):
        return scenario, None
    text = str(scenario)
    if text in PAPER_SCENARIOS:
        return paper_scenario(int(text), n_joints, disturbance=disturbance), None
    path = _existing_file(text, "--scenario", "scenario")
    result, duration = load_scenario(path, n_joints, model=model, nominal=nominal)
    if not disturbance:
        d = result.disturbance
        result = result._replace(disturbance=d._replace(offset=d.offset * 0, amplitude=d.amplitude * 0))
    return result, duration


def resolve_gains(controller: str, gains, model: ArmModel, nominal: PhysicalParams) -> dict:
    """None: the controller's default gains for this model (:func:`rise_jax.controllers.gains.default_gains`);
    a path: a gains JSON file; a dict: checked against the model's channels."""
    if gains is None:
        return default_gains(controller, model, nominal)
    if isinstance(gains, dict):
        checked = validate_gains(controller, {k: np.asarray(v) for k, v in gains.items()}, model.n_joints, "gains dict")
        return {k: jnp.asarray(v) for k, v in checked.items()}
    path = _existing_file(gains, "--gains", "gains")
    _, loaded = load_gains(path, model.n_joints, controller=controller, warn=False)
    return loaded


def load_problem(model=None, scenario="2", disturbance: bool = True) -> Problem:
    """Model and scenario together (the scenario is checked against the model's joint count)."""
    arm, nominal = resolve_model(model)
    resolved, file_duration = resolve_scenario(scenario, arm.n_joints, disturbance, arm, nominal)
    return Problem(arm, nominal, resolved, file_duration or DEFAULT_DURATION)


def check_settings_horizon(settings: SimSettings) -> None:
    """The rollout's horizon fits in memory when recorded (one row per control step)."""
    if settings.record and settings.n_steps > 5_000_000:
        raise ValueError(
            f"{settings.n_steps} recorded control steps would not fit in memory; shorten --duration or lengthen --dt"
        )


def resolve_gains_control(gains) -> dict:
    """The "control" entry of a gains file path ({} for None or a dict): the command filter
    the gains fly with; the same errors for a missing file as :func:`resolve_gains`."""
    if gains is None or isinstance(gains, dict):
        return {}
    return load_gains_control(_existing_file(gains, "--gains", "gains"))


def _existing_file(path, flag: str, kind: str) -> Path:
    text = str(path)
    if text.strip() == "":
        raise ValueError(f"{flag} is empty; give a {kind} file")
    p = Path(text)
    if p.is_dir():
        raise ValueError(f"{flag} {p} is a folder; give a {kind} file")
    if not p.exists():
        raise ValueError(f"{flag} {p}: no such {kind} file")
    return p
