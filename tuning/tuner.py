"""The tuning problem, its configuration, and the Tuner: compiled batch loss and held-out
evaluation of one problem, with its training and held-out draw streams.

Each program is compiled once per run: the training loss takes the smooth sign's width as
a traced argument (annealing does not recompile), and z and gains are placed on one
replicated sharding before every call, so the iterates the optimiser produces (which come
back replicated over the draw mesh) present the same signature as the initial point.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import jax
import numpy as np
from jax.sharding import SingleDeviceSharding

from rise_jax.analysis.control_rate import coordinate_names, make_rate_factors
from rise_jax.batch.devices import host_core_count
from rise_jax.batch.engine import Placement, shard_draws
from rise_jax.batch.statistics import clopper_pearson
from rise_jax.batch.uncertainty import UncertaintySpec, make_batch_sampler
from rise_jax.loop import metrics as schema
from rise_jax.loop.rollout import OK, STATUS_NAMES, SimSettings
from rise_jax.scenarios.references import Scenario
from rise_jax.scenarios.scenario_family import ScenarioFamily, sample_family
from tuning.loss import (
    LossConfig,
    aggregate,
    make_batch_evaluation,
    make_batch_loss,
    make_batch_rate,
    make_batch_stability,
    stability_penalty,
)
from tuning.parametrize import GainParametrization

HELD_OUT_STREAM = 1_000_003  # fold_in offset: held-out draws never overlap training draws
# A stream for the run's own selection (best gains, Adam's returns) when the held-out
# stream is kept for scoring only (TuneConfig.selection_stream; experiments/fair_tuning.py).
SELECTION_STREAM = 3_000_003
METHODS = ("adam", "cmaes", "tpe", "random")
LR_SCHEDULES = ("constant", "cosine")


@dataclass(frozen=True)
class TuneConfig:
    method: str = "adam"  # adam | cmaes | tpe (optuna) | random
    iterations: int = 200  # Adam steps; for cmaes/random the budget is iterations * draws rollouts
    draws: int = 64  # training draws per loss evaluation
    heldout_draws: int = 64
    eval_every: int = 10
    lr: float = 0.05  # Adam step in log-gain units (0.05 ~ 5 % per step)
    lr_schedule: str = "constant"  # constant | cosine
    clip_norm: float = 1.0  # global-norm gradient clipping
    # Adam: when a held-out evaluation costs more than this x the best so far, continue from
    # the best gains with a fresh optimiser state and half the step (0: never).
    revert_factor: float = 1.5
    fresh_draws: bool = True  # new training draws every iteration (else one fixed set)
    eps: float = 0.05  # smooth-sign width of the training loss at the start (the only width training uses)
    eps_final: float | None = None  # anneal geometrically to this width (None: constant)
    seed: int = 0
    popsize: int = 8  # CMA-ES / random-search population
    sigma0: float = 0.3  # CMA-ES initial step (log-gain units)
    random_scale: float = 1.0  # random search: z = z0 + random_scale * N(0, 1)
    # The stream of the draws the run's held-out evaluations use (best gains, Adam's returns to
    # the best): None is HELD_OUT_STREAM; another (e.g. SELECTION_STREAM) leaves that one to score.
    selection_stream: int | None = None
    count_evaluations: bool = False  # the run's held-out evaluations count in ``Tuner.rollouts``
    cma_restarts: int = 0  # CMA-ES: at most this many IPOP restarts when it stalls (tuning/optimize.py)

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; choose adam, cmaes, tpe or random")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"unknown lr_schedule {self.lr_schedule!r}; choose constant or cosine")
        for name in ("iterations", "draws", "heldout_draws", "eval_every", "popsize"):
            value = getattr(self, name)
            if not _is_int(value) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if not _is_int(self.seed) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        for name in ("fresh_draws", "count_evaluations"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if not _is_int(self.cma_restarts) or self.cma_restarts < 0:
            raise ValueError(f"cma_restarts must be an integer >= 0, got {self.cma_restarts!r}")
        selection = self.selection_stream
        if selection is not None and (not _is_int(selection) or selection <= HELD_OUT_STREAM):
            raise ValueError(f"selection_stream must be None or an integer > {HELD_OUT_STREAM}, got {selection!r}")
        for name in ("lr", "eps", "sigma0", "random_scale", "clip_norm") + (("eps_final",) if self.eps_final is not None else ()):
            value = getattr(self, name)
            if not _is_real(value) or not 0 < value < math.inf:
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not _is_real(self.revert_factor) or not (self.revert_factor == 0 or 1 < self.revert_factor < math.inf):
            raise ValueError(f"revert_factor must be 0 (off) or a finite number > 1, got {self.revert_factor!r}")
        if self.method == "cmaes" and self.popsize < 2:
            raise ValueError(f"CMA-ES needs popsize >= 2, got {self.popsize}")
        if self.method != "adam" and self.iterations < self.popsize:
            raise ValueError(
                f"{self.method}: a generation costs popsize x draws rollouts of the iterations x draws budget, "
                f"so iterations ({self.iterations}) must be >= popsize ({self.popsize})"
            )

    def eps_at(self, iteration: int) -> float:
        if self.eps_final is None or self.iterations <= 1:
            return self.eps
        frac = min(iteration / (self.iterations - 1), 1.0)
        return float(self.eps * (self.eps_final / self.eps) ** frac)


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _is_real(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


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
    scenario_name: str = ""  # what the scenario was loaded from ("2", a file path): part of a checkpoint's fingerprint
    # A scenario family: every training and held-out draw samples its own reference and
    # disturbance from it (held-out draws from a stream training never uses); the named
    # ``scenario`` is then evaluated as well (``Tuner.evaluate_scenario``).
    family: ScenarioFamily | None = None


class _LossAtWidth(NamedTuple):
    """The compiled batch loss with one iteration's smooth-sign width bound (:meth:`Tuner.train_fn`)."""

    fn: object
    eps: np.ndarray

    def __call__(self, *args):
        return self.fn(*args, self.eps)

    def lower(self, *args):
        return self.fn.lower(*args, self.eps)


