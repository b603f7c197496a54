"""The tuning loop: Adam (optax) on the smoothed-sign batch loss, CMA-ES and random search
baselines on the same loss, all judged on one held-out draw set with the EXACT sign.

Budget is counted in rollouts (one draw simulated once = one rollout; a gradient
evaluation of B draws counts B, although reverse mode costs ~2-3x a forward pass --
wall time is reported beside it). Every ``eval_every`` iterations the held-out set is
evaluated; the best gains by held-out mean cost are written to ``best_gains.json`` the
moment they improve, and a checkpoint (optimiser state included) after every iteration,
so SIGINT or a crash loses nothing and ``resume=True`` continues the same history.
"""

from __future__ import annotations

import csv
import math
import pickle
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from rise_jax.devices import shard_draws
from rise_jax.gains import save_gains
from rise_jax.rollout import OK, SimSettings
from rise_jax.statistics import clopper_pearson
from rise_jax.uncertainty import UncertaintySpec, make_batch_sampler
from tuning.loss import LossConfig, aggregate, make_batch_evaluation, make_batch_loss
from tuning.parametrize import GainParametrization

HELD_OUT_STREAM = 1_000_003  # fold_in offset: held-out draws never overlap training draws
HISTORY_FIELDS = ("iteration", "rollouts", "train_loss", "heldout_cost", "best_heldout_cost", "eps", "wall_time_s")


