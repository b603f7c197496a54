"""Controllers: the paper's RISE and the DOB / ASMC baselines, each an init/step pair.

Each controller module declares its gains (``GAIN_SPEC``, :mod:`rise_jax.controllers.spec`);
the registry below is the one list of controllers, and every other list derives from it.
"""

from rise_jax.controllers import asmc, dob, rise
from rise_jax.controllers.asmc import asmc_controller
from rise_jax.controllers.cascade import Controller, ControlSettings, attitude_from_virtual_input, make_sign
from rise_jax.controllers.dob import dob_controller
from rise_jax.controllers.rise import rise_controller
from rise_jax.controllers.spec import Gain, GainSpec

# name -> (builder, gain spec), in the order the controllers are offered and reported.
REGISTRY = {
    module.GAIN_SPEC.controller: (builder, module.GAIN_SPEC)
    for module, builder in ((rise, rise_controller), (dob, dob_controller), (asmc, asmc_controller))
}
CONTROLLERS = tuple(REGISTRY)
CONTROLLER_FACTORIES = {name: builder for name, (builder, _) in REGISTRY.items()}


def _known(name: str) -> None:
    if name not in REGISTRY:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")


def gain_spec(name: str) -> GainSpec:
    """The gains a controller reads (see :mod:`rise_jax.controllers.spec`)."""
    _known(name)
    return REGISTRY[name][1]


def make_controller(name: str, model, settings: ControlSettings = ControlSettings()) -> Controller:
    """Controller by name (one of :data:`CONTROLLERS`)."""
    _known(name)
    return REGISTRY[name][0](model, settings)


__all__ = [
    "CONTROLLERS",
    "CONTROLLER_FACTORIES",
    "REGISTRY",
    "ControlSettings",
    "Controller",
    "Gain",
    "GainSpec",
    "asmc_controller",
    "attitude_from_virtual_input",
    "dob_controller",
    "gain_spec",
    "make_controller",
    "make_sign",
    "rise_controller",
]
