"""The tuning loop: Adam (optax) on the smoothed-sign batch loss, CMA-ES and random search
baselines on the same loss, all judged on one held-out draw set with the EXACT sign.

Budget is counted in rollouts (one draw simulated once = one rollout; a gradient
evaluation of B draws counts B, although reverse mode costs ~2-3x a forward pass --
wall time is reported beside it). Every ``eval_every`` iterations the held-out set is
evaluated; the best gains by held-out mean cost are written to ``best_gains.json`` the
moment they improve, and a checkpoint (optimiser state included) after every iteration,
so SIGINT or a crash loses nothing and ``resume=True`` continues the same history
(tuning/checkpoint.py: the files, and the settings a resume must match).

This module is the tuner's public entry point: it re-exports the problem, configuration
and Tuner (tuning/tuner.py) and the output-folder API (tuning/checkpoint.py).
"""

from __future__ import annotations

import math
import os
import time
from typing import NamedTuple

import cma
import jax
import jax.numpy as jnp
import numpy as np
import optax
import scipy.optimize

from tuning.checkpoint import HISTORY_FIELDS, CheckpointError, RunFiles, has_checkpoint, run_fingerprint
from tuning.tuner import Problem, TuneConfig, Tuner, heldout_report, training_draw_set

__all__ = ["HISTORY_FIELDS", "CheckpointError", "Problem", "RunFiles", "TuneConfig", "Tuner", "has_checkpoint",
           "heldout_report", "run_fingerprint", "run_tuning", "training_draw_set"]  # fmt: skip


def _optimizer(config: TuneConfig):
    lr = config.lr
    if config.lr_schedule == "cosine":
        lr = optax.cosine_decay_schedule(config.lr, config.iterations)
    return optax.chain(optax.clip_by_global_norm(config.clip_norm), optax.adam(lr))


# Set (not 0): compile each program at its first call instead of side by side up front (serial_compile).
SERIAL_COMPILE_ENV = "RISE_JAX_SERIAL_COMPILE"

# Steps of each restoration: the control rate's take a few ms each (no rollout), the sampled
# loop's one evaluation of the stability program each (seconds under a profile with sensors).
RESTORE_STEPS = 20
RESTORE_TARGET = 0.98  # restore every factor to this fraction of the limit (a little inside it)
RESTORE_MAX_STEP = 1.0  # largest change of one z entry per step (log-gain units: a factor e)


class Restored(NamedTuple):
    """What a restoration did: the point it reached, its steps, and whether every draw meets the limit there."""

    z: object
    steps: int
    met: bool


def restore_control_rate(tuner: Tuner, z, iteration: int) -> Restored:
    """z moved until every training draw of ``iteration`` meets the control-rate
    limit (``LossConfig.rate_limit``; rise_jax.analysis.control_rate), unchanged if it already does.

    The optimiser's projection onto the feasible side: outside it the rollout gradient
    grows like e^(lambda t) and swamps the rate penalty's own gradient in the batch loss.
    Each step is the smallest change of z (least-norm, log-gain units) that brings every
    violated coordinate's worst draw to RESTORE_TARGET x the limit to first order, so
    gains that do not act on a violated factor do not move. A limit it cannot reach in RESTORE_STEPS (frozen
    or bounded gains) leaves the penalty in the loss to do the rest (``met`` False).
    """
    limit = tuner.problem.loss.rate_limit
    if tuner.problem.loss.rate_weight == 0:
        return Restored(z, 0, True)
    for step in range(RESTORE_STEPS + 1):
        factors, jacobian = (np.asarray(x, dtype=np.float64) for x in tuner.control_rate(z, iteration))
        worst = np.argmax(factors, axis=0)  # per coordinate, the draw with the largest factor
        columns = np.arange(factors.shape[1])
        worst_factor, worst_row = factors[worst, columns], jacobian[worst, columns]
        active = worst_factor > limit
        if not active.any():
            return Restored(z, step, True)
        if step == RESTORE_STEPS:
            break
        # One equation per violated coordinate (its worst draw; the other draws' rows are
        # nearly parallel to it, and asking all of them to land on the target exactly
        # would take huge steps), least-norm, the step capped at a factor e per gain.
        residual = worst_factor[active] - RESTORE_TARGET * limit
        dz = np.linalg.lstsq(worst_row[active], -residual, rcond=None)[0]
        z = _moved(tuner, z, _capped(dz))
    return Restored(z, RESTORE_STEPS, False)


