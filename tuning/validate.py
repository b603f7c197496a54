"""A success rate the tuner states: validation on draws nothing else used, and a back-off
along the log-gain line until the rate's lower confidence bound reaches a target.

After tuning, the gains are flown on N validation draws: a stream of the tuner's sampler
that neither the training iterations nor the held-out evaluations touch (and, with a
family, unseen trajectories of it), under the same realism profile, with the exact sign.
Success is a rollout that ends "ok". Its one-sided Clopper-Pearson lower bound
(:func:`rise_jax.batch.statistics.success_lower_bound`) must reach the target p. If it does
not, the gains are moved back along the straight line in log-gain space towards the
starting gains, z(a) = z_start + a (z_tuned - z_start), a = 1, 1 - 1/S, ..., 0, and the
largest a whose bound reaches p is kept: as much of the tuning as the target allows. Each
point is validated on the same draws (paired), in chunks of the held-out batch size (one
compiled program), and a point stops early once its failures exceed what the target
allows. If no point on the line reaches p, :func:`validate_and_back_off` says so and the
caller keeps the tuned gains, reporting the best bound found.
"""

from __future__ import annotations

import time

import numpy as np

from rise_jax.batch.statistics import failures_allowed, success_lower_bound
from rise_jax.loop.rollout import OK

VALIDATION_STREAM = 2_000_003  # fold_in offset of the first validation chunk (training: 1.., held-out: 1_000_003)


def validate_and_back_off(tuner, start_gains, tuned_gains, draws: int, target: float, confidence: float = 0.95,
                          steps: int = 10, log=print) -> dict:  # fmt: skip
    """Validate ``tuned_gains`` on ``draws`` fresh draws and back off towards ``start_gains`` until the bound reaches ``target``.

    Returns the report.json "validation" block: ``reached`` (bool), ``fraction`` (a of the
    chosen point, None if none reached), ``gains`` (the chosen point's gains, or the
    tuned gains when none reached), and ``points`` (a, successes, trials, lower bound,
    status counts per point tried). ``draws`` rollouts per point, fewer where a point
    stops early; they are not part of the tuning budget and are reported as
    ``rollouts``.
    """
    if not 0.0 < target < 1.0:
        raise ValueError(f"target success rate must be in (0, 1), got {target!r}")
    allowed = failures_allowed(draws, target, confidence)
    if allowed < 0:
        best = success_lower_bound(draws, draws, confidence)
        raise ValueError(
            f"{draws} validation draws cannot show a success rate of {target:g}: even with no failure the "
            f"{confidence:.0%} lower bound is {best:.4%}; use at least {_draws_needed(target, confidence)} draws"
        )
    points, rollouts, started = [], 0, time.perf_counter()
    chosen = None
    for i in range(steps + 1):
        fraction = round(1.0 - i / steps, 12)
        gains = line_point(tuner.param, start_gains, tuned_gains, fraction)
        successes, trials, counts = _fly(tuner, gains, draws, allowed)
        rollouts += trials
        bound = success_lower_bound(successes, trials, confidence)
        complete = trials == draws
        point = {"fraction": fraction, "successes": successes, "trials": trials, "complete": complete,
                 "lower_bound": bound if complete else None, "status_counts": counts}  # fmt: skip
        points.append(point)
        verdict = f"lower bound {bound:.4%}" if complete else f"stopped after {trials} draws: {trials - successes} failures"
        log(f"validation a = {fraction:.2f}: {successes}/{trials} ok, {verdict}")
        if complete and bound >= target:
            chosen = (fraction, gains)
            break
    reached = chosen is not None
    return {
        "reached": reached,
        "target_success": target,
        "confidence": confidence,
        "draws": draws,
        "failures_allowed": allowed,
        "fraction": chosen[0] if reached else None,
        "gains": chosen[1] if reached else tuned_gains,
        "points": points,
        "rollouts": rollouts,
        "wall_time_s": time.perf_counter() - started,
    }


def line_point(param, start_gains: dict, tuned_gains: dict, fraction: float) -> dict:
    """The gains at ``fraction`` of the straight line in ``param``'s log-gain space:
    z(a) = z_start + a (z_tuned - z_start), a = 0 the start, a = 1 the tuned gains."""
    z_start, z_tuned = np.asarray(param.to_z(start_gains)), np.asarray(param.to_z(tuned_gains))
    return param.to_gains(z_start + fraction * (z_tuned - z_start))


def _fly(tuner, gains, draws: int, allowed: int) -> tuple[int, int, dict]:
    """(successes, trials, status counts) on the validation stream, in held-out-sized chunks,
    stopping once the failures exceed ``allowed``."""
    chunk = tuner.config.heldout_draws
    successes = trials = 0
    counts: dict = {}
    for c in range(-(-draws // chunk)):
        status = tuner.validation_status(gains, VALIDATION_STREAM + c)
        status = status[: min(chunk, draws - trials)]
        successes += int(np.sum(status == OK))
        trials += len(status)
        for name, n in tuner.status_counts(status).items():
            counts[name] = counts.get(name, 0) + n
        if trials - successes > allowed:
            break
    return successes, trials, counts


def _draws_needed(target: float, confidence: float) -> int:
    """The fewest clean draws whose lower bound reaches the target: ceil(ln(1 - confidence) / ln(target))."""
    return int(np.ceil(np.log(1.0 - confidence) / np.log(target)))