class Tuner:
    """Holds the compiled loss/evaluation functions and the draw streams of one problem.

    The compiled functions depend only on the problem and the parametrisation, never on
    the TuneConfig (the smooth sign's width is an argument), so :meth:`with_config` hands
    them to a tuner with other iterations, method, lr, eps, ...
    """

    def __init__(self, problem: Problem, config: TuneConfig, param: GainParametrization):
        self.problem, self.config, self.param = problem, config, param
        p = problem
        self.sampler = make_batch_sampler(p.nominal, p.scenario.disturbance, p.uncertainty)
        family = p.family is not None
        self.loss_fn = make_batch_loss(p.model, p.controller, param, self.train_settings(), p.loss, family)
        eval_settings = p.settings.replace(record=False, control=replace(p.settings.control, sign="exact"))
        self.rate_fn = make_batch_rate(p.model, p.controller, param, self.train_settings(), family)
        self.stability_fn = None
        if p.loss.stability_weight > 0:
            every = p.loss.stability_every
            self.stability_fn = make_batch_stability(p.model, p.controller, param, self.train_settings(), every, family)
            # The derivative-free methods score candidates with the exact sign, so their
            # stability term is the exact sign's too.
            self.stability_exact_fn = make_batch_stability(p.model, p.controller, param, eval_settings, every, family)
        self.evaluate_fn = make_batch_evaluation(p.model, p.controller, eval_settings, p.loss, family)
        self.scenario_fn = make_batch_evaluation(p.model, p.controller, eval_settings, p.loss) if family else None
        rate_axes = (0, None, None, Scenario(reference=0 if family else None, disturbance=0))
        self.heldout_rate_fn = jax.jit(jax.vmap(make_rate_factors(p.model, p.controller, eval_settings), in_axes=rate_axes))
        self.placement = Placement()  # the one batch engine's placement (rise_jax.batch.engine), as Monte Carlo's
        # This process's first device: the sampled-loop program runs whole on it, in every
        # process of a multi-process run alike (its inputs are this process's copies).
        self._single = SingleDeviceSharding(jax.local_devices()[0])
        self._called: set = set()  # (program, batch size) run so far; shared by with_config, like the functions
        self._compiled: list = []  # what compile_first compiled (jit holds it too)
        self._set_streams()
        self.rollouts = 0

    def _set_streams(self):
        stream = HELD_OUT_STREAM if self.config.selection_stream is None else self.config.selection_stream
        self.heldout = self._draws(stream, self.config.heldout_draws)

    def with_config(self, **changes) -> "Tuner":
        """A tuner for ``replace(config, **changes)`` sharing this one's compiled functions.

        Changing ``seed``, ``heldout_draws`` or ``selection_stream`` re-draws the held-out set
        (jit recompiles only for a new batch size). The rollout counter starts at 0.
        """
        other = object.__new__(Tuner)
        other.__dict__.update(self.__dict__)
        other.config = replace(self.config, **changes)
        streams = ("seed", "heldout_draws", "selection_stream")
        if any(getattr(other.config, name) != getattr(self.config, name) for name in streams):
            other._set_streams()
        other.rollouts = 0
        return other

    def train_settings(self) -> SimSettings:
        """The problem's settings with the smooth sign; its width is the loss's ``eps`` argument
        (``TuneConfig.eps`` / ``eps_at``), so ``control.sign_eps`` is never used in training."""
        s = self.problem.settings
        # checkpoint_every / remat_step are the problem's (tune CLI: 500-step chunks, no
        # per-step remat: the fastest gradient at a few tens of MiB, experiments/bench.py (d)).
        return s.replace(record=False, control=replace(s.control, sign="smooth"))

    def place(self, tree):
        """``tree`` (z or gains) replicated over the draw mesh: one signature for every iterate."""
        return self.placement.replicate(tree)

    def first_call(self, program: str, count: int) -> bool:
        """True the first time ``program`` runs on ``count`` draws (it compiles then)."""
        key = (program, count)
        if key in self._called:
            return False
        self._called.add(key)
        return True

    def eps_value(self, iteration: int) -> np.ndarray:
        """The smooth sign's width at ``iteration``, as a scalar of z's dtype (a traced argument)."""
        return np.asarray(self.config.eps_at(iteration), dtype=np.asarray(self.param.initial_z).dtype)

    def _draws(self, stream: int, count: int, split: bool = True):
        """(Draws, keys, scenario): the scenario is the problem's, or the family's draws;
        split over the draw mesh, or (``split=False``) as drawn, on this process's device."""
        p = self.problem
        dtype = np.asarray(p.nominal.base_mass).dtype
        *drawn, rejected = _draw_set(self.sampler, self.config.seed, stream, count, p.scenario, p.family, dtype,
                                     p.model, p.nominal, split=split)  # fmt: skip
        if p.family is not None and p.family.end_effector is not None:
            self.__dict__.setdefault("rejections", {})[stream] = rejected
        return tuple(drawn)

    def training_draws(self, iteration: int, split: bool = True):
        """iteration's training (Draws, keys, scenario), drawn once: the control-rate
        restoration and the loss of the same iteration ask for them several times.
        ``split=False``: the same draws whole, on this process's device."""
        key = (self.config.seed, _training_stream(self.config, iteration), self.config.draws)
        cached = self.__dict__.get("_last_training_draws")
        if cached is None or cached[0] != key:
            whole = self._draws(key[1], key[2], split=False)
            cached = (key, whole, _split_draws(whole, self.problem.family is not None))
            self._last_training_draws = cached
        return cached[2] if split else cached[1]

    def train_fn(self, iteration: int = 0) -> _LossAtWidth:
        """``fn(z, nominal, draw_params, scenario, disturbances, keys)``: the batch loss at iteration's width."""
        return _LossAtWidth(self.loss_fn, self.eps_value(iteration))

    def loss_and_grad(self, z, iteration: int):
        """(loss, grad, BatchInfo) on iteration's training draws at iteration's width (counted in the budget);
        with the sampled-loop term on, its mean over the draws is added to both."""
        self.rollouts += self.config.draws
        loss, grad, info = self.loss_fn(*self._loss_inputs(z, iteration))
        if self.stability_fn is not None:
            penalty, penalty_grad = stability_penalty(*self.stability(z, iteration), self.problem.loss)
            loss = loss + np.mean(penalty)
            grad = grad + self.place(np.mean(penalty_grad, axis=0).astype(np.asarray(grad).dtype))
        return loss, grad, info

    def stability(self, z, iteration: int, exact: bool = False):
        """(growth rate (B,), d growth rate / dz (B, P)), numpy, of the sampled loop on
        iteration's training draws (no rollout, not counted in the budget)."""
        return self.stability_windows(z, iteration, exact)[:2]

    def stability_windows(self, z, iteration: int, exact: bool = False):
        """:meth:`stability`, and each window's growth rate (B, T) beside it (nan past a failure)."""
        fn = self.stability_exact_fn if exact else self.stability_fn
        return tuple(np.asarray(x) for x in fn(*self._stability_inputs(z, iteration, exact)))

    def _stability_inputs(self, z, iteration: int, exact: bool = False) -> tuple:
        draws, keys, scenario = self.training_draws(iteration, split=False)
        scenario = scenario._replace(disturbance=draws.disturbance)
        eps = None if exact else self.eps_value(iteration)
        # On one device: the eigenvalue program is small per draw, and XLA's partitioner
        # compiles it far more slowly split over the draw mesh than whole. z comes back
        # replicated from the optimiser, so every process holds all of it.
        inputs = jax.device_put((np.asarray(z), self.problem.nominal, draws.params, scenario, keys), self._single)
        return (*inputs, eps)

    def batch_loss(self, z, draw_params, disturbances, keys, iteration: int = 0, scenario=None):
        """The compiled loss on given draws (not counted in the budget), z placed as in the run."""
        p = self.problem
        scenario = p.scenario if scenario is None else scenario
        return self.loss_fn(self.place(z), p.nominal, draw_params, scenario, disturbances, keys, self.eps_value(iteration))

    def _loss_inputs(self, z, iteration: int) -> tuple:
        draws, keys, scenario = self.training_draws(iteration)
        return (self.place(z), self.problem.nominal, draws.params, scenario, draws.disturbance, keys,
                self.eps_value(iteration))  # fmt: skip

    def control_rate(self, z, iteration: int):
        """(factors (B, 6 + n), d factors / dz (B, 6 + n, P)): the control-rate factors of
        iteration's training draws at iteration's width (no rollout, not counted in the budget)."""
        return self.placement.gather(self.rate_fn(*self._rate_inputs(z, iteration)))

    def _rate_inputs(self, z, iteration: int) -> tuple:
        draws, _, scenario = self.training_draws(iteration)
        scenario = scenario._replace(disturbance=draws.disturbance)
        return self.place(z), self.problem.nominal, draws.params, scenario, self.eps_value(iteration)

    def train_cost(self, gains, iteration: int) -> float:
        """Mean training cost (exact sign) of gains on iteration's draws (derivative-free methods)."""
        self.rollouts += self.config.draws
        p = self.problem
        costs, _ = self.placement.gather(self.evaluate_fn(*self._cost_inputs(gains, iteration)))
        cost = float(aggregate(costs, p.loss)[0])
        if self.stability_fn is not None:
            cost += float(np.mean(stability_penalty(*self.stability(self.param.to_z(gains), iteration, exact=True), p.loss)[0]))
        return cost

    def evaluate_heldout(self, gains) -> dict:
        """Held-out report with the exact sign: the problem's scenario, or with a family,
        held-out trajectories of the family. The draws are ``config.selection_stream``'s
        when it is set; counted in the tuning budget only with ``config.count_evaluations``."""
        p = self.problem
        if self.config.count_evaluations:
            self.rollouts += self.config.heldout_draws
        evaluation, rate = self._heldout_inputs(gains)
        costs, m = self.placement.gather(self.evaluate_fn(*evaluation))
        report = heldout_report(costs, m, p.settings)
        factors = self.placement.gather(self.heldout_rate_fn(*rate))
        worst = factors.max(axis=0)
        report["max_control_rate_factor"] = float(worst.max())
        report["max_control_rate_factor_at"] = coordinate_names(p.model.n_joints)[int(np.argmax(worst))]
        return report

    def _heldout_inputs(self, gains) -> tuple[tuple, tuple]:
        """The inputs of the held-out evaluation's two programs: the rollouts, the control-rate factors."""
        draws, keys, scenario = self.heldout
        p, placed = self.problem, self.place(gains)
        return ((placed, p.nominal, draws.params, scenario, draws.disturbance, keys),
                (draws.params, p.nominal, placed, scenario._replace(disturbance=draws.disturbance)))  # fmt: skip

    def _cost_inputs(self, gains, iteration: int) -> tuple:
        draws, keys, scenario = self.training_draws(iteration)
        return self.place(gains), self.problem.nominal, draws.params, scenario, draws.disturbance, keys

    def first_programs(self, iteration: int = 0) -> list[tuple[str, int, list]]:
        """[(label, draws, [(program, inputs), ...]), ...]: the compiled programs a run of the
        configured method calls first, in the order it calls them, each with the inputs its
        call at ``iteration`` has (the iterates as :mod:`tuning.optimize` makes them: Adam's
        placed z, the derivative-free methods' float64 vectors), so that compiling these
        (:meth:`compile_first`) compiles exactly what the run calls: same shapes, dtypes and
        shardings. The labels are the run log's (``compiling the <label> (<draws> draws)...``).
        """
        z = self.place(self.param.initial_z)
        adam = self.config.method == "adam"
        point = z if adam else np.asarray(self.param.initial_z, dtype=np.float64)
        gains = self.param.to_gains(jax.numpy.asarray(point))
        evaluation, rate = self._heldout_inputs(gains)
        listed = [("held-out evaluation", self.config.heldout_draws, [(self.evaluate_fn, evaluation),
                                                                      (self.heldout_rate_fn, rate)])]  # fmt: skip
        draws, stability = self.config.draws, self.stability_fn is not None
        if self.problem.loss.rate_weight:
            listed.append(("control-rate check", draws, [(self.rate_fn, self._rate_inputs(z, iteration))]))
        if stability:
            listed.append(("sampled-loop stability check", draws, [(self.stability_fn, self._stability_inputs(z, iteration))]))
        if adam:
            listed.append(("training loss", draws, [(self.loss_fn, self._loss_inputs(z, iteration))]))
        else:
            step = [(self.evaluate_fn, self._cost_inputs(gains, iteration))]
            if stability:
                step.append((self.stability_exact_fn, self._stability_inputs(point, iteration, exact=True)))
            listed.append(("training cost", draws, step))
        return listed

    def compile_first(self, iteration: int = 0, log=print) -> int:
        """Compile the programs of :meth:`first_programs` that have not run yet, side by side;
        returns how many it compiled.

        Tracing and lowering hold the GIL, so they run here one after another, the gradient
        program (the longest compile) first; each lowered program is compiled at once in a
        pool of one thread per core, and XLA's compilation releases the GIL, so the compiles
        run on the cores side by side and overlap the lowering of the programs after them
        (they gain nothing where other processes keep every core busy: docs/performance.md).
        jit keeps what ``lower(...).compile()`` makes, so the run's calls with the same
        inputs compile nothing, and the programs go to the persistent compilation cache as
        a first call's would.
        """
        todo = [entry for entry in reversed(self.first_programs(iteration)) if self.first_call(*entry[:2])]
        calls = [call for *_, entry_calls in todo for call in entry_calls]
        if not calls:
            return 0
        pool = ThreadPoolExecutor(min(len(calls), host_core_count()), thread_name_prefix="rise-jax-compile")
        futures, seen = [], set()
        try:
            for label, count, entry_calls in todo:
                log(f"compiling the {label} ({count} draws)...")
                for fn, inputs in entry_calls:
                    signature = _signature(fn, inputs)
                    if signature not in seen:  # e.g. the evaluation on equal training and held-out batches
                        seen.add(signature)
                        futures.append(pool.submit(fn.lower(*inputs).compile))
            self._compiled.extend(f.result() for f in futures)  # a compile's error is raised here
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown()
        return len(futures)

    def validation_status(self, gains, stream: int) -> np.ndarray:
        """Status codes (heldout_draws,) of ``gains`` on one chunk of validation draws (a
        stream nothing else uses; exact sign; not counted in the tuning budget)."""
        draws, keys, scenario = self._draws(stream, self.config.heldout_draws)
        p = self.problem
        _, m = self.evaluate_fn(self.place(gains), p.nominal, draws.params, scenario, draws.disturbance, keys)
        return self.placement.gather(m.status)

    @staticmethod
    def status_counts(status) -> dict:
        return {name: int(np.sum(np.asarray(status) == code)) for code, name in enumerate(STATUS_NAMES)}

    def evaluate_scenario(self, gains) -> dict | None:
        """With a family: the held-out plant draws on the problem's named scenario; else None."""
        if self.scenario_fn is None:
            return None
        p = self.problem
        draws, keys = _draw_set(self.sampler, self.config.seed, HELD_OUT_STREAM, self.config.heldout_draws)[:2]
        costs, m = self.placement.gather(
            self.scenario_fn(self.place(gains), p.nominal, draws.params, p.scenario, draws.disturbance, keys))
        return heldout_report(costs, m, p.settings)


