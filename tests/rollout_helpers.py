"""Independent references for rollout tests: a textbook RK4 step and metrics from a record.

Written out here, not imported from rise_jax.loop.rollout, so a test that compares the rollout
with them checks the rollout's integration, zero-order hold and metric bookkeeping.
"""

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax import forward_dynamics


def rk4_hold(model, params, disturbance, q, qd, u, t, dt, substeps):
    """``substeps`` classical RK4 steps of length ``dt`` from (q, qd) at time t, input u held.

    The disturbance is evaluated at every stage's own time (t_i, t_i + dt/2, t_i + dt).
    """

    def f(x, tau):
        qq, vv = x[: model.n_dof], x[model.n_dof :]
        return jnp.concatenate([vv, forward_dynamics(model, params, qq, vv, u, disturbance(tau))])

    # The textbook stages k1 = f(x, ti), k2 = f(x + dt/2 k1, ti + dt/2),
    # k3 = f(x + dt/2 k2, ti + dt/2), k4 = f(x + dt k3, ti + dt): stage i at
    # x + h[i] k_{i-1} and ti + h[i]. They are an inner scan, so the dynamics appear once in
    # the compiled program; four inlined copies take XLA 2-3 x as long to compile.
    stage_steps = jnp.array([0.0, 0.5 * dt, 0.5 * dt, dt])

    def substep(i, x):
        ti = t + i * dt

        def stage(k, h):
            k = f(x + h * k, ti + h)
            return k, k

        _, (k1, k2, k3, k4) = jax.lax.scan(stage, jnp.zeros_like(x), stage_steps)
        return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    x = jax.lax.fori_loop(0, substeps, substep, jnp.concatenate([q, qd]))
    return x[: model.n_dof], x[model.n_dof :]


def row_stepper(model, params, disturbance, dt, substeps):
    """Jitted ``(q, qd, u, t) -> (q_next, qd_next)`` over stacked rows of a recorded trajectory."""
    one = lambda q, qd, u, t: rk4_hold(model, params, disturbance, q, qd, u, t, dt, substeps)  # noqa: E731
    return jax.jit(jax.vmap(one))


def recorded_errors(traj):
    """(S, 9 + n) errors of a recorded trajectory: CoM, base, attitude (vs eq. (9)), joints."""
    com_d = np.asarray(traj.com_desired)
    q, qf_d = np.asarray(traj.q), np.asarray(traj.q_f_desired)
    return np.concatenate(
        [np.asarray(traj.com) - com_d, q[:, :3] - com_d, q[:, 3:6] - qf_d[:, 1:4], q[:, 6:] - qf_d[:, 4:]], axis=1
    )


def rms(e):
    return np.sqrt(np.mean(e**2, axis=0))
