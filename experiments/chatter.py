"""Why the tuning gradient exploded: control-rate factors, Lyapunov exponents and gradient
norms of gain sets on per-body draws.

    python -m experiments.chatter --gains rise_jax/data/gains/rise_hand_tuned.json \
        --draws 4 --duration 2 --out results/chatter

For each gain file and each of the first ``--draws`` per-body uniform +-30 % draws
(scenario 2, the training draws of ``rise-jax tune`` at seed 0, iteration 0) it writes
to ``chatter.json`` and prints:

* the control-rate factors c_j (rise_jax.analysis.control_rate) at t = 0;
* the largest Lyapunov exponent of the closed loop's one-step map over ``--duration``
  (the state: plant q, q', and the controller's state; QR re-orthonormalisation of the
  product of one-step Jacobians, ``jax.jacrev`` of one control period);
* the norm of the tuning loss's gradient on that draw (smooth sign, ``--eps``).

The one-step map integrates the plant with textbook RK4 from
``rise_jax.physics.dynamics.plant_accelerations`` -- the rollout's own dynamics -- and holds
the controller's input over the period (``--dt``, one plant step per period).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np


def one_step_map(model, controller, gains, nominal, true_params, scenario, dt, lower, upper):
    """(x0, step): the closed loop's state vector at t = 0 and its map x_k -> x_{k+1}."""
    from rise_jax.loop.rollout import initial_state
    from rise_jax.physics.dynamics import plant_accelerations

    n = model.n_dof
    q0, qd0 = initial_state(model, true_params, scenario)
    state0 = controller.init(gains, nominal, jnp.zeros(()), q0, qd0, scenario.reference)
    leaves, treedef = jax.tree.flatten(state0)

    def pack(q, qd, state):
        return jnp.concatenate([q, qd] + [leaf.ravel() for leaf in jax.tree.leaves(state)])

    def unpack(x):
        parts, i = [], 2 * n
        for leaf in leaves:
            parts.append(x[i : i + leaf.size].reshape(leaf.shape))
            i += leaf.size
        return x[:n], x[n : 2 * n], jax.tree.unflatten(treedef, parts)

    def step(x, t):
        q, qd, state = unpack(x)
        u, state, _ = controller.step(gains, nominal, state, t, q, qd, scenario.reference)
        u = jnp.clip(u, lower, upper)

        def f(y, tau):
            return jnp.concatenate([y[n:], plant_accelerations(model, true_params, y[:n], y[n:], u, scenario.disturbance(tau))])

        y = jnp.concatenate([q, qd])
        k1 = f(y, t)
        k2 = f(y + 0.5 * dt * k1, t + 0.5 * dt)
        k3 = f(y + 0.5 * dt * k2, t + 0.5 * dt)
        k4 = f(y + dt * k3, t + dt)
        y = y + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return pack(y[:n], y[n:], state)

    return pack(q0, qd0, state0), step


def largest_lyapunov(x0, step, n_steps: int, dt: float) -> float:
    def body(carry, k):
        x, basis, logs = carry
        t = k * dt
        jacobian = jax.jacrev(step)(x, t)
        basis, r = jnp.linalg.qr(jacobian @ basis)
        return (step(x, t), basis, logs + jnp.log(jnp.abs(jnp.diag(r)))), None

    m = x0.size
    (_, _, logs), _ = jax.lax.scan(body, (x0, jnp.eye(m), jnp.zeros(m)), jnp.arange(n_steps))
    return float(jnp.max(logs)) / (n_steps * dt)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gains", action="append", required=True, help="RISE gains JSON (repeatable)")
    p.add_argument("--draws", type=int, default=4)
    p.add_argument("--duration", type=float, default=2.0)
    p.add_argument("--dt", type=float, default=1e-3)
    p.add_argument("--eps", type=float, default=0.05)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    from rise_jax.analysis.control_rate import coordinate_names, make_rate_factors
    from rise_jax.batch.uncertainty import UncertaintySpec
    from rise_jax.controllers import ControlSettings, make_controller
    from rise_jax.controllers.gains import load_gains
    from rise_jax.loop.rollout import SimSettings
    from rise_jax.robot.model import paper_model
    from rise_jax.scenarios.references import paper_scenario
    from tuning.loss import LossConfig
    from tuning.optimize import Problem, TuneConfig, Tuner
    from tuning.parametrize import GainParametrization

    model, nominal = paper_model()
    scenario = paper_scenario(2)
    settings = SimSettings(duration=args.duration, dt=args.dt, saturate=True, record=False)
    controller = make_controller("rise", model, ControlSettings(dt=args.dt, sign="smooth", sign_eps=args.eps))
    lower, upper = jnp.asarray(model.input_lower), jnp.asarray(model.input_upper)
    names = coordinate_names(model.n_joints)
    doc = {"settings": vars(args), "gains": {}}
    for path in args.gains:
        gains = load_gains(path, model.n_joints, "rise", warn=False)[1]
        problem = Problem(model, nominal, scenario, "rise", gains, settings, UncertaintySpec(), LossConfig(rate_weight=0.0))
        tuner = Tuner(problem, TuneConfig(draws=args.draws, heldout_draws=1, eps=args.eps), GainParametrization("rise", gains))
        draws, keys, _ = tuner.training_draws(0)
        _, _, info = tuner.loss_and_grad(tuner.param.initial_z, 0)
        grad_norms = np.linalg.norm(np.asarray(info.grads), axis=1)
        factors = jax.jit(make_rate_factors(model, "rise", settings))
        rows = []
        for i in range(args.draws):
            true_params = jax.tree.map(lambda x: x[i], draws.params)
            c = np.asarray(factors(true_params, nominal, gains, scenario._replace(disturbance=jax.tree.map(lambda x: x[i], draws.disturbance))))
            x0, step = one_step_map(model, controller, gains, nominal, true_params,
                                    scenario._replace(disturbance=jax.tree.map(lambda x: x[i], draws.disturbance)),
                                    args.dt, lower, upper)  # fmt: skip
            lyap = largest_lyapunov(x0, jax.jit(step), int(round(args.duration / args.dt)), args.dt)
            rows.append({"draw": i, "factors": dict(zip(names, c.round(4).tolist())), "largest_lyapunov_per_s": lyap,
                         "loss_gradient_norm": float(grad_norms[i])})  # fmt: skip
            worst = names[int(np.argmax(c))]
            print(f"{Path(path).name} draw {i}: max c {c.max():.3f} ({worst}), Lyapunov {lyap:.1f} /s, "
                  f"|grad| {grad_norms[i]:.3g}", flush=True)  # fmt: skip
        doc["gains"][path] = rows
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "chatter.json").write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