def _capped(dz, most: float = RESTORE_MAX_STEP):
    """dz scaled so that no z entry moves by more than ``most``."""
    return dz * min(1.0, most / max(np.max(np.abs(dz)), 1e-300))


def _moved(tuner: Tuner, z, dz):
    """z + dz (dz float64, numpy) in z's dtype, placed as the optimiser's iterates are."""
    return tuner.place(jnp.asarray(np.asarray(z, dtype=np.float64) + dz, dtype=jnp.asarray(z).dtype))


# 1/s: restore the slowest mode's growth rate to this much below the limit. Small: an integral
# loop's slowest mode decays slowly by nature (Table I on the ideal plant: -0.0015 /s), so a
# target far below 0 cannot be reached and would only make the Newton steps overshoot.
STABILITY_MARGIN = 0.05
STABILITY_HALVINGS = 4  # a step after which a draw's flight fails is halved up to this many times


def least_norm_step(rows, bounds):
    """The smallest dz with ``rows @ dz <= bounds`` (a quadratic programme, SLSQP), or None where
    no dz meets them all. ``rows`` (m, P): linearised constraints, ``bounds`` (m,)."""
    scale = np.maximum(np.linalg.norm(rows, axis=1), 1e-300)  # each row to unit length: one tolerance for all
    a, b = rows / scale[:, None], bounds / scale
    start = np.linalg.lstsq(a, np.minimum(b, 0.0), rcond=None)[0]
    result = scipy.optimize.minimize(
        lambda x: 0.5 * x @ x, start, jac=lambda x: x, method="SLSQP",
        constraints=[{"type": "ineq", "fun": lambda x: b - a @ x, "jac": lambda x: -a}],
        options={"maxiter": 200, "ftol": 1e-12},
    )  # fmt: skip
    dz = result.x
    return dz if np.all(a @ dz <= b + 1e-6) else None


def restore_stability(tuner: Tuner, z, iteration: int) -> Restored:
    """z moved until the sampled loop's growth rate (rise_jax.analysis.sampled_loop) is
    below ``LossConfig.stability_limit`` on every training draw of ``iteration``; unchanged
    if it already is, or if the term is off.

    The same projection as :func:`restore_control_rate`, for the same reason: a rollout of
    a loop that diverges from the start has a gradient dominated by the growing mode.
    The growth rate is the largest over the analysis windows along the flight, and each
    evaluation gives the gradient of only the window holding it, so a Newton step on that
    one alone pushes another window up and the next step pushes it back. So every
    (draw, window) whose gradient has been seen is kept as a linearised constraint, with
    its current growth rate and the latest gradient seen for it, and each step is the
    least-norm change of z that brings all of them to STABILITY_MARGIN below the limit to
    first order (:func:`least_norm_step`), capped at a factor e per gain. A step after
    which a draw's flight reaches fewer windows than it did from the starting z (it fails
    on the way: the gains left the region where it holds) is halved, up to
    STABILITY_HALVINGS times. The floor is the start's, not the last point's: a loop
    that diverges from the start has flights that fail early, and the way to a decaying
    one can pass through points whose flights fail at other windows. ``met`` is False
    where the limit was not reached: in RESTORE_STEPS steps, or where no step can move
    the violated modes.
    """
    loss = tuner.problem.loss
    if loss.stability_weight == 0:
        return Restored(z, 0, True)
    target = loss.stability_limit - STABILITY_MARGIN
    seen: dict[tuple[int, int], np.ndarray] = {}  # (draw, window) -> its latest gradient row
    accepted, step_taken, halvings, floor = None, None, 0, None
    for step in range(RESTORE_STEPS + 1):
        sigma, dsigma, rates = tuner.stability_windows(z, iteration)
        flown = np.sum(np.isfinite(rates), axis=1)  # windows each draw's flight reached (0: it failed at once)
        if floor is None:
            floor = flown  # the start's
        elif np.any(flown < floor):
            if halvings == STABILITY_HALVINGS or step == RESTORE_STEPS:
                return Restored(accepted, step, False)
            halvings += 1
            step_taken = step_taken / 2
            z = _moved(tuner, accepted, step_taken)
            continue
        finite = np.isfinite(sigma)
        if not finite.any():
            return Restored(z, step, False)
        if np.max(sigma[finite]) <= loss.stability_limit:
            return Restored(z, step, True)
        if step == RESTORE_STEPS:
            break
        for draw in np.flatnonzero(finite):
            seen[(int(draw), int(np.nanargmax(rates[draw])))] = np.asarray(dsigma[draw], dtype=np.float64)
        # A mode no gain moves (frozen or bounded gains) cannot be a constraint of the step:
        # the step serves the others, and the penalty in the loss does the rest.
        keys = [key for key in seen if np.isfinite(rates[key]) and np.any(seen[key] != 0)]
        if not keys:
            return Restored(z, step, False)
        rows = np.array([seen[key] for key in keys])
        current = np.array([rates[key] for key in keys], dtype=np.float64)
        dz = least_norm_step(rows, target - current)
        if dz is None or not np.any(np.abs(dz) > 1e-12):
            return Restored(z, step, False)  # no step meets them all, or what is left above the limit no gain moves
        accepted, step_taken, halvings = z, _capped(dz), 0
        z = _moved(tuner, z, step_taken)
    return Restored(z, RESTORE_STEPS, False)


