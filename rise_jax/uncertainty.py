"""Parameter uncertainty: the true plant's parameters as a perturbation of the nominal ones."""

from __future__ import annotations

from rise_jax.model import PhysicalParams


def scale_params(params: PhysicalParams, factor) -> PhysicalParams:
    """The paper's uncertainty (section V): every mass and inertia times ``factor`` (1.3).

    CoM offsets are geometry and stay as they are.
    """
    return params._replace(
        base_mass=params.base_mass * factor,
        base_inertia=params.base_inertia * factor,
        link_mass=params.link_mass * factor,
        link_inertia=params.link_inertia * factor,
    )