@dataclass(frozen=True)
class TuneConfig:
    method: str = "adam"  # adam | cmaes | random
    iterations: int = 200  # Adam steps; for cmaes/random the budget is iterations * draws rollouts
    draws: int = 64  # training draws per loss evaluation
    heldout_draws: int = 64
    eval_every: int = 10
    lr: float = 0.05  # Adam step in log-gain units (0.05 ~ 5 % per step)
    lr_schedule: str = "constant"  # constant | cosine
    clip_norm: float = 1.0  # global-norm gradient clipping
    fresh_draws: bool = True  # new training draws every iteration (else one fixed set)
    eps: float = 0.05  # smooth-sign width at the start
    eps_final: float | None = None  # anneal geometrically to this width (None: constant)
    seed: int = 0
    popsize: int = 8  # CMA-ES population
    sigma0: float = 0.3  # CMA-ES initial step (log-gain units)
    random_scale: float = 1.0  # random search: z = z0 + random_scale * N(0, 1)

    def __post_init__(self):
        if self.method not in ("adam", "cmaes", "random"):
            raise ValueError(f"unknown method {self.method!r}; choose adam, cmaes or random")
        for name in ("iterations", "draws", "heldout_draws", "eval_every", "popsize"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("lr", "eps", "sigma0", "random_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")

    def eps_at(self, iteration: int) -> float:
        if self.eps_final is None or self.iterations <= 1:
            return self.eps
        frac = min(iteration / (self.iterations - 1), 1.0)
        return float(self.eps * (self.eps_final / self.eps) ** frac)


@dataclass
class Problem:
    """Everything a tuning run simulates: fixed during the run."""

    model: object
    nominal: object
    scenario: object
    controller: str
    initial_gains: dict
    settings: SimSettings  # evaluation settings (exact sign); training uses a smooth-sign copy
    uncertainty: UncertaintySpec = field(default_factory=UncertaintySpec)
    loss: LossConfig = field(default_factory=LossConfig)


class Tuner:
    """Holds compiled loss/evaluation functions and the draw streams of one problem.

    The compiled functions depend only on the problem and the parametrisation (and, for
    the training loss, on eps), never on the rest of the TuneConfig, so
    :meth:`with_config` can hand them to a tuner with other iterations, method, lr, ...
    """

    def __init__(self, problem: Problem, config: TuneConfig, param: GainParametrization):
        self.problem, self.config, self.param = problem, config, param
        p = problem
        self.sampler = make_batch_sampler(p.nominal, p.scenario.disturbance, p.uncertainty)
        self._train_fns: dict[float, object] = {}  # eps -> jitted batch loss; shared by with_config
        eval_settings = replace(p.settings, record=False, control=replace(p.settings.control, sign="exact"))
        self.evaluate_fn = make_batch_evaluation(p.model, p.controller, eval_settings, p.loss)
        self._set_streams()
        self.rollouts = 0

    def _set_streams(self):
        self.heldout = self._draws(HELD_OUT_STREAM, self.config.heldout_draws)

    def with_config(self, **changes) -> "Tuner":
        """A tuner for ``replace(config, **changes)`` sharing this one's compiled functions.

        Changing ``eps`` reuses a compiled loss when one exists for that width; changing
        ``seed`` or ``heldout_draws`` re-draws the held-out set (jit recompiles only for a
        new batch size). The rollout counter starts at 0.
        """
        other = object.__new__(Tuner)
        other.__dict__.update(self.__dict__)
        other.config = replace(self.config, **changes)
        if other.config.seed != self.config.seed or other.config.heldout_draws != self.config.heldout_draws:
            other._set_streams()
        other.rollouts = 0
        return other

    def train_settings(self, eps: float) -> SimSettings:
        s = self.problem.settings
        # checkpoint_every / remat_step are the problem's (tune CLI: 500-step chunks, no
        # per-step remat: 16 draws x 2 s f32, value_and_grad 1.56 s / 39 MiB of XLA temp
        # buffers against 1.80 s / 0 MiB with 100-step chunks + remat, experiments/bench.py (d)).
        return replace(s, record=False, control=replace(s.control, sign="smooth", sign_eps=eps))

    def _draws(self, stream: int, count: int):
        return _draw_set(self.sampler, self.config.seed, stream, count)

    def training_draws(self, iteration: int):
        return self._draws(_training_stream(self.config, iteration), self.config.draws)

    def train_fn(self, iteration: int = 0):
        """The compiled batch loss (``make_batch_loss``) for iteration's smooth-sign width."""
        eps = self.config.eps_at(iteration)
        fn = self._train_fns.get(eps)
        if fn is None:
            if len(self._train_fns) > 4:  # annealing: keep the compile cache bounded
                self._train_fns.clear()
            fn = make_batch_loss(self.problem.model, self.problem.controller, self.param, self.train_settings(eps), self.problem.loss)
            self._train_fns[eps] = fn
        return fn

    def loss_and_grad(self, z, iteration: int):
        fn = self.train_fn(iteration)
        (draws, keys) = self.training_draws(iteration)
        self.rollouts += self.config.draws
        return fn(z, self.problem.nominal, draws.params, self.problem.scenario, draws.disturbance, keys)

    def train_cost(self, gains, iteration: int) -> float:
        """Mean training cost (exact sign) of gains on iteration's draws (derivative-free methods)."""
        draws, keys = self.training_draws(iteration)
        self.rollouts += self.config.draws
        costs, _ = self.evaluate_fn(gains, self.problem.nominal, draws.params, self.problem.scenario, draws.disturbance, keys)
        return float(aggregate(costs, self.problem.loss)[0])

    def evaluate_heldout(self, gains) -> dict:
        """Held-out report with the exact sign (not counted in the tuning budget)."""
        draws, keys = self.heldout
        costs, m = self.evaluate_fn(gains, self.problem.nominal, draws.params, self.problem.scenario, draws.disturbance, keys)
        return heldout_report(np.asarray(costs), m, self.problem.settings)


def _draw_set(sampler, seed: int, stream: int, count: int):
    """(Draws, noise keys) of one stream: draw i depends only on (seed, stream, i)."""
    key = jax.random.fold_in(jax.random.key(seed), stream)
    draws = sampler(key, np.arange(count))
    keys = jax.random.split(jax.random.fold_in(key, 7), count)
    # Split over the devices (one per CPU core, rise_jax.devices): the jitted batch loss
    # then runs its shards side by side; the mean over draws is the same either way.
    return shard_draws((draws, keys))


def _training_stream(config: TuneConfig, iteration: int) -> int:
    return iteration + 1 if config.fresh_draws else 0


def training_draw_set(problem: Problem, config: TuneConfig, iteration: int = 0):
    """The training (Draws, keys) a Tuner of ``problem`` / ``config`` uses at ``iteration``
    (available before a Tuner exists: ``--enforce-lemma2`` needs them for the bounds)."""
    sampler = make_batch_sampler(problem.nominal, problem.scenario.disturbance, problem.uncertainty)
    return _draw_set(sampler, config.seed, _training_stream(config, iteration), config.draws)


def heldout_report(costs: np.ndarray, metrics, settings: SimSettings, confidence: float = 0.95) -> dict:
    status = np.asarray(metrics.status)
    ok = status == OK
    final_pos = np.linalg.norm(np.asarray(metrics.final_rms_position_error), axis=-1)
    final_axes = np.asarray(metrics.final_rms_position_error)
    duration = settings.n_steps * settings.control_period
    effort = np.asarray(metrics.integrated_squared_effort)
    low, high = clopper_pearson(int(ok.sum()), int(ok.size), confidence)
    good = ok if ok.any() else np.ones_like(ok)
    return {
        "mean_cost": float(np.mean(costs)),
        "p95_cost": float(np.percentile(costs, 95)),
        "success_rate": float(ok.mean()),
        "success_ci": [low, high],
        "mean_completed_fraction": float(np.mean(np.asarray(metrics.completed_fraction))),
        "median_final_rms_position_error_m": float(np.median(final_pos[good])),
        "median_final_rms_position_error_xyz_m": np.median(final_axes[good], axis=0).tolist(),
        "p95_final_rms_position_error_m": float(np.percentile(final_pos[good], 95)),
        "peak_abs_input": np.max(np.asarray(metrics.peak_abs_input)[good], axis=0).tolist(),
        "rms_input_deviation_from_hover": np.sqrt(np.mean(effort[good], axis=0) / duration).tolist(),
        "saturation_time_s_mean": np.mean(np.asarray(metrics.saturation_time)[good], axis=0).tolist(),
        "draws": int(ok.size),
    }


def _optimizer(config: TuneConfig):
    lr = config.lr
    if config.lr_schedule == "cosine":
        lr = optax.cosine_decay_schedule(config.lr, config.iterations)
    elif config.lr_schedule != "constant":
        raise ValueError(f"unknown lr_schedule {config.lr_schedule!r}")
    return optax.chain(optax.clip_by_global_norm(config.clip_norm), optax.adam(lr))


class RunFiles:
    """The output folder of a run: history.csv, best_gains.json, checkpoint.pkl."""

    def __init__(self, out: Path, controller: str):
        self.out, self.controller = Path(out), controller
        self.out.mkdir(parents=True, exist_ok=True)

    @property
    def checkpoint(self) -> Path:
        return self.out / "checkpoint.pkl"

    def write_history(self, history: list[dict]) -> None:
        with open(self.out / "history.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=HISTORY_FIELDS)
            writer.writeheader()
            writer.writerows(history)

    def write_best(self, gains: dict) -> None:
        save_gains(self.out / "best_gains.json", self.controller, gains)

    def save_checkpoint(self, state: dict) -> None:
        tmp = self.checkpoint.with_suffix(".tmp")
        with open(tmp, "wb") as f:
            pickle.dump(jax.tree.map(lambda x: np.asarray(x) if isinstance(x, jax.Array) else x, state), f)
        tmp.replace(self.checkpoint)  # atomic: a crash mid-write keeps the previous checkpoint

    def load_checkpoint(self) -> dict:
        with open(self.checkpoint, "rb") as f:
            return pickle.load(f)


def run_tuning(tuner: Tuner, files: RunFiles, resume: bool = False, log=print) -> dict:
    """Run the configured method; returns {'best_gains', 'best_heldout', 'history', 'rollouts'}."""
    config = tuner.config
    start = time.perf_counter()
    state = files.load_checkpoint() if resume else None
    if state is not None and state["method"] != config.method:
        raise ValueError(f"checkpoint in {files.out} is from method {state['method']!r}, not {config.method!r}")
    if config.method == "adam":
        return _run_adam(tuner, files, state, start, log)
    return _run_derivative_free(tuner, files, state, start, log)


def _progress(log, it, total, rollouts, train, held, best):
    held_s = f"{held:.4g}" if held is not None and math.isfinite(held) else "-"
    log(f"[{it + 1:4d}/{total}] rollouts {rollouts:7d}  train {train:.4g}  held-out {held_s}  best {best:.4g}")


def _run_adam(tuner: Tuner, files: RunFiles, state, start, log):
    config, param = tuner.config, tuner.param
    opt = _optimizer(config)
    if state is None:
        z = param.initial_z
        opt_state = opt.init(z)
        first, history = 0, []
        initial = tuner.evaluate_heldout(param.to_gains(z))
        best = {"cost": initial["mean_cost"], "z": np.asarray(z), "report": initial, "iteration": -1}
        files.write_best(param.to_gains(z))
    else:
        z = jnp.asarray(state["z"])
        opt_state = jax.tree.map(jnp.asarray, state["opt_state"])
        first, history, best = int(state["iteration"]) + 1, list(state["history"]), state["best"]
        tuner.rollouts = int(state["rollouts"])
        start -= float(state["wall_time_s"])
    for it in range(first, config.iterations):
        loss, grad, _ = tuner.loss_and_grad(z, it)
        updates, opt_state = opt.update(grad, opt_state, z)
        z = optax.apply_updates(z, updates)
        held = float("nan")
        if (it + 1) % config.eval_every == 0 or it == config.iterations - 1:
            report = tuner.evaluate_heldout(param.to_gains(z))
            held = report["mean_cost"]
            if held < best["cost"]:
                best = {"cost": held, "z": np.asarray(z), "report": report, "iteration": it}
                files.write_best(param.to_gains(z))
        history.append(_history_row(it, tuner, float(loss), held, best, config.eps_at(it), start))
        files.write_history(history)
        files.save_checkpoint(
            {"method": "adam", "z": z, "opt_state": opt_state, "iteration": it, "history": history, "best": best,
             "rollouts": tuner.rollouts, "wall_time_s": time.perf_counter() - start}
        )  # fmt: skip
        _progress(log, it, config.iterations, tuner.rollouts, float(loss), held, best["cost"])
    return {"best_gains": param.to_gains(jnp.asarray(best["z"])), "best": best, "history": history, "rollouts": tuner.rollouts}


def _history_row(it, tuner, train, held, best, eps, start):
    return {
        "iteration": it,
        "rollouts": tuner.rollouts,
        "train_loss": train,
        "heldout_cost": held,
        "best_heldout_cost": best["cost"],
        "eps": eps,
        "wall_time_s": time.perf_counter() - start,
    }


def _run_derivative_free(tuner: Tuner, files: RunFiles, state, start, log):
    """CMA-ES (the ``cma`` package) or random search at the same rollout budget as Adam."""
    config, param = tuner.config, tuner.param
    budget = config.iterations * config.draws
    z0 = np.asarray(param.initial_z)
    rng = np.random.default_rng(config.seed)
    if state is None:
        initial = tuner.evaluate_heldout(param.to_gains(jnp.asarray(z0)))
        best = {"cost": initial["mean_cost"], "z": z0, "report": initial, "iteration": -1}
        history, generation, es = [], 0, None
        files.write_best(param.to_gains(jnp.asarray(z0)))
    else:
        best, history, generation = state["best"], list(state["history"]), int(state["iteration"]) + 1
        tuner.rollouts, es = int(state["rollouts"]), state.get("es")
        rng = state["rng"]
        start -= float(state["wall_time_s"])
    if config.method == "cmaes" and es is None:
        import cma

        es = cma.CMAEvolutionStrategy(z0, config.sigma0, {"popsize": config.popsize, "seed": config.seed + 1, "verbose": -9})
    incumbent = {"cost": math.inf, "z": z0}
    total_generations = max(1, budget // (config.draws * config.popsize))
    while tuner.rollouts + config.draws * config.popsize <= budget:
        if config.method == "cmaes":
            candidates = es.ask()
        else:
            candidates = [z0 + config.random_scale * rng.standard_normal(z0.shape) for _ in range(config.popsize)]
        costs = [tuner.train_cost(param.to_gains(jnp.asarray(c)), generation) for c in candidates]
        if config.method == "cmaes":
            es.tell(candidates, costs)
            mean_z = np.asarray(es.result.xfavorite)
        else:
            i = int(np.argmin(costs))
            if costs[i] < incumbent["cost"]:
                incumbent = {"cost": costs[i], "z": np.asarray(candidates[i])}
            mean_z = incumbent["z"]
        held = float("nan")
        if (generation + 1) % max(1, config.eval_every // config.popsize) == 0 or tuner.rollouts + config.draws * config.popsize > budget:
            report = tuner.evaluate_heldout(param.to_gains(jnp.asarray(mean_z)))
            held = report["mean_cost"]
            if held < best["cost"]:
                best = {"cost": held, "z": mean_z, "report": report, "iteration": generation}
                files.write_best(param.to_gains(jnp.asarray(mean_z)))
        history.append(_history_row(generation, tuner, float(np.min(costs)), held, best, config.eps, start))
        files.write_history(history)
        files.save_checkpoint(
            {"method": config.method, "iteration": generation, "history": history, "best": best, "rollouts": tuner.rollouts,
             "wall_time_s": time.perf_counter() - start, "es": es, "rng": rng}
        )  # fmt: skip
        _progress(log, generation, total_generations, tuner.rollouts, float(np.min(costs)), held, best["cost"])
        generation += 1
    return {"best_gains": param.to_gains(jnp.asarray(best["z"])), "best": best, "history": history, "rollouts": tuner.rollouts}


def config_dict(config: TuneConfig) -> dict:
    return asdict(config)