class Restorations(NamedTuple):
    """:func:`restore_limits`'s result: the point, and each restoration's steps and whether it met its limit."""

    z: object
    rate: Restored
    stability: Restored


def restore_limits(tuner: Tuner, z, iteration: int) -> Restorations:
    """:func:`restore_control_rate`, then :func:`restore_stability` from where it ended."""
    rate = restore_control_rate(tuner, z, iteration)
    stability = restore_stability(tuner, rate.z, iteration)
    return Restorations(stability.z, rate, stability)


def restoration_line(restored: Restorations, loss, moved) -> str | None:
    """What the start's restoration did, in one line (None where it moved nothing): each limit
    reached and in how many steps, each one missed, and ``moved()``'s gain entries."""
    limits = [(restored.rate, f"the control-rate limit {loss.rate_limit:g}"),
              (restored.stability, f"a sampled-loop growth rate below {loss.stability_limit:g} /s")]  # fmt: skip
    reached = [f"{what} in {r.steps} steps" for r, what in limits if r.steps and r.met]
    missed = [f"{what} after {r.steps} steps" for r, what in limits if not r.met]
    if not reached and not missed:
        return None
    entries = moved()
    parts = ([f"restored {' and '.join(reached)}"] if reached else []) + [f"did not reach {m}" for m in missed]
    return "; ".join(parts) + ": " + (", ".join(entries) if entries else "no entry moved by more than 1 %")


def moved_gains(param, before, after, rtol: float = 0.01) -> list[str]:
    """'NAME[i] old -> new' for every gain entry that differs by more than ``rtol``."""
    a, b = param.to_gains(jnp.asarray(before)), param.to_gains(jnp.asarray(after))
    lines = []
    for name in param.names:
        old, new = np.atleast_1d(np.asarray(a[name])), np.atleast_1d(np.asarray(b[name]))
        for i in np.flatnonzero(np.abs(new - old) > rtol * np.abs(old)):
            lines.append(f"{name}[{i}] {old[i]:.4g} -> {new[i]:.4g}")
    return lines


def run_tuning(tuner: Tuner, files: RunFiles, resume: bool = False, log=print) -> dict:
    """Run the configured method; returns {'best_gains', 'best', 'history', 'rollouts', 'z'}.

    ``z`` is the last iterate (Adam) or the search's final centre (CMA-ES mean, random
    search incumbent). ``resume``: continue from the checkpoint in ``files.out``, which must
    have been made with the same :func:`run_fingerprint` (``iterations`` may differ);
    otherwise ValueError naming every differing setting. ``log(line)`` receives progress:
    a note for each program as it compiles, and one line per iteration with the losses,
    the elapsed time and an ETA. The programs of the first iteration compile side by side
    before it (:meth:`Tuner.compile_first`; :func:`serial_compile`: each at its first call).
    """
    fingerprint = run_fingerprint(tuner.problem, tuner.config, tuner.param)
    state = files.load_checkpoint(fingerprint) if resume else None
    run = _Run(tuner, files, fingerprint, log, state[0]["wall_time_s"] if state else 0.0)
    first = int(state[0].get("iteration", -1)) + 1 if state else 0
    if not serial_compile() and first < tuner.config.iterations:
        # The first iteration still warms up (its small eager programs): its lap stays out of the ETA.
        run.compiled_ahead = tuner.compile_first(first, log) > 0
    if tuner.config.method == "adam":
        return _run_adam(run, state)
    return _run_derivative_free(run, state)


