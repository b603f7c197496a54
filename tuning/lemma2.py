"""``--enforce-lemma2``: Lemma 2's sufficient gain condition as per-channel floors on Lambda_3.

Lemma 2 (section IV-B) needs, per channel i of each subsystem,

    Lambda_3,i > ||N_d,i||_inf + ||N_d,i'||_inf / Lambda_2,i,

with N_d the model-error term of (17) (rise_jax/analysis/theory.py computes it by nested jvp along
t). N_d does not depend on the gains and the right side falls as Lambda_2 grows, so the
bound evaluated at Lambda_2's LOWER bound holds for every Lambda_2 the tuner can reach:
with floor_i = (1 + margin) x that bound on Lambda_3,i, Lemma 2 holds at every iterate.
Lambda_2's lower bound is finite only if it is bounded away from 0, so this implies
Theorem 2's 2 Lambda_2 > 1 (``--enforce-theorem2``); a frozen Lambda_2 uses its value.

The sup is over a time grid of the horizon and over the TRAINING draws of iteration 0
(the whole training set with ``--fixed-draws``; with fresh draws a finite sample, which
is what the margin is for). These are conditions of the virtual system (15); for the u
subsystem the plant applies u_u through the attitude loop (README "Theory check").
"""

from __future__ import annotations

import numpy as np

from rise_jax.analysis.theory import lemma2_bounds
from rise_jax.controllers.gains import THEOREM2_GAINS, theorem2_floor
from tuning.parametrize import DEFAULT_LOWER, Bounds

LEMMA2_MARGIN = 0.1  # floor = 1.1 x the bound
THEOREM2_FLOOR = theorem2_floor()  # GainParametrization's default margin


def lemma2_floors(problem, draws, frozen=(), bounds=None, margin=LEMMA2_MARGIN, time_step=0.01):
    """(bounds with Lambda_u3 / Lambda_f3 floors added, info dict for report.json).

    ``draws``: stacked Draws (``training_draw_set``). Raises ValueError (one line) when
    the controller is not RISE, Lambda_3 is frozen, or an upper bound lies below a floor.
    """
    if problem.controller != "rise":
        raise ValueError(f"--enforce-lemma2 applies to the RISE controller only, not {problem.controller}")
    frozen3 = [name for name in ("Lambda_u3", "Lambda_f3") if name in frozen]
    if frozen3:
        raise ValueError(f"--enforce-lemma2 needs {', '.join(frozen3)} free (it raises their lower bounds)")
    bounds = dict(bounds or {})
    gains = problem.initial_gains
    lambda2 = {}
    for name in THEOREM2_GAINS:
        value = np.asarray(gains[name], dtype=np.float64)
        if name in frozen:
            lambda2[name] = value
        else:
            lower = np.asarray(bounds.get(name, Bounds()).lower, dtype=np.float64)
            lambda2[name] = np.broadcast_to(np.maximum(lower, THEOREM2_FLOOR), value.shape).copy()
    duration = problem.settings.duration
    times = np.arange(0.0, duration + 0.5 * time_step, time_step)
    floor2 = np.concatenate([lambda2["Lambda_u2"], lambda2["Lambda_f2"]])
    required = np.asarray(lemma2_bounds(problem.model, problem.nominal, problem.scenario.reference, draws, times, floor2))
    n_u = lambda2["Lambda_u2"].size
    split = {"Lambda_u3": required[:n_u], "Lambda_f3": required[n_u:]}
    lower3 = {}
    for name, req in split.items():
        old = bounds.get(name, Bounds())
        lower = np.maximum(np.broadcast_to(np.asarray(old.lower, dtype=np.float64), req.shape), (1 + margin) * req)
        lower = np.maximum(lower, DEFAULT_LOWER)
        if old.upper is not None and not np.all(old.upper > lower):
            raise ValueError(
                f"--enforce-lemma2: the upper bound {old.upper:g} of {name} lies below its Lemma 2 floor "
                f"{np.array2string(lower, precision=4)}"
            )
        bounds[name] = Bounds(lower, old.upper)
        lower3[name] = lower
    info = {
        "margin": margin,
        "time_step_s": time_step,
        "draws": int(np.asarray(draws.params.base_mass).shape[0]),
        "lambda2_at": {k: v.tolist() for k, v in lambda2.items()},
        "required_lambda3": {k: v.tolist() for k, v in split.items()},
        "lambda3_lower": {k: v.tolist() for k, v in lower3.items()},
    }
    return bounds, info
