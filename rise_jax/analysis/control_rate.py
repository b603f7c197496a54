"""Can the loop run at this control rate? The sampled-data check the paper's analysis omits.

Theorem 2 is a continuous-time result. The simulated controller, like a real one, is
evaluated once per control period h and held in between. Its velocity feedback then acts
as an explicit step on the plant's velocities: with A = d qdd / d qd_measured (the
controller's gain on the measured rates, through the TRUE plant's inverse inertia),

    qd_{k+1} - qd_k  ~  h A (qd_k - qd_d,k),      the velocity map  I + h A.

For one coordinate j the factor  c_j = -h A_jj = h x (velocity gain / inertia)  says what
one step does to a velocity error: c < 1 removes part of it, 1 < c < 2 overshoots and
the error alternates in sign every step (a Nyquist-rate oscillation that decays), c > 2
makes it grow every step until an input saturates. The RISE term (K + rho)(e2 - e2(0)) of
eq. (12) is the usual culprit: it is a torque per rad/s NOT scaled by the nominal inertia
(unlike K_d in eq. (10)), so on a light link a gain that is harmless on the attitude
channels gives c > 2 -- and a plant drawn lighter than nominal makes it larger still.

A rollout in that regime chatters at the control rate, bounded by the actuator limits; its
sensitivity to the gains grows like e^(lambda t) with lambda of tens per second, so a
gradient through a 15 s horizon is meaningless (1e30 and beyond) although the simulation
itself looks stable. :func:`make_rate_factors` gives c per coordinate at the start of a scenario. It is the
diagonal of the map only: cross-coupling through the inertia and the controller's own
states (integrals, observers) are left out, so it is a screening number, not a stability
proof. It is differentiable in the gains, so the tuner keeps c below
:data:`CONTROL_RATE_LIMIT` on every training draw.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from rise_jax.controllers import make_controller
from rise_jax.loop.rollout import SimSettings, initial_state
from rise_jax.physics.dynamics import forward_dynamics

# c <= 1: one control period never overshoots a velocity error (margin 2x to the Nyquist
# instability at c = 2; the margin absorbs the pose dependence of the inertia along a
# trajectory and the sign-width slope of a smoothed sliding term).
CONTROL_RATE_LIMIT = 1.0


def coordinate_names(n_joints: int) -> list[str]:
    return ["x", "y", "z", "roll", "pitch", "yaw"] + [f"joint{i + 1}" for i in range(n_joints)]


def make_rate_factors(model, controller: str, settings: SimSettings):
    """``factors(true_params, nominal, gains, scenario, sign_eps=None) -> c`` (6 + n,) at t = 0.

    The state is the rollout's initial state (at rest on the reference); the controller's
    own state (RISE's integral, e2(0), the command filter) is held at its initial value,
    so A is the feedback through the measured rates alone. Not jitted; differentiable in
    the gains (reverse mode over a forward-mode Jacobian). Saturation is ignored: the check
    is about the loop while it is not clipped.
    """
    base = make_controller(controller, model, settings.controller_settings)
    period = settings.control_period

    def factors(true_params, nominal, gains, scenario, sign_eps=None):
        ctrl = base.with_sign_eps(sign_eps)
        dtype = true_params.base_mass.dtype
        t0 = jnp.zeros((), dtype)
        q0, qd0 = initial_state(model, true_params, scenario)
        state = ctrl.init(gains, nominal, t0, q0, qd0, scenario.reference)
        delta = scenario.disturbance(t0)

        def accelerations(qd_measured):
            u = ctrl.step(gains, nominal, state, t0, q0, qd_measured, scenario.reference)[0]
            return forward_dynamics(model, true_params, q0, qd0, u, delta)

        return -period * jnp.diag(jax.jacfwd(accelerations)(qd0))

    return factors


def rate_excess(factors, limit: float = CONTROL_RATE_LIMIT):
    """sum_j relu(c_j - limit)^2: 0 inside the limit, smooth outside (the tuner's penalty)."""
    return jnp.sum(jax.nn.relu(factors - limit) ** 2)