def _signature(fn, inputs) -> tuple:
    """What jit keys a compiled program on: the function and every input's shape, dtype,
    weak type and sharding (None for a numpy input, which jit places itself)."""
    leaves, tree = jax.tree.flatten(inputs)
    return (id(fn), tree) + tuple(
        (np.shape(x), str(getattr(x, "dtype", type(x))), bool(getattr(getattr(x, "aval", None), "weak_type", False)),
         getattr(x, "sharding", None)) for x in leaves)  # fmt: skip


def _draw_set(sampler, seed: int, stream: int, count: int, scenario=None, family=None, dtype=np.float64,
              model=None, nominal=None, split: bool = True):  # fmt: skip
    """(Draws, noise keys, scenario, rejections) of one stream: draw i depends only on (seed, stream, i).

    With a family, draw i's reference and disturbance are the family's draw i of the
    stream (the plant's disturbance draw is replaced by it); else the scenario is shared.
    A family with ``[end_effector]`` solves every draw's joints on ``model`` / ``nominal``
    and counts the tool paths it rejected (:class:`~rise_jax.scenarios.tool_family.Rejections`).
    ``split``: the draws (and the family's scenarios) split over the draw mesh; else as drawn.
    """
    key = jax.random.fold_in(jax.random.key(seed), stream)
    draws = sampler(key, np.arange(count))
    keys = jax.random.split(jax.random.fold_in(key, 7), count)
    rejected = None
    if family is not None:
        scenario, rejected = sample_family(family, jax.random.fold_in(key, 11), np.arange(count), model, nominal, dtype)
        draws = draws._replace(disturbance=scenario.disturbance)
    drawn = (draws, keys, scenario)
    return (_split_draws(drawn, family is not None) if split else drawn) + (rejected,)


