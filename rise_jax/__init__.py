"""rise_jax: a differentiable simulator of an aerial manipulator under RISE control.

Public API (see README, "Public API"):
  model      -- paper_model, load_model, ArmModel, PhysicalParams
  dynamics   -- forward_dynamics, inverse_dynamics, mass_matrix, coriolis_term, gravity_vector, input_matrix
  decoupled  -- decoupled_form (eq. (3)-(5)), decoupled_accelerations, split_disturbance
"""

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
from rise_jax.kinematics import euler_rate_matrix, euler_zyx_matrix, system_com
from rise_jax.model import ArmModel, PhysicalParams, load_model, paper_model

__all__ = [
    "ArmModel",
    "DecoupledForm",
    "PhysicalParams",
    "coriolis_term",
    "decoupled_accelerations",
    "decoupled_form",
    "energy",
    "euler_rate_matrix",
    "euler_zyx_matrix",
    "forward_dynamics",
    "gravity_vector",
    "input_matrix",
    "inverse_dynamics",
    "load_model",
    "mass_matrix",
    "paper_model",
    "split_disturbance",
    "system_com",
]
