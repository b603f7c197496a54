"""Monte Carlo robustness: the rollout vmapped over uncertainty draws, in chunks, sharded.

One Monte Carlo run of a controller is

    for each chunk of K draw indices i:
        draws_i   = sample(fold_in(key, i))                      (rise_jax.batch.uncertainty)
        metrics_i = vmap(rollout)(draws_i.params, nominal, gains, (reference, draws_i.disturbance))

The controller always uses the nominal parameters; only the plant (and, if asked, the
disturbance) is drawn. Every draw's key depends on its index only, so the draws -- and
therefore the results -- do not depend on the chunk size or the number of devices;
runs of several controllers with the same seed see the same plants (paired comparison).

**Sharding.** The draw axis of each chunk is split over a 1-D :class:`jax.sharding.Mesh`
(axis ``"draws"``, default: all of ``jax.devices()``) by the one batch engine
(:mod:`rise_jax.batch.engine`, which the tuner's batches use too); nominal
parameters, gains and reference are replicated. A chunk is padded up to a multiple of the
device count (the padding draws are the next indices of the stream, computed and
dropped), so one compiled program serves every chunk. With one device this is a plain
vmapped jit. Multi-host: call ``jax.distributed.initialize()`` in every process before
using this module and run the same command in each; ``jax.devices()`` is then the global
device list, inputs are built with ``jax.make_array_from_callback`` and results are
gathered with ``multihost_utils.process_allgather``, so every process returns the full
result (write files from ``jax.process_index() == 0`` only). Not tested on multiple hosts.

**Failures.** A diverging draw never raises: the rollout freezes its state at the last
good step and reports a status and the failing control step (``rise_jax.loop.rollout``);
lanes of a vmapped batch are computed independently, so one divergent draw leaves the
other draws of its chunk bit-for-bit unchanged (tested).

**The worst draws, replayed.** :func:`worst_draws` ranks a run's draws (failures first,
earliest first; then the largest final-window RMS true-CoM error) and
:func:`simulate_draw` runs one draw alone from (key, index), recording its trajectory:
the same plant, disturbance and sensor noise as in the batch, so its metrics are the
batch's (tested to 1e-9 relative).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from rise_jax.batch.devices import draw_mesh, host_core_count
from rise_jax.batch.engine import Placement, key_parts
from rise_jax.batch.uncertainty import Draw, UncertaintySpec, make_sampler
from rise_jax.loop.metrics import TRUE_ERROR, per_draw
from rise_jax.loop.realism import realism_for_key
from rise_jax.loop.rollout import OK, Metrics, RolloutResult, SimSettings, make_rollout
from rise_jax.scenarios.references import Scenario

# An optimistic throughput of one CPU core: draws x plant RK4 steps per second (float32 RISE
# on the 2-core CI machine gave about 1.05e5 per core, ``experiments/bench.py``). An estimate
# made with it is a lower bound, so a run it calls too long surely is.
CPU_STEPS_PER_CORE_S = 2e5


def estimate_seconds(n_draws: int, settings: SimSettings, n_devices: int, platform: str = "cpu") -> float | None:
    """Least wall time of ``n_draws`` rollouts on ``n_devices`` CPU devices, s; None off CPU."""
    if platform != "cpu":
        return None
    plant_steps = settings.n_steps * settings.control_every
    return n_draws * plant_steps / (CPU_STEPS_PER_CORE_S * max(1, min(n_devices, host_core_count())))


def padded_chunk(chunk: int, n_devices: int) -> int:
    """Draws per compiled chunk: ``chunk`` rounded up to a multiple of the device count."""
    if isinstance(chunk, bool) or int(chunk) != chunk or chunk < 1:
        raise ValueError(f"chunk must be a positive integer, got {chunk!r}")
    return int(math.ceil(chunk / n_devices) * n_devices)


class BatchRollout:
    """The rollout vmapped over a batch of draws, sharded over a mesh, compiled once per shape.

    ``BatchRollout(model, controller, settings, mesh)(draws, nominal, gains, reference)``
    -> :class:`Metrics` with leaves of shape (B, ...), as global ``jax.Array``s sharded
    along the batch. ``draws`` is a :class:`Draw` whose leaves carry a leading batch axis
    B (a multiple of the mesh size); ``reference`` is the scenario's reference
    (:class:`Sinusoids`, shared by every draw); numpy or jax inputs. ``settings.record``
    is forced off (metrics only). The compiled executable is kept per input shape, so
    reusing one object across calls (or :func:`run_montecarlo` runs) compiles once.
    """

    def __init__(self, model, controller: str, settings: SimSettings, mesh: Mesh | None = None):
        if settings.record:
            settings = settings.replace(record=False)
        self.controller, self.settings = controller, settings
        self.mesh = draw_mesh() if mesh is None else mesh
        rollout = make_rollout(model, controller, settings)

        def one(draw: Draw, nominal, gains, reference) -> Metrics:
            scenario = Scenario(reference, draw.disturbance)
            vehicle = realism_for_key(settings.realism, model, draw.params.base_mass.dtype, draw.noise_key)
            return rollout(draw.params, nominal, gains, scenario, key=draw.noise_key, realism_params=vehicle).metrics

        self.placement = Placement(self.mesh)
        self.split, self.replicated = self.placement.split_sharding, self.placement.replicated
        shardings = (self.split, self.replicated, self.replicated, self.replicated)
        batched = jax.vmap(one, in_axes=(0, None, None, None))
        self.jitted = jax.jit(batched, in_shardings=shardings, out_shardings=self.split)
        self._compiled = {}

    @property
    def n_devices(self) -> int:
        return int(self.mesh.devices.size)

    def _inputs(self, draws, nominal, gains, reference):
        dtype = jnp.asarray(nominal.base_mass).dtype
        return self.placement.split(draws, dtype), *self.placement.replicate((nominal, gains, reference), dtype)

    def compile(self, draws, nominal, gains, reference) -> float:
        """Compile for these input shapes (if not yet); returns the seconds it took (0 if cached)."""
        args = self._inputs(draws, nominal, gains, reference)
        key = _signature(args)
        if key in self._compiled:
            return 0.0
        start = time.perf_counter()
        self._compiled[key] = self.jitted.lower(*args).compile()
        return time.perf_counter() - start

    def __call__(self, draws, nominal, gains, reference) -> Metrics:
        args = self._inputs(draws, nominal, gains, reference)
        key = _signature(args)
        if key not in self._compiled:
            self._compiled[key] = self.jitted.lower(*args).compile()
        return self._compiled[key](*args)


def make_batch_rollout(model, controller: str, settings: SimSettings, mesh: Mesh | None = None) -> BatchRollout:
    """:class:`BatchRollout` (the vmapped, sharded rollout over draws)."""
    return BatchRollout(model, controller, settings, mesh)


def _signature(args):
    leaves, treedef = jax.tree.flatten(args)
    return treedef, tuple((x.shape, str(x.dtype)) for x in leaves)


class ChunkProgress(NamedTuple):
    """Passed to ``on_chunk`` after every chunk."""

    chunk: int  # 1-based index of the chunk just finished
    n_chunks: int
    done: int  # draws finished so far (skipped chunks included)
    total: int
    ok: int  # draws with status ok so far (in the chunks run here)
    elapsed_s: float  # since the start of the run, compile included
    compile_s: float


class ChunkResult(NamedTuple):
    """One chunk's draws and results on the host (leading axis: the chunk's draws, padding dropped)."""

    controller: str
    start: int  # the chunk's first draw index
    indices: np.ndarray  # (K,) int64 draw indices start .. start + K - 1
    draws: Draw  # the true plants, leaves (K, ...)
    metrics: Metrics  # leaves (K, ...)
    compile_s: float  # compile time spent before this chunk ran (0 after the first chunk run)


class MonteCarloResult(NamedTuple):
    """Per-draw results of one controller (numpy arrays, leading axis N = number of draws)."""

    controller: str
    indices: np.ndarray  # (N,) draw index i in the key's stream
    draws: Draw  # the true plants, leaves (N, ...)
    metrics: Metrics  # leaves (N, ...)
    compile_time_s: float  # compiling the batch rollout (0 when a compiled BatchRollout was reused)
    run_time_s: float  # sampling + rollouts + transfers, compile excluded
    wall_time_s: float  # everything
    n_devices: int
    chunk: int  # draws per compiled chunk (after padding to the device count)

    @property
    def draws_per_second(self) -> float:
        """Throughput of the compiled program: draws / run_time_s."""
        return len(self.indices) / self.run_time_s if self.run_time_s > 0 else float("nan")


MAX_DRAW_INDEX = 2**32  # draw indices are uint32 (jax.random.fold_in's data)


def check_draw_range(first_draw: int, n_draws: int) -> None:
    """ValueError unless draws ``first_draw .. first_draw + n_draws - 1`` are valid indices."""
    for name, value, low in (("n_draws", n_draws, 1), ("first_draw", first_draw, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    if first_draw + n_draws > MAX_DRAW_INDEX:
        raise ValueError(
            f"draws {first_draw} .. {first_draw + n_draws - 1} pass the last draw index {MAX_DRAW_INDEX - 1} "
            "(indices are 32-bit); use fewer draws or a smaller first draw"
        )


def chunk_starts(first_draw: int, n_draws: int, size: int) -> list[int]:
    """The first draw index of every chunk of ``size`` draws covering the run."""
    return list(range(first_draw, first_draw + n_draws, size))


def chunk_size(chunk: int, n_draws: int, n_devices: int) -> int:
    """Draws per compiled chunk of a run of ``n_draws``: ``chunk`` (at most the run) padded to the devices.

    A chunk larger than the run would only simulate padding: every draw's key depends on
    its index alone, so the results do not depend on the chunk.
    """
    return padded_chunk(min(chunk, n_draws), n_devices)


def montecarlo_chunks(
    model,
    controller: str,
    nominal,
    gains: dict,
    scenario: Scenario,
    spec: UncertaintySpec,
    key,
    n_draws: int,
    settings: SimSettings,
    chunk: int = 64,
    mesh: Mesh | None = None,
    first_draw: int = 0,
    skip=frozenset(),
    batch_rollout: BatchRollout | None = None,
) -> Iterator[ChunkResult]:
    """The engine of :func:`run_montecarlo`: yields each chunk's :class:`ChunkResult` as it finishes.

    Runs draws ``first_draw .. first_draw + n_draws - 1`` of ``key`` in chunks of
    :func:`chunk_size` draws starting at :func:`chunk_starts`; a chunk whose start is in
    ``skip`` (e.g. one already on disk) is not run. Only the current chunk is held, so a
    caller that writes each chunk away keeps memory bounded whatever ``n_draws`` is.
    Arguments as in :func:`run_montecarlo`. The compile happens before the first chunk
    that runs (and is reported in its ``compile_s``).
    """
    check_draw_range(first_draw, n_draws)
    if batch_rollout is not None:
        mesh = batch_rollout.mesh
    mesh = draw_mesh() if mesh is None else mesh
    size = chunk_size(chunk, n_draws, mesh.devices.size)
    placement = Placement(mesh)
    split, same = placement.split_sharding, placement.replicated
    dtype = jnp.asarray(nominal.base_mass).dtype
    cast = lambda tree: jax.tree.map(lambda x: np.asarray(x, dtype), tree)  # noqa: E731
    nominal, gains = cast(nominal), cast(gains)
    scenario = Scenario(*(cast(s) for s in scenario))
    key_data, impl = key_parts(key)
    sample = make_sampler(nominal, scenario.disturbance, spec)

    def sample_chunk(data, indices):
        k = data if impl is None else jax.random.wrap_key_data(data, impl=impl)
        return jax.vmap(sample, in_axes=(None, 0))(k, indices)

    sampler = jax.jit(sample_chunk, in_shardings=(same, split), out_shardings=split)
    runner = BatchRollout(model, controller, settings, mesh) if batch_rollout is None else batch_rollout
    if runner.controller != controller:
        raise ValueError(f"batch_rollout runs {runner.controller!r}, not {controller!r}")
    key_global = placement.replicate(key_data)
    end = first_draw + n_draws
    compiled = False
    for start in chunk_starts(first_draw, n_draws, size):
        if start in skip:
            continue
        # Padding draws are the next indices of the stream (computed and dropped); past the
        # last 32-bit index they wrap around, which only the dropped lanes see.
        indices = (np.arange(start, start + size, dtype=np.uint64) % MAX_DRAW_INDEX).astype(np.uint32)
        draws = sampler(key_global, placement.split(indices))
        compile_s = 0.0
        if not compiled:
            compile_s, compiled = runner.compile(draws, nominal, gains, scenario.reference), True
        metrics = runner(draws, nominal, gains, scenario.reference)
        draws_host, metrics_host = placement.gather((draws, metrics))
        keep = min(size, end - start)
        yield ChunkResult(
            controller=controller,
            start=start,
            indices=np.arange(start, start + keep, dtype=np.int64),
            draws=jax.tree.map(lambda x, k=keep: x[:k], draws_host),
            metrics=jax.tree.map(lambda x, k=keep: x[:k], metrics_host),
            compile_s=compile_s,
        )


def run_montecarlo(
    model,
    controller: str,
    nominal,
    gains: dict,
    scenario: Scenario,
    spec: UncertaintySpec,
    key,
    n_draws: int,
    settings: SimSettings,
    chunk: int = 64,
    mesh: Mesh | None = None,
    on_chunk: Callable[[ChunkProgress], None] | None = None,
    batch_rollout: BatchRollout | None = None,
    first_draw: int = 0,
) -> MonteCarloResult:
    """Draws ``first_draw .. first_draw + n_draws - 1`` of ``key`` under ``controller``, ``chunk`` at a time.

    Args:
        model, nominal: the arm and its nominal parameters (the controller's model); the
            nominal's dtype sets the simulation's (float32 or float64).
        gains: the controller's gains. scenario: reference + nominal disturbance.
        spec: the uncertainty (:class:`UncertaintySpec`). key: a ``jax.random`` key.
        n_draws: number of draws (> 0). settings: rollout settings (``record`` ignored).
        chunk: draws per compiled batch (padded to a multiple of the device count).
        mesh: mesh with axis ``"draws"`` (default: all devices).
        on_chunk: called with a :class:`ChunkProgress` after every chunk.
        batch_rollout: a :class:`BatchRollout` to reuse (same model, controller and
            settings; its mesh is used); built when None. Reusing one skips the compile.
        first_draw: index of the first draw (default 0). A draw's plant depends on
            (key, index) only, so draws 0..999 and draws 1000..1999 of one key are the
            first and second halves of the 2000-draw run.
    Returns:
        :class:`MonteCarloResult` with one row per draw; padding draws are dropped.
        For a run too large for memory, iterate :func:`montecarlo_chunks` instead.
    """
    check_draw_range(first_draw, n_draws)
    start = time.perf_counter()
    mesh = batch_rollout.mesh if batch_rollout is not None else (draw_mesh() if mesh is None else mesh)
    size = chunk_size(chunk, n_draws, mesh.devices.size)
    n_chunks = -(-n_draws // size)
    compile_s, ok, done = 0.0, 0, 0
    chunks = []
    for c, part in enumerate(montecarlo_chunks(
        model, controller, nominal, gains, scenario, spec, key, n_draws, settings, chunk=chunk, mesh=mesh,
        first_draw=first_draw, batch_rollout=batch_rollout,
    )):  # fmt: skip
        chunks.append(part)
        compile_s += part.compile_s
        ok += int(np.sum(part.metrics.status == OK))
        done += len(part.indices)
        if on_chunk is not None:
            on_chunk(ChunkProgress(c + 1, n_chunks, done, n_draws, ok, time.perf_counter() - start, compile_s))
    concat = lambda *xs: np.concatenate(xs, axis=0)  # noqa: E731
    wall = time.perf_counter() - start
    return MonteCarloResult(
        controller=controller,
        indices=np.concatenate([part.indices for part in chunks]),
        draws=jax.tree.map(concat, *(part.draws for part in chunks)),
        metrics=jax.tree.map(concat, *(part.metrics for part in chunks)),
        compile_time_s=compile_s,
        run_time_s=wall - compile_s,
        wall_time_s=wall,
        n_devices=int(mesh.devices.size),
        chunk=size,
    )


def worst_draws(metrics: Metrics, settings: SimSettings, k: int) -> np.ndarray:
    """Positions (into the run's draw axis) of the ``k`` worst draws, worst first (:func:`rank_worst`).

    ``metrics``: leaves (N, ...), host or device arrays.
    """
    error = per_draw(metrics, settings)[TRUE_ERROR]
    return rank_worst(metrics.status, metrics.failure_step, error, k)


def rank_worst(status, failure_step, true_error, k: int) -> np.ndarray:
    """Positions of the ``k`` worst of N draws, worst first, from their (N,) columns.

    Failed draws come first, the earliest failure first; then the draws that finished,
    the largest final-window RMS true-CoM error (``final_rms_position_error_norm_m``)
    first. Ties keep the draw order.
    """
    failed = np.asarray(status) != OK
    step = np.asarray(failure_step, np.float64)
    error = np.nan_to_num(np.asarray(true_error, np.float64), nan=np.inf)
    # lexsort: the last key is the primary one
    order = np.lexsort((np.where(failed, 0.0, -error), np.where(failed, step, 0.0), ~failed))
    return order[: max(0, int(k))]


def make_draw_simulator(model, controller: str, nominal, scenario: Scenario, spec: UncertaintySpec,
                        settings: SimSettings) -> Callable:  # fmt: skip
    """``simulate(gains, key, index) -> RolloutResult``: draw ``index`` of ``key`` alone, with
    its trajectory recorded (jitted once; every index reuses the compiled program).

    The draw is sampled from (key, index) as :func:`run_montecarlo` samples it, and run with
    the same plant, disturbance, sensor noise and realism draw, so its metrics are those
    of the batch. The simulation's dtype is the nominal's, as in :func:`run_montecarlo`.
    """
    settings = settings.replace(record=True)
    dtype = jnp.asarray(nominal.base_mass).dtype
    cast = lambda tree: jax.tree.map(lambda x: np.asarray(x, dtype), tree)
    nominal = cast(nominal)
    scenario = Scenario(*(cast(s) for s in scenario))
    sampler = jax.jit(make_sampler(nominal, scenario.disturbance, spec))
    rollout = make_rollout(model, controller, settings)

    @jax.jit
    def one(draw: Draw, gains) -> RolloutResult:
        vehicle = realism_for_key(settings.realism, model, dtype, draw.noise_key)
        run_scenario = Scenario(scenario.reference, draw.disturbance)
        return rollout(draw.params, nominal, gains, run_scenario, key=draw.noise_key, realism_params=vehicle)

    def simulate(gains, key, index) -> RolloutResult:
        # Sampled by its own program and brought to the host, as in run_montecarlo, so the
        # rollout starts from the very same numbers.
        draw = jax.tree.map(np.asarray, sampler(key, np.uint32(index)))
        draw = jax.tree.map(lambda x: x.astype(dtype) if np.issubdtype(x.dtype, np.floating) else x, draw)
        return one(draw, cast(gains))

    return simulate


def simulate_draw(model, controller: str, nominal, gains: dict, scenario: Scenario, spec: UncertaintySpec,
                  key, index: int, settings: SimSettings) -> RolloutResult:  # fmt: skip
    """Draw ``index`` of ``key`` alone, recorded (:func:`make_draw_simulator`, for one draw)."""
    return make_draw_simulator(model, controller, nominal, scenario, spec, settings)(gains, key, index)