def _split_draws(drawn: tuple, per_draw_scenario: bool) -> tuple:
    """(Draws, keys, scenario) split over the devices (one per CPU core, rise_jax.batch.devices),
    the scenario too when it has a draw axis: the jitted batch programs then run their
    shards side by side; the mean over draws is the same either way."""
    if per_draw_scenario:
        return tuple(shard_draws(drawn))
    return tuple(shard_draws(drawn[:2])) + drawn[2:]


def _training_stream(config: TuneConfig, iteration: int) -> int:
    return iteration + 1 if config.fresh_draws else 0


def training_draw_set(problem: Problem, config: TuneConfig, iteration: int = 0):
    """The training (Draws, keys) a Tuner of ``problem`` / ``config`` uses at ``iteration``
    (available before a Tuner exists: ``--enforce-lemma2`` needs them for the bounds), whole,
    on this process's device."""
    sampler = make_batch_sampler(problem.nominal, problem.scenario.disturbance, problem.uncertainty)
    return _draw_set(sampler, config.seed, _training_stream(config, iteration), config.draws, split=False)[:2]


def heldout_report(costs: np.ndarray, metrics, settings: SimSettings, confidence: float = 0.95) -> dict:
    """report.json block of one gain set on the held-out draws (exact sign).

    Error statistics use the schema's names (rise_jax.loop.metrics): ``median_<metric>`` and
    ``p95_<metric>`` over the successful draws, for the controllable (estimated-CoM)
    error, the true-CoM error and the offset floor. With no successful draw they are
    None ("n/a"), never statistics of failed rollouts.
    """
    status = np.asarray(metrics.status)
    ok = status == OK
    values = schema.per_draw(metrics, settings)
    duration = settings.n_steps * settings.control_period
    effort = np.asarray(metrics.integrated_squared_effort)
    low, high = clopper_pearson(int(ok.sum()), int(ok.size), confidence)

    def stat(fn, x):
        x = np.asarray(x)[ok]
        x = x[np.isfinite(x)] if x.ndim == 1 else x
        return fn(x).tolist() if len(x) else None

    report = {
        "mean_cost": float(np.mean(costs)),
        "p95_cost": float(np.percentile(costs, 95)),
        "success_rate": float(ok.mean()),
        "success_ci": [low, high],
        "status_counts": {name: int(np.sum(status == code)) for code, name in enumerate(STATUS_NAMES)},
        "mean_completed_fraction": float(np.mean(np.asarray(metrics.completed_fraction))),
    }
    for name in (schema.HEADLINE, schema.TRUE_ERROR, schema.FLOOR, "final_rms_attitude_error_norm_rad",
                 "final_rms_joint_error_norm_rad", "final_rms_ee_error_norm_m", "rms_ee_error_norm_m"):  # fmt: skip
        report[f"median_{name}"] = stat(np.median, values[name])
        report[f"p95_{name}"] = stat(lambda x: np.percentile(x, 95), values[name])
    report["median_final_rms_com_estimate_error_m"] = stat(lambda x: np.median(x, axis=0), metrics.final_rms_com_estimate_error)
    report["median_final_rms_position_error_m"] = stat(lambda x: np.median(x, axis=0), metrics.final_rms_position_error)
    report["peak_abs_input"] = stat(lambda x: np.max(x, axis=0), metrics.peak_abs_input)
    report["rms_input_deviation_from_hover"] = stat(lambda x: np.sqrt(np.mean(x, axis=0) / duration), effort)
    report["saturation_time_s_mean"] = stat(lambda x: np.mean(x, axis=0), metrics.saturation_time)
    report["draws"] = int(ok.size)
    return report
