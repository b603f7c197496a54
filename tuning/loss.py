"""Tuning losses over batches of uncertainty draws.

Per draw, with the rollout's integrated squared errors and efforts,

    cost = sum_c w_c int e_c^2 dt  +  w_u sum_j int (u_j - u_hover,j)^2 dt

over the CoM (x, y, z; by default the controller's estimated CoM against p_d, the error
gains can reduce -- ``LossConfig.position_error``), the attitude, the joints and (off by
default, ``tool_weight``) the tool point against where it is on the reference, plus the
failure-aware terms

    + w_s sum_i int v_i^2 dt        (safety margins, every draw)
    + failure_cost (1 - f)          (f: fraction of the horizon simulated before a failure)
    + w_r sum_j relu(c_j - c_max)^2 (control rate: c_j = h x velocity gain / inertia, at t = 0)
    + w_g relu(sigma - sigma_max)^2 (sampled loop: sigma the growth rate of its slowest mode)

where v = the rollout's normalised excursions past its safety margins (thrust below
``SimSettings.thrust_margin`` x hover, |roll|, |pitch| above ``tilt_margin``; 0 inside,
1 at the failure boundary -- ``Metrics.safety_violation``). The integrals stop at a
failure (NaN, attitude limit, T <= 0), so a failed draw costs what it accumulated up to
the failure + its margin term + a penalty for the horizon it lost. The first two are
smooth in the gains, so a failing draw has a gradient that points away from the failure,
and the margin term already pushes before anything fails (Assumptions 1 and 2 of the
paper are what the margins guard). The lost-horizon penalty is piecewise constant in the
gains (it only ranks the draws). Per-draw gradients come from ``vmap(value_and_grad)``;
a draw whose cost or gradient is not finite costs ``failure_cost`` and its gradient is
dropped, so one divergent draw cannot poison the batch with NaNs. The batch loss is the
mean over draws, or CVaR_alpha (mean of the worst alpha fraction).

The sampled-loop term (rise_jax.analysis.sampled_loop, off unless ``stability_weight`` > 0) is the
complete form of the control-rate term: sigma = ln rho(Phi) / (N h) from the eigenvalues
of the closed loop's map over N control periods at the start of the scenario, on the
draw's vehicle (its motor lag, sensors and estimator). A loop with sigma > 0 diverges from
the start, and its rollout's gradient is dominated by the growing mode; the eigenvalues
give a gradient back towards a stable loop from anywhere (it costs a second-order
program: minutes to compile under a profile with sensors).

The control-rate term (rise_jax.analysis.control_rate) keeps the sampled loop out of the regime
where one control period overshoots a velocity error (c > 1) on the draw's true plant:
beyond c = 2 a rollout chatters at the control rate, bounded by the actuator limits, and
its gradient grows like e^(lambda t) with lambda ~ 40-70 /s (1e74 at 2 s on scenario 2
with a light last link), so the tracking terms carry no usable gradient there. The
optimiser also restores it directly (:func:`make_batch_rate`), since inside that regime
the tracking gradient swamps the penalty's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rise_jax.analysis.control_rate import CONTROL_RATE_LIMIT, make_rate_factors, rate_excess
from rise_jax.analysis.sampled_loop import make_loop_spectrum, windows_over
from rise_jax.loop.realism import realism_for_key
from rise_jax.loop.rollout import OK, make_rollout
from rise_jax.scenarios.references import Scenario


# vmap axes of (z or gains, nominal, draw params, scenario, key): the reference is shared,
# or (a scenario family) drawn per draw too.
def _axes(per_draw_reference: bool):
    return (None, None, 0, Scenario(reference=0 if per_draw_reference else None, disturbance=0), 0)


@dataclass(frozen=True)
class LossConfig:
    position_weight: tuple[float, float, float] = (1.0, 1.0, 1.0)  # per CoM axis, 1/(m^2 s)
    attitude_weight: float = 0.1  # per Euler angle, 1/(rad^2 s)
    joint_weight: float = 0.1  # per joint
    effort_weight: float = 1e-6  # per input, 1/(N^2 s) (thrust) or 1/(N^2 m^2 s)
    cvar_alpha: float = 0.0  # 0: mean over draws; 0 < alpha <= 1: mean of the worst alpha fraction
    failure_cost: float = 1.0  # cost of losing the whole horizon (Table I on scenario 2 costs ~0.01)
    margin_weight: float = 1.0  # w_s, per unit normalised excursion^2 s (0: no safety-margin term)
    # Which CoM error the position term scores: "estimate" -- the controller's CoM estimate
    # p_hat_c (nominal parameters, measured q) against p_d, the error gains can reduce; or
    # "true" -- the true CoM, which adds an offset p_c - p_hat_c set by the draw that no
    # gain removes (rise_jax.loop.metrics).
    position_error: str = "estimate"
    # per tool-point axis, 1/(m^2 s): the tool (the model's [tool]) against where it is on
    # the reference, the error a user of an end-effector task sees (0: off).
    tool_weight: float = 0.0
    rate_weight: float = 1.0  # w_r per unit squared excess of the control-rate factor (0: off)
    rate_limit: float = CONTROL_RATE_LIMIT  # c_max: largest h x velocity gain / inertia allowed
    stability_weight: float = 0.0  # w_g per (1/s)^2 of the sampled loop's growth rate above the limit (0: off)
    stability_limit: float = 0.0  # sigma_max, 1/s: the slowest mode must decay at least this fast (0: decay)
    # s between the starts of the analysis windows along the training horizon (from t = 0):
    # a loop that decays at rest may grow once the arm moves and the rotors work.
    stability_every: float = 0.25

    def __post_init__(self):
        if self.position_error not in ("estimate", "true"):
            raise ValueError(f"position_error must be 'estimate' or 'true', got {self.position_error!r}")
        if not _is_number(self.cvar_alpha) or not 0.0 <= self.cvar_alpha <= 1.0:
            raise ValueError(f"cvar_alpha must be in [0, 1], got {self.cvar_alpha!r}")
        position = tuple(self.position_weight) if isinstance(self.position_weight, (tuple, list)) else ()
        if len(position) != 3:
            raise ValueError(f"position_weight must be 3 numbers (x, y, z), got {self.position_weight!r}")
        object.__setattr__(self, "position_weight", position)
        named = [(f"position_weight[{i}]", w) for i, w in enumerate(position)] + [
            (name, getattr(self, name))
            for name in ("attitude_weight", "joint_weight", "tool_weight", "effort_weight", "margin_weight",
                         "failure_cost", "rate_weight", "stability_weight")
        ]
        for name, value in named:
            if not _is_number(value) or not 0.0 <= value < math.inf:
                raise ValueError(f"loss weights must be finite and >= 0: {name} is {value!r}")
        if not _is_number(self.rate_limit) or not 0.0 < self.rate_limit <= 2.0:
            raise ValueError(f"rate_limit must be in (0, 2] (2: the sampled loop's stability edge), got {self.rate_limit!r}")
        if not _is_number(self.stability_every) or not 0 < self.stability_every < math.inf:
            raise ValueError(f"stability_every must be a positive number of seconds, got {self.stability_every!r}")
        if not _is_number(self.stability_limit) or not math.isfinite(self.stability_limit):
            raise ValueError(f"stability_limit must be a finite number (1/s), got {self.stability_limit!r}")


def _is_number(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def draw_cost(metrics, config: LossConfig, n_joints: int, rate_factors=None):
    """Weighted cost of one rollout from its Metrics and control-rate factors (see module
    docstring; the sampled-loop term is :func:`stability_penalty`, in a program of its own)."""
    sq = metrics.integrated_squared_error  # CoM (3), base (3), attitude (3), joints (n)
    position = metrics.integrated_squared_com_estimate_error if config.position_error == "estimate" else sq[:3]
    weights = jnp.concatenate(
        [
            jnp.full(3, config.attitude_weight, sq.dtype),
            jnp.full(n_joints, config.joint_weight, sq.dtype),
        ]
    )
    tracking = (
        jnp.sum(jnp.asarray(config.position_weight, sq.dtype) * position)
        + jnp.sum(weights * sq[6:])
        + config.effort_weight * jnp.sum(metrics.integrated_squared_effort)
        + config.tool_weight * jnp.sum(metrics.integrated_squared_ee_error)
    )
    margin = config.margin_weight * jnp.sum(metrics.safety_violation)
    rate = 0.0 if rate_factors is None else config.rate_weight * rate_excess(rate_factors, config.rate_limit)
    return tracking + margin + rate + config.failure_cost * (1.0 - metrics.completed_fraction)


def default_stability_weight(settings) -> float:
    """The sampled-loop term's weight when none is given: 0.1 on a vehicle with sensors or
    actuators (:attr:`LossConfig.stability_weight`'s units), 0 on the ideal plant."""
    return 0.0 if settings.realism.ideal else 0.1


def stability_penalty(growth_rate, growth_grad, config: LossConfig):
    """(w_g relu(sigma - sigma_max)^2, its gradient in z) per draw, from the growth rates (B,)
    and their gradients (B, P) of :func:`make_batch_stability`: 0 while the sampled loop's
    slowest mode decays fast enough. A draw whose growth rate is not finite adds nothing
    (its rollout's failure is in the loss already)."""
    sigma = np.asarray(growth_rate, dtype=np.float64)
    excess = np.where(np.isfinite(sigma), np.maximum(sigma - config.stability_limit, 0.0), 0.0)
    penalty = config.stability_weight * excess**2
    grad = (2.0 * config.stability_weight * excess)[:, None] * np.asarray(growth_grad, dtype=np.float64)
    return penalty, grad


def _guarded_cost(metrics, config: LossConfig, n_joints: int, rate_factors=None):
    """(cost, finite): a non-finite cost becomes ``failure_cost`` (its gradient is dropped)."""
    cost = draw_cost(metrics, config, n_joints, rate_factors)
    finite = jnp.isfinite(cost)
    return jnp.where(finite, cost, config.failure_cost), finite


def aggregate(costs, config: LossConfig):
    """Mean, or CVaR: the mean of the ceil(alpha B) largest costs."""
    if config.cvar_alpha == 0.0:
        return jnp.mean(costs), jnp.ones_like(costs)
    k = max(1, int(np.ceil(config.cvar_alpha * costs.shape[0])))
    threshold = jnp.sort(costs)[-k]
    tail = (costs >= threshold).astype(costs.dtype)
    return jnp.sum(tail * costs) / jnp.sum(tail), tail


class BatchInfo(NamedTuple):
    costs: jnp.ndarray  # (B,)
    ok: jnp.ndarray  # (B,) bool, the rollout did not fail
    used: jnp.ndarray  # (B,) bool, finite cost and gradient: counted in the batch gradient
    grads: jnp.ndarray  # (B, P) d cost_b / dz per draw (as computed; not masked)
    metrics: object  # stacked Metrics


def _batched_scenario(scenario, disturbances):
    return scenario._replace(disturbance=disturbances)


def make_batch_loss(model, controller: str, param, settings, config: LossConfig, per_draw_reference: bool = False):
    """Jitted ``loss_and_grad(z, nominal, draw_params, scenario, disturbances, keys, eps=None)``.

    ``draw_params`` / ``disturbances`` / ``keys`` are batched on axis 0 (B draws); the
    reference is shared, or with ``per_draw_reference`` batched too (a scenario family). ``eps``, when given, is the smooth sign's width in place of
    ``settings.control.sign_eps`` (``settings.control.sign`` must be "smooth"): a traced
    scalar, so one compiled program serves every width of an annealed run (the Tuner
    always passes it). Returns ``(loss, grad_z, BatchInfo)``.
    """
    rollout = make_rollout(model, controller, settings)
    rate = make_rate_factors(model, controller, settings)
    n = model.n_joints

    def one(z, nominal, params, scenario, key, eps):
        gains = param.to_gains(z)
        vehicle = realism_for_key(settings.realism, model, params.base_mass.dtype, key)
        metrics = rollout(params, nominal, gains, scenario, key, sign_eps=eps, realism_params=vehicle).metrics
        cost, finite = _guarded_cost(metrics, config, n, rate(params, nominal, gains, scenario, eps))
        return cost, (metrics, finite)

    per_draw = jax.vmap(jax.value_and_grad(one, has_aux=True), in_axes=_axes(per_draw_reference) + (None,))

    def loss_and_grad(z, nominal, draw_params, scenario, disturbances, keys, eps=None):
        scenarios = _batched_scenario(scenario, disturbances)
        (costs, (metrics, finite)), grads = per_draw(z, nominal, draw_params, scenarios, keys, eps)
        used = finite & jnp.all(jnp.isfinite(grads), axis=1)
        loss, tail = aggregate(costs, config)
        weight = tail * used
        safe = jnp.where(used[:, None], grads, 0.0)
        # Divided by the number of draws in the objective (not only the used ones): a
        # dropped draw contributes 0, it does not inflate the others' weight.
        grad = jnp.sum(weight[:, None] * safe, axis=0) / jnp.maximum(jnp.sum(tail), 1.0)
        return loss, grad, BatchInfo(costs, metrics.status == OK, used, grads, metrics)

    return jax.jit(loss_and_grad)


def make_batch_evaluation(model, controller: str, settings, config: LossConfig, per_draw_reference: bool = False):
    """Jitted ``evaluate(gains, nominal, draw_params, scenario, disturbances, keys) -> (costs, metrics)``
    (``per_draw_reference``: as :func:`make_batch_loss`)."""
    rollout = make_rollout(model, controller, settings)
    rate = make_rate_factors(model, controller, settings)
    n = model.n_joints

    def one(gains, nominal, params, scenario, key):
        vehicle = realism_for_key(settings.realism, model, params.base_mass.dtype, key)
        metrics = rollout(params, nominal, gains, scenario, key, realism_params=vehicle).metrics
        return _guarded_cost(metrics, config, n, rate(params, nominal, gains, scenario))[0], metrics

    batched = jax.vmap(one, in_axes=_axes(per_draw_reference))

    def evaluate(gains, nominal, draw_params, scenario, disturbances, keys):
        return batched(gains, nominal, draw_params, _batched_scenario(scenario, disturbances), keys)

    return jax.jit(evaluate)


def make_batch_stability(model, controller: str, param, settings, every: float, per_draw_reference: bool = False):
    """Jitted ``stability(z, nominal, draw_params, scenario, keys, eps=None) -> (sigma, d sigma / dz, rates)``.

    Per draw (B,), (B, P), (B, T): the sampled loop's growth rate on each draw's vehicle
    (rise_jax.analysis.sampled_loop), the largest over T windows ``every`` seconds apart along the
    horizon, its gradient (that of the window holding the largest), and every window's
    growth rate (nan past a failure); a non-finite draw gives sigma = nan and a
    zero gradient. The penalty of the module docstring is formed from these outside the
    program (:func:`stability_penalty`), so its weight and limit change nothing compiled.
    A program of its own, beside the rollout's loss: a second-order program through the
    eigenvalues compiles in minutes, and kept apart from the rollout's gradient it neither
    slows that one's compilation nor shares its draw sharding.
    """
    spectrum = make_loop_spectrum(model, controller, settings, every=every, count=windows_over(settings, every))

    def growth(z, nominal, params, scenario, key, eps):
        vehicle = realism_for_key(settings.realism, model, params.base_mass.dtype, key)
        loop = spectrum(params, nominal, param.to_gains(z), scenario, key, sign_eps=eps, realism_params=vehicle)
        return loop.growth_rate, jax.lax.stop_gradient(loop.growth_rates)

    one = jax.value_and_grad(growth, has_aux=True)

    def per_draw(z, nominal, params, scenario, key, eps):
        (sigma, rates), grad = one(z, nominal, params, scenario, key, eps)
        finite = jnp.isfinite(sigma) & jnp.all(jnp.isfinite(grad))
        return jnp.where(finite, sigma, jnp.nan), jnp.where(finite, grad, 0.0), jnp.where(finite, rates, jnp.nan)

    return jax.jit(jax.vmap(per_draw, in_axes=_axes(per_draw_reference) + (None,)))


def make_batch_rate(model, controller: str, param, settings, per_draw_reference: bool = False):
    """Jitted ``rate(z, nominal, draw_params, scenario, eps=None) -> (factors, jacobian)``.

    The control-rate factors c_j of every draw (B, 6 + n) and their Jacobian in z
    (B, 6 + n, P), without a rollout (milliseconds): what the optimiser's restoration
    step solves with.
    """
    rate = make_rate_factors(model, controller, settings)

    def one(z, nominal, params, scenario, eps):
        return rate(params, nominal, param.to_gains(z), scenario, eps)

    def value_and_jacobian(z, nominal, params, scenario, eps):
        return one(z, nominal, params, scenario, eps), jax.jacfwd(one)(z, nominal, params, scenario, eps)

    return jax.jit(jax.vmap(value_and_jacobian, in_axes=_axes(per_draw_reference)[:4] + (None,)))
