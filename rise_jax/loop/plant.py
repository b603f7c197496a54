"""The plant: eq. (1) with the TRUE parameters and the disturbance, fixed-step RK4.

One control period is ``substeps`` RK4 steps of ``dt``. The input is what the actuator
gives at each stage time (:meth:`rise_jax.loop.actuators.Actuator.plant_input`); for the
ideal actuator it is the held command itself.

RK4 runs as a loop over its stages (and the substeps of one control period): one compiled
copy of the dynamics instead of four, and every stage's state crosses a loop boundary
(compile time of a closed-loop rollout: ~21 s instead of ~34 s; the run time is
unchanged, experiments/profile_step.py).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from rise_jax.physics.dynamics import forward_dynamics, plant_accelerations


def make_plant_step(model, dt: float, substeps: int, forward_mode: bool = False) -> Callable:
    """``step(true_params, q, qd, stage_input, t, disturbance) -> (q, qd)`` over one control period.

    ``stage_input(s, q, qd) -> (u, extra)`` is the input of eq. (1) ``s`` seconds into the
    period and an extra generalised force (None: none); ``disturbance(t)`` is Delta.
    ``forward_mode``: the plain forward dynamics, which forward-mode autodiff (jvp,
    jacfwd) can differentiate, in place of the one with the reverse-mode rule of its own.
    """
    accelerations = forward_dynamics if forward_mode else plant_accelerations
    stage_offset = jnp.asarray([0.0, 0.5, 0.5, 1.0])  # c_i of RK4
    stage_weight = jnp.asarray([1.0, 2.0, 2.0, 1.0]) / 6.0  # b_i

    def step(true_params, q, qd, stage_input, t, disturbance):
        dtype = q.dtype

        def deriv(x, tau, elapsed):
            qq, vv = x[: model.n_dof], x[model.n_dof :]
            u, extra = stage_input(elapsed, qq, vv)
            delta = disturbance(tau)
            delta = delta if extra is None else delta + extra
            return jnp.concatenate([vv, accelerations(model, true_params, qq, vv, u, delta)])

        def stage(j, carry):
            x, x_next, k_prev = carry
            i = j % 4
            start = jnp.where(i == 0, x_next, x)  # a new substep starts from the last result
            h = stage_offset.astype(dtype)[i] * dt
            substep_start = (j // 4).astype(dtype) * dt
            tau = t + substep_start + h
            k = deriv(start + h * k_prev, tau, substep_start + h)  # h = 0 at i = 0
            x_next = jnp.where(i == 0, start, x_next) + stage_weight.astype(dtype)[i] * dt * k
            return start, x_next, k

        x0 = jnp.concatenate([q, qd])
        _, x, _ = jax.lax.fori_loop(0, 4 * substeps, stage, (x0, x0, jnp.zeros_like(x0)))
        return x[: model.n_dof], x[model.n_dof :]

    return step