def serial_compile() -> bool:
    """``$RISE_JAX_SERIAL_COMPILE`` set (and not 0): each program compiles at its first call, one
    after another, instead of side by side before the first iteration (:meth:`Tuner.compile_first`)."""
    return os.environ.get(SERIAL_COMPILE_ENV, "").strip() not in ("", "0")


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


class _Run:
    """What every iteration of either loop does around its step: held-out evaluation and
    best gains, history, checkpoint, progress line. Times the run (including the time
    before a --resume) and takes the ETA from this process's iterations, leaving out those
    that compiled something."""

    def __init__(self, tuner: Tuner, files: RunFiles, fingerprint: dict, log, previous_s: float):
        self.tuner, self.files, self.fingerprint, self.log = tuner, files, fingerprint, log
        self.start = time.perf_counter() - float(previous_s)
        self.mark = time.perf_counter()
        self.laps: list[float] = []
        self.compiled = False  # something compiled during the current iteration
        self.compiled_ahead = False  # the first iteration's programs compiled before it (Tuner.compile_first)

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def begin(self, program: str) -> None:
        """Start an iteration whose step runs ``program`` (announced if it compiles now)."""
        self.compiled = self._announce(program, self.tuner.config.draws) or self.compiled_ahead
        self.compiled_ahead = False

    def _announce(self, program: str, count: int) -> bool:
        compiled = self.tuner.first_call(program, count)
        if compiled:
            self.log(f"compiling the {program} ({count} draws)...")
        return compiled

    def evaluate(self, z) -> dict:
        self.compiled |= self._announce("held-out evaluation", self.tuner.config.heldout_draws)
        return self.tuner.evaluate_heldout(self.tuner.param.to_gains(jnp.asarray(z)))

    def initial_best(self, z) -> dict:
        report = self.evaluate(z)
        self.files.write_best(self.tuner.param.to_gains(jnp.asarray(z)))
        self.mark = time.perf_counter()
        return {"cost": report["mean_cost"], "z": np.asarray(z), "report": report, "iteration": -1}

    def improve(self, best: dict, z, it: int) -> tuple[float, dict]:
        """(held-out cost of z, best so far): best_gains.json is rewritten when z is better."""
        report = self.evaluate(z)
        held = report["mean_cost"]
        if held < best["cost"]:
            best = {"cost": held, "z": np.asarray(z), "report": report, "iteration": it}
            self.files.write_best(self.tuner.param.to_gains(jnp.asarray(z)))
        return held, best

    def end(self, it, total, history, train, held, best, eps, doc: dict, arrays: dict) -> None:
        """Record iteration ``it``: history row and file, checkpoint, progress line."""
        tuner = self.tuner
        history.append({
            "iteration": it, "rollouts": tuner.rollouts, "train_loss": train, "heldout_cost": held,
            "best_heldout_cost": best["cost"], "eps": eps, "wall_time_s": self.elapsed(),
        })  # fmt: skip
        self.files.write_history(history)
        doc = {
            "fingerprint": self.fingerprint, "method": tuner.config.method, "iteration": it, "history": history,
            "rollouts": tuner.rollouts, "wall_time_s": self.elapsed(),
            "best": {"cost": best["cost"], "iteration": best["iteration"], "report": best["report"]}, **doc,
        }  # fmt: skip
        self.files.save_checkpoint(doc, {"best_z": best["z"], **arrays})
        now = time.perf_counter()
        if not self.compiled:
            self.laps.append(now - self.mark)
        self.mark = now
        eta = (total - it - 1) * float(np.mean(self.laps)) if self.laps else None
        held_s = f"{held:.4g}" if math.isfinite(held) else "-"
        self.log(
            f"[{it + 1:4d}/{total}] rollouts {tuner.rollouts:7d}  train {train:.4g}  held-out {held_s}  "
            f"best {best['cost']:.4g}  elapsed {_duration(self.elapsed())}  eta {_duration(eta)}"
        )

    def restore_rate(self, z, iteration: int):
        """The starting point moved onto the control-rate and stability limits (:func:`restore_limits`), reported."""
        loss = self.tuner.problem.loss
        if loss.rate_weight == 0 and loss.stability_weight == 0:
            return z
        if loss.rate_weight:
            self._announce("control-rate check", self.tuner.config.draws)
        if loss.stability_weight:
            self._announce("sampled-loop stability check", self.tuner.config.draws)
        restored = restore_limits(self.tuner, z, iteration)
        self.files.write_start(self.tuner.param.to_gains(jnp.asarray(restored.z)))
        line = restoration_line(restored, loss, lambda: moved_gains(self.tuner.param, z, restored.z))
        if line:
            self.log(line)
        return restored.z

    def restore(self, state) -> tuple[int, list, dict]:
        """(first iteration, history, best) of a loaded checkpoint; sets the rollout counter."""
        doc, arrays = state
        try:
            best = dict(doc["best"], z=self.array(arrays, "best_z", (self.tuner.param.size,)))
            self.tuner.rollouts = int(doc["rollouts"])
            return int(doc["iteration"]) + 1, list(doc["history"]), best
        except CheckpointError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise self.files.unreadable(f"bad entry: {exc}") from None

    def array(self, arrays: dict, key: str, shape) -> np.ndarray:
        if key not in arrays:
            raise self.files.unreadable(f"its arrays file has no {key!r}")
        if arrays[key].shape != tuple(shape):
            raise self.files.unreadable(f"{key!r} has shape {arrays[key].shape}, expected {tuple(shape)}")
        return arrays[key]


