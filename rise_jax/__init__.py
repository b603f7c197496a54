"""rise_jax: a differentiable simulator of an aerial manipulator under RISE control.

Start here::

    import rise_jax
    result = rise_jax.simulate(controller="rise", scenario="2")   # the paper's circle
    result.metrics["final_rms_com_estimate_error_norm_m"]          # the controllable error
    result.plot("errors.png")

The curated API below covers models, one rollout, batches of uncertainty draws and gains
files; the physics (dynamics, kinematics, the decoupled form of eq. (3)-(5)) is in its
modules. Gain tuning is the layer above this library: ``import tuning`` (``tuning.tune``).
"""

from rise_jax.controllers import ControlSettings, make_controller
from rise_jax.decoupled import DecoupledForm, decoupled_accelerations, decoupled_form, split_disturbance
from rise_jax.dynamics import (
    coriolis_term,
    energy,
    forward_dynamics,
    gravity_vector,
    input_matrix,
    inverse_dynamics,
    mass_matrix,
)
from rise_jax.gains import default_gains, load_gains, save_gains
from rise_jax.inverse_kinematics import end_effector_scenario
from rise_jax.kinematics import euler_rate_matrix, euler_zyx_matrix, system_com, tool_position
from rise_jax.metrics import rollout_dict
from rise_jax.model import ArmModel, PhysicalParams, load_model, paper_model
from rise_jax.montecarlo import MonteCarloResult, run_montecarlo
from rise_jax.problem import load_problem
from rise_jax.references import Scenario, paper_scenario
from rise_jax.rollout import STATUS_NAMES, Metrics, RolloutResult, SimSettings, Trajectory, make_rollout
from rise_jax.scenario_file import load_scenario
from rise_jax.simulation import SimulationResult, simulate
from rise_jax.uncertainty import UncertaintySpec, sample_draws, scale_params

__all__ = [
    "STATUS_NAMES",
    "ArmModel",
    "ControlSettings",
    "DecoupledForm",
    "Metrics",
    "MonteCarloResult",
    "PhysicalParams",
    "RolloutResult",
    "Scenario",
    "SimSettings",
    "SimulationResult",
    "Trajectory",
    "UncertaintySpec",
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
