"""Controllers: the paper's RISE and the DOB / ASMC baselines, each an init/step pair."""

from rise_jax.controllers.asmc import asmc_controller
from rise_jax.controllers.cascade import ControlSettings, Controller, attitude_from_virtual_input, make_sign
from rise_jax.controllers.dob import dob_controller
from rise_jax.controllers.rise import rise_controller

CONTROLLER_FACTORIES = {"rise": rise_controller, "dob": dob_controller, "asmc": asmc_controller}


def make_controller(name: str, model, settings: ControlSettings = ControlSettings()) -> Controller:
    """Controller by name ("rise", "dob", "asmc")."""
    if name not in CONTROLLER_FACTORIES:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLER_FACTORIES)}")
    return CONTROLLER_FACTORIES[name](model, settings)


__all__ = [
    "CONTROLLER_FACTORIES",
    "ControlSettings",
    "Controller",
    "asmc_controller",
    "attitude_from_virtual_input",
    "dob_controller",
    "make_controller",
    "make_sign",
    "rise_controller",
]