def _run_adam(run: _Run, state):
    tuner = run.tuner
    config, param = tuner.config, tuner.param
    opt = _optimizer(config)
    z = tuner.place(param.initial_z)
    opt_state = opt.init(z)
    step_scale = 1.0  # halved at every return to the best iterate
    if state is None:
        first, history = 0, []
        best = run.initial_best(z)
        z = run.restore_rate(z, 0)
        opt_state = opt.init(z)
    else:
        first, history, best = run.restore(state)
        step_scale = float(state[0].get("step_scale", 1.0))
        z = tuner.place(jnp.asarray(run.array(state[1], "z", (param.size,))))
        leaves, treedef = jax.tree.flatten(opt_state)
        restored = [run.array(state[1], f"opt_state_{i}", np.shape(x)).astype(x.dtype) for i, x in enumerate(leaves)]
        opt_state = jax.tree.unflatten(treedef, [jnp.asarray(x) for x in restored])
    for it in range(first, config.iterations):
        run.begin("training loss")
        loss, grad, _ = tuner.loss_and_grad(z, it)
        updates, opt_state = opt.update(grad, opt_state, z)
        updates = jax.tree.map(lambda u: step_scale * u, updates)
        z = restore_limits(tuner, tuner.place(optax.apply_updates(z, updates)), it + 1).z
        held = math.nan
        if (it + 1) % config.eval_every == 0 or it == config.iterations - 1:
            held, best = run.improve(best, z, it)
            if config.revert_factor and held > config.revert_factor * best["cost"]:
                # The iterate has walked off (typically into draws that fail): continue from
                # the best gains with a fresh Adam state and half the step.
                step_scale *= 0.5
                run.log(f"held-out cost {held:.4g} > {config.revert_factor:g} x best {best['cost']:.4g}: back to the "
                        f"best gains (iteration {best['iteration'] + 1}), step x {step_scale:g}")  # fmt: skip
                z = restore_limits(tuner, tuner.place(jnp.asarray(best["z"], dtype=z.dtype)), it + 1).z
                opt_state = opt.init(z)
        arrays = {"z": z, **{f"opt_state_{i}": x for i, x in enumerate(jax.tree.leaves(opt_state))}}
        doc = {"step_scale": step_scale}
        run.end(it, config.iterations, history, float(loss), held, best, config.eps_at(it), doc, arrays)
    return {"best_gains": param.to_gains(jnp.asarray(best["z"])), "best": best, "history": history,
            "rollouts": tuner.rollouts, "z": np.asarray(z)}  # fmt: skip


