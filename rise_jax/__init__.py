"""rise_jax: a differentiable simulator of an aerial manipulator under RISE control.

Start here::

    import rise_jax
    result = rise_jax.simulate(controller="rise", scenario="2")   # the paper's circle
    result.metrics["final_rms_com_estimate_error_norm_m"]          # the controllable error
    result.plot("errors.png")

The curated API below covers models, one rollout, batches of uncertainty draws and gains
files; the physics (dynamics, kinematics, the decoupled form of eq. (3)-(5)) is in its
modules. Gain tuning is the layer above this library: ``import tuning`` (``tuning.tune``).

The names below are loaded on first use (PEP 562): ``import rise_jax`` alone loads no
numerical library, so a command that needs only some modules (``rise-jax --help``) starts
without JAX.
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rise_jax.batch.montecarlo import MonteCarloResult, run_montecarlo
    from rise_jax.batch.uncertainty import UncertaintySpec, sample_draws, scale_params
    from rise_jax.controllers import ControlSettings, make_controller
    from rise_jax.controllers.gains import default_gains, load_gains, save_gains
    from rise_jax.loop.metrics import rollout_dict
    from rise_jax.loop.problem import load_problem
    from rise_jax.loop.rollout import (
        STATUS_NAMES,
        Judging,
        Memory,
        Metrics,
        Numerics,
        RolloutResult,
        SimSettings,
        Trajectory,
        Vehicle,
        make_rollout,
    )
    from rise_jax.physics.decoupled import DecoupledForm, decoupled_accelerations, decoupled_form, split_disturbance
    from rise_jax.physics.dynamics import (
        coriolis_term,
        energy,
        forward_dynamics,
        gravity_vector,
        input_matrix,
        inverse_dynamics,
        mass_matrix,
    )
    from rise_jax.physics.kinematics import euler_rate_matrix, euler_zyx_matrix, system_com, tool_position
    from rise_jax.robot.model import ArmModel, PhysicalParams, load_model, paper_model
    from rise_jax.scenarios.inverse_kinematics import end_effector_scenario
    from rise_jax.scenarios.references import Scenario, paper_scenario
    from rise_jax.scenarios.scenario_file import load_scenario
    from rise_jax.simulation import SimulationResult, simulate

# public name -> the module that defines it
_WHERE = {
    "ArmModel": "rise_jax.robot.model",
    "ControlSettings": "rise_jax.controllers",
    "DecoupledForm": "rise_jax.physics.decoupled",
    "Judging": "rise_jax.loop.rollout",
    "Memory": "rise_jax.loop.rollout",
    "Metrics": "rise_jax.loop.rollout",
    "MonteCarloResult": "rise_jax.batch.montecarlo",
    "Numerics": "rise_jax.loop.rollout",
    "PhysicalParams": "rise_jax.robot.model",
    "RolloutResult": "rise_jax.loop.rollout",
    "STATUS_NAMES": "rise_jax.loop.rollout",
    "Scenario": "rise_jax.scenarios.references",
    "SimSettings": "rise_jax.loop.rollout",
    "SimulationResult": "rise_jax.simulation",
    "Trajectory": "rise_jax.loop.rollout",
    "UncertaintySpec": "rise_jax.batch.uncertainty",
    "Vehicle": "rise_jax.loop.rollout",
    "coriolis_term": "rise_jax.physics.dynamics",
    "decoupled_accelerations": "rise_jax.physics.decoupled",
    "decoupled_form": "rise_jax.physics.decoupled",
    "default_gains": "rise_jax.controllers.gains",
    "end_effector_scenario": "rise_jax.scenarios.inverse_kinematics",
    "energy": "rise_jax.physics.dynamics",
    "euler_rate_matrix": "rise_jax.physics.kinematics",
    "euler_zyx_matrix": "rise_jax.physics.kinematics",
    "forward_dynamics": "rise_jax.physics.dynamics",
    "gravity_vector": "rise_jax.physics.dynamics",
    "input_matrix": "rise_jax.physics.dynamics",
    "inverse_dynamics": "rise_jax.physics.dynamics",
    "load_gains": "rise_jax.controllers.gains",
    "load_model": "rise_jax.robot.model",
    "load_problem": "rise_jax.loop.problem",
    "load_scenario": "rise_jax.scenarios.scenario_file",
    "make_controller": "rise_jax.controllers",
    "make_rollout": "rise_jax.loop.rollout",
    "mass_matrix": "rise_jax.physics.dynamics",
    "paper_model": "rise_jax.robot.model",
    "paper_scenario": "rise_jax.scenarios.references",
    "rollout_dict": "rise_jax.loop.metrics",
    "run_montecarlo": "rise_jax.batch.montecarlo",
    "sample_draws": "rise_jax.batch.uncertainty",
    "save_gains": "rise_jax.controllers.gains",
    "scale_params": "rise_jax.batch.uncertainty",
    "simulate": "rise_jax.simulation",
    "split_disturbance": "rise_jax.physics.decoupled",
    "system_com": "rise_jax.physics.kinematics",
    "tool_position": "rise_jax.physics.kinematics",
}

__all__ = [
    "STATUS_NAMES",
    "ArmModel",
    "ControlSettings",
    "DecoupledForm",
    "Judging",
    "Memory",
    "Metrics",
    "MonteCarloResult",
    "Numerics",
    "PhysicalParams",
    "RolloutResult",
    "Scenario",
    "SimSettings",
    "SimulationResult",
    "Trajectory",
    "UncertaintySpec",
    "Vehicle",
    "coriolis_term",
    "decoupled_accelerations",
    "decoupled_form",
    "default_gains",
    "end_effector_scenario",
    "energy",
    "euler_rate_matrix",
    "euler_zyx_matrix",
    "forward_dynamics",
    "gravity_vector",
    "input_matrix",
    "inverse_dynamics",
    "load_gains",
    "load_model",
    "load_problem",
    "load_scenario",
    "make_controller",
    "make_rollout",
    "mass_matrix",
    "paper_model",
    "paper_scenario",
    "rollout_dict",
    "run_montecarlo",
    "sample_draws",
    "save_gains",
    "scale_params",
    "simulate",
    "split_disturbance",
    "system_com",
    "tool_position",
]


def __getattr__(name: str):
    """A public name (loaded from its module), or a submodule (``rise_jax.physics``)."""
    module = _WHERE.get(name)
    if module is not None:
        value = getattr(importlib.import_module(module), name)
    elif not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}") is not None:
        value = importlib.import_module(f"{__name__}.{name}")
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value  # later look-ups find it directly
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
