"""A Monte Carlo run streamed into its folder: chunk by chunk to disk, resumable, memory bounded.

:func:`stream_controller` runs one controller's draws with
:func:`rise_jax.batch.montecarlo.montecarlo_chunks`. After each chunk it stores the chunk
(:class:`rise_jax.batch.chunk_store.ChunkStore`) and appends its rows to draws.csv; it
keeps only the per-draw columns that the summary and the histogram need. Chunks already
in the store are loaded instead of run, so a stopped run (SIGINT, SIGTERM, SIGKILL, a
crash) continues where it stopped. :func:`rebuild_csv` then writes draws.csv from the
store in draw order, so the file a resumed run leaves equals an uninterrupted run's.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from rise_jax.batch.chunk_store import ChunkStore
from rise_jax.batch.montecarlo import ChunkProgress, chunk_size, chunk_starts, montecarlo_chunks
from rise_jax.files.output_files import atomic_text
from rise_jax.loop import metrics as schema
from rise_jax.loop.rollout import OK
from rise_jax.reports.montecarlo_report import csv_text, draws_table

STATUS, FAILURE_STEP = "__status__", "__failure_step__"
_LINE_END = "\r\n"  # csv.writer's line terminator


class ControllerRun(NamedTuple):
    """One controller's draws as a streamed run keeps them: (N,) columns, no plants, no trajectories."""

    controller: str
    indices: np.ndarray  # (N,) draw indices, ascending
    status: np.ndarray  # (N,) status codes
    failure_step: np.ndarray  # (N,)
    values: dict  # metric name -> (N,) (rise_jax.loop.metrics.per_draw)
    draws_run: int  # draws this process ran
    draws_loaded: int  # draws loaded from the store (a resumed run)
    compile_time_s: float
    run_time_s: float  # the chunks run here, compile excluded
    wall_time_s: float
    n_devices: int
    chunk: int

    @property
    def draws_per_second(self) -> float | None:
        """Throughput of the chunks this process ran (None when it ran none)."""
        return self.draws_run / self.run_time_s if self.draws_run and self.run_time_s > 0 else None

    @property
    def ok(self) -> np.ndarray:
        return self.status == OK

    def timing(self) -> dict:
        """summary.json's timing fields."""
        return {
            "wall_time_s": self.wall_time_s,
            "compile_time_s": self.compile_time_s,
            "run_time_s": self.run_time_s,
            "draws_per_second": self.draws_per_second,
            "draws_run": self.draws_run,
            "draws_resumed": self.draws_loaded,
            "devices": self.n_devices,
            "chunk": self.chunk,
        }


def stream_controller(
    store: ChunkStore,
    csv_path: Path | None,
    model,
    controller: str,
    nominal,
    gains: dict,
    scenario,
    spec,
    key,
    n_draws: int,
    settings,
    chunk: int,
    mesh,
    first_draw: int = 0,
    disturbance: bool = False,
    on_chunk: Callable[[ChunkProgress], None] | None = None,
) -> ControllerRun:
    """Run (or load from ``store``) every chunk of ``controller``; rows appended to ``csv_path``.

    Arguments as in :func:`rise_jax.batch.montecarlo.run_montecarlo`; ``disturbance``
    adds the true disturbance's columns to draws.csv. ``csv_path`` None (or a store that
    is not the writer) appends nothing.
    """
    start_time = time.perf_counter()
    size = chunk_size(chunk, n_draws, mesh.devices.size)
    starts = chunk_starts(first_draw, n_draws, size)
    parts: dict[int, tuple] = {}
    for start in sorted(set(store.done(controller)) & set(starts)):
        indices, columns, _ = store.load(controller, start)
        expected = np.arange(start, min(start + size, first_draw + n_draws))
        if np.array_equal(indices, expected):  # else a chunk of another chunking: run it again
            parts[start] = (indices, columns)
    loaded = sum(len(parts[s][0]) for s in parts)
    done, ok = loaded, sum(int(np.sum(parts[s][1][STATUS] == OK)) for s in parts)
    compile_s, ran = 0.0, 0
    for part in montecarlo_chunks(
        model, controller, nominal, gains, scenario, spec, key, n_draws, settings, chunk=chunk, mesh=mesh,
        first_draw=first_draw, skip=frozenset(parts),
    ):  # fmt: skip
        columns = dict(schema.per_draw(part.metrics, settings))
        columns[STATUS] = np.asarray(part.metrics.status)
        columns[FAILURE_STEP] = np.asarray(part.metrics.failure_step)
        header, rows = draws_table(part, model, settings, disturbance=disturbance, pattern=scenario.disturbance)
        text = csv_text(rows, header)
        if csv_path is not None and store.writer:
            _append(csv_path, text)  # first: a stop before the save reruns the chunk and rebuilds the file
        store.save(controller, part.start, part.indices, columns, text)
        parts[part.start] = (part.indices, columns)
        compile_s += part.compile_s
        ran += len(part.indices)
        done += len(part.indices)
        ok += int(np.sum(columns[STATUS] == OK))
        if on_chunk is not None:
            elapsed = time.perf_counter() - start_time
            on_chunk(ChunkProgress(starts.index(part.start) + 1, len(starts), done, n_draws, ok, elapsed, compile_s))
    order = sorted(parts)
    merged = {name: np.concatenate([parts[s][1][name] for s in order]) for name in parts[order[0]][1]}
    wall = time.perf_counter() - start_time
    return ControllerRun(
        controller=controller,
        indices=np.concatenate([parts[s][0] for s in order]),
        status=merged.pop(STATUS),
        failure_step=merged.pop(FAILURE_STEP),
        values=merged,
        draws_run=ran,
        draws_loaded=loaded,
        compile_time_s=compile_s,
        run_time_s=wall - compile_s if ran else 0.0,
        wall_time_s=wall,
        n_devices=int(mesh.devices.size),
        chunk=size,
    )


def _append(path: Path, text: str) -> None:
    """Append a chunk's rows (its header line only when the file is new or empty)."""
    has_header = path.exists() and path.stat().st_size > 0
    with open(path, "a", encoding="utf-8", newline="") as f:
        f.write(text.split(_LINE_END, 1)[1] if has_header else text)


def run_chunks(run: ControllerRun) -> list[int]:
    """The first draw index of every chunk of a finished run."""
    return chunk_starts(int(run.indices[0]), len(run.indices), run.chunk)


def rebuild_csv(path: Path, store: ChunkStore, chunks: dict) -> None:
    """draws.csv from stored chunks, atomically: ``chunks`` maps each controller (in file
    order) to its chunks' first draw indices (in draw order).

    Written chunk by chunk, so it needs no more memory than one chunk's rows. With no
    chunk at all, any draws.csv is removed (a resumed run appends to a clean file).
    """
    if not store.writer:
        return
    if not any(chunks.values()):
        path.unlink(missing_ok=True)
        return
    with atomic_text(path) as f:
        first = True
        for controller, starts in chunks.items():
            for start in starts:
                text = store.load(controller, start)[2]
                f.write(text if first else text.split(_LINE_END, 1)[1])
                first = False