def _cma_strategy(mean, sigma: float, covariance, config: TuneConfig, rng: np.random.Generator, popsize=None):
    """A CMA-ES (the ``cma`` package) around ``mean`` with step ``sigma`` and covariance C
    (None: the identity), drawing its samples from ``rng`` (whose state a checkpoint keeps);
    ``popsize`` candidates per generation (None: ``config.popsize``).

    A resumed run rebuilds the strategy from the stored mean, step size and covariance;
    its evolution paths and internal counters start again from zero, so CMA-ES resumes
    the same search distribution but is not bit-identical to an uninterrupted run (Adam
    and random search are).
    """
    # seed NaN: cma leaves numpy's global RNG alone (it seeds that one only, for its default randn).
    opts = {"popsize": popsize or config.popsize, "verbose": -9, "seed": math.nan, "randn": lambda *shape: rng.standard_normal(shape)}
    es = cma.CMAEvolutionStrategy(np.asarray(mean, dtype=np.float64), float(sigma), opts)
    if covariance is not None:
        es.sm.C = np.array(covariance, dtype=np.float64)
        es.sm.update_now(-1)  # re-decompose C (the sampler draws from its eigenbasis)
    return es


# CMA-ES with ``cma_restarts``: a restart when cma's own stopping rules fire or when the best
# gains (by held-out cost) have not improved for this many generations since the (re)start.
CMA_STALL_GENERATIONS = 3
CMA_POPSIZE_FACTOR = 2  # IPOP: each restart doubles the population


def cma_default_popsize(dimension: int) -> int:
    """CMA-ES's default population for ``dimension`` free entries: 4 + floor(3 ln n)."""
    return 4 + int(3 * math.log(dimension))


TPE_RANGE = 3.0  # TPE's search box: z0 +- 3 per entry (each gain within a factor e^3 ~ 20 of its start)


def _tpe_study(z0: np.ndarray, config: TuneConfig, previous_z=(), previous_costs=()):
    """An optuna TPE study over the box z0 +- TPE_RANGE, holding the trials told so far.

    optuna is an optional dependency (``pip install 'rise_jax[baselines]'``), imported
    only when this baseline runs. A resumed run re-adds the stored trials; the sampler's
    own random state starts again from the seed, so (like CMA-ES) it continues the same
    search but is not bit-identical to an uninterrupted run.
    """
    try:
        import optuna
    except ImportError:
        raise ValueError("--method tpe needs optuna: pip install 'rise_jax[baselines]' (or pip install optuna)") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    space = {f"z{i}": optuna.distributions.FloatDistribution(c - TPE_RANGE, c + TPE_RANGE) for i, c in enumerate(z0)}
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=config.seed, multivariate=True))
    for z, cost in zip(previous_z, previous_costs):
        params = {f"z{i}": float(np.clip(v, c - TPE_RANGE, c + TPE_RANGE)) for i, (v, c) in enumerate(zip(z, z0))}
        study.add_trial(optuna.trial.create_trial(params=params, distributions=space, value=float(cost)))
    return study, space


def _run_derivative_free(run: _Run, state):
    """CMA-ES, optuna's TPE or random search at the same rollout budget as Adam, on the
    training cost with the exact sign (the smooth sign's width plays no part: history's
    eps is NaN). Each generation's candidates are scored on the same training draws
    (generation g on iteration g's draws).

    CMA-ES with ``config.cma_restarts``: when it stalls (cma's stopping rules, or no better
    held-out cost for CMA_STALL_GENERATIONS generations) it restarts from the best gains
    with step ``sigma0`` and CMA_POPSIZE_FACTOR x the population (IPOP, Auger & Hansen
    2005), as long as a generation still fits the ``iterations x draws`` training budget."""
    tuner = run.tuner
    config, param = tuner.config, tuner.param
    generations = (config.iterations * config.draws) // (config.draws * config.popsize)
    popsize, restarts, restarted_at, spent = config.popsize, 0, 0, 0  # spent: training rollouts
    z0 = np.asarray(param.initial_z, dtype=np.float64)
    if state is None:
        best = run.initial_best(z0)
    z0 = np.asarray(run.restore_rate(tuner.place(jnp.asarray(param.initial_z)), 0), dtype=np.float64)
    rng = np.random.default_rng(config.seed)
    cmaes, tpe = config.method == "cmaes", config.method == "tpe"
    mean, sigma, covariance = z0, config.sigma0, None
    incumbent = {"cost": math.inf, "z": z0}
    told_z, told_cost = np.zeros((0, param.size)), np.zeros(0)
    if state is None:
        generation, history = 0, []
    else:
        generation, history, best = run.restore(state)
        doc, arrays = state
        try:
            rng.bit_generator.state = doc["rng"]
            if cmaes:
                mean, sigma = run.array(arrays, "cma_mean", (param.size,)), float(doc["cma_sigma"])
                covariance = run.array(arrays, "cma_C", (param.size, param.size))
                popsize, restarts = int(doc.get("cma_popsize", popsize)), int(doc.get("cma_restarts", 0))
                restarted_at = int(doc.get("cma_restarted_at", 0))
            else:
                incumbent = {"cost": float(doc["incumbent_cost"]), "z": run.array(arrays, "incumbent_z", (param.size,))}
            spent = int(doc.get("training_rollouts", generation * config.popsize * config.draws))
            if tpe:
                told_z = run.array(arrays, "tpe_z", (int(doc["tpe_trials"]), param.size))
                told_cost = run.array(arrays, "tpe_cost", (int(doc["tpe_trials"]),))
        except CheckpointError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise run.files.unreadable(f"bad entry: {exc}") from None
    es = _cma_strategy(mean, sigma, covariance, config, rng, popsize) if cmaes else None
    study, space = _tpe_study(z0, config, told_z, told_cost) if tpe else (None, None)
    budget = config.iterations * config.draws
    while spent + popsize * config.draws <= budget:
        if cmaes and restarts < config.cma_restarts and generation > restarted_at:
            stalled = generation - max(best["iteration"] + 1, restarted_at) >= CMA_STALL_GENERATIONS
            if (es.stop() or stalled) and spent + CMA_POPSIZE_FACTOR * popsize * config.draws <= budget:
                popsize, restarts, restarted_at = CMA_POPSIZE_FACTOR * popsize, restarts + 1, generation
                run.log(f"CMA-ES restart {restarts}: population {popsize}, from the best gains "
                        f"(generation {best['iteration'] + 1}), step {config.sigma0:g}")  # fmt: skip
                es = _cma_strategy(np.asarray(best["z"], dtype=np.float64), config.sigma0, None, config, rng, popsize)
        run.begin("training cost")
        if cmaes:
            candidates = es.ask()
        elif tpe:
            trials = [study.ask(space) for _ in range(config.popsize)]
            candidates = [np.array([t.params[f"z{i}"] for i in range(param.size)]) for t in trials]
        else:
            candidates = [z0 + config.random_scale * rng.standard_normal(z0.shape) for _ in range(config.popsize)]
        costs = [tuner.train_cost(param.to_gains(jnp.asarray(c)), generation) for c in candidates]
        spent += len(candidates) * config.draws
        if cmaes:
            es.tell(candidates, costs)
            centre = np.asarray(es.result.xfavorite)
        else:
            if tpe:
                for trial, cost in zip(trials, costs):
                    study.tell(trial, cost)
                told_z, told_cost = np.vstack([told_z, candidates]), np.concatenate([told_cost, costs])
            i = int(np.argmin(costs))
            if costs[i] < incumbent["cost"]:
                incumbent = {"cost": costs[i], "z": np.asarray(candidates[i])}
            centre = incumbent["z"]
        held = math.nan
        last = spent + popsize * config.draws > budget
        if (generation + 1) % max(1, config.eval_every // popsize) == 0 or last:
            held, best = run.improve(best, centre, generation)
        if cmaes:
            doc, arrays = {"cma_sigma": float(es.sigma)}, {"cma_mean": es.mean, "cma_C": es.sm.C}
            doc.update(cma_popsize=popsize, cma_restarts=restarts, cma_restarted_at=restarted_at)
        else:
            doc, arrays = {"incumbent_cost": incumbent["cost"]}, {"incumbent_z": incumbent["z"]}
            if tpe:
                doc["tpe_trials"] = len(told_cost)
                arrays.update(tpe_z=told_z, tpe_cost=told_cost)
        doc["rng"], doc["training_rollouts"] = rng.bit_generator.state, spent
        total = generation + 1 + (budget - spent) // (popsize * config.draws) if restarts else generations
        run.end(generation, total, history, float(np.min(costs)), held, best, math.nan, doc, arrays)
        generation += 1
    centre = np.asarray(es.mean) if cmaes else incumbent["z"]
    return {"best_gains": param.to_gains(jnp.asarray(best["z"])), "best": best, "history": history,
            "rollouts": tuner.rollouts, "z": centre, "restarts": restarts, "popsize": popsize}  # fmt: skip
