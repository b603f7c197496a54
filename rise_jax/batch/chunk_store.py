"""The chunks of a Monte Carlo run on disk: what a stopped run resumes from.

A run writes each finished chunk of each controller to ``chunks/<controller>/<start>.npz``
(atomically and fsynced: a file there is complete), holding the chunk's per-draw columns
(status, failure step and every scalar metric) and its draws.csv rows. The run keeps
only those columns in memory (about 360 bytes a draw), never the draws' plants or
per-axis metrics, so its memory stays small whatever the draw count.

``chunks/manifest.json`` records what the chunks belong to (the run's fingerprint:
model, gains, scenario, uncertainty, seed, draws, chunk size, settings). A resumed run
must have the same fingerprint; it then skips the chunks already on disk, and as every
draw depends on (seed, index) only, its results equal an uninterrupted run's.
"""

from __future__ import annotations

import hashlib
import json
import re
import zipfile
from pathlib import Path

import numpy as np

from rise_jax.files.output_files import CHUNKS_MANIFEST, write_json, write_npz

FOLDER, MANIFEST = CHUNKS_MANIFEST.split("/")
_CHUNK_FILE = re.compile(r"^(\d{10})\.npz$")
_CSV_KEY, _INDICES_KEY = "__csv__", "__indices__"


class StoreMismatch(ValueError):
    """The chunks on disk belong to another run (one line naming what differs)."""


class DamagedChunk(StoreMismatch):
    """A chunk file that cannot be read (one line naming it and what to do)."""


def digest(*trees) -> str:
    """sha256 of the float64 values of any nested dicts/tuples of arrays (order kept)."""
    h = hashlib.sha256()

    def feed(x):
        if isinstance(x, dict):
            for k in sorted(x):
                h.update(str(k).encode())
                feed(x[k])
        elif isinstance(x, (tuple, list)):
            for v in x:
                feed(v)
        else:
            a = np.asarray(x)
            h.update(str(a.shape).encode())
            h.update(np.ascontiguousarray(a, np.float64 if a.dtype.kind in "fiub" else None).tobytes())

    for tree in trees:
        feed(tree)
    return h.hexdigest()


class ChunkStore:
    """``chunks/`` of one Monte Carlo run (module docstring).

    ``writer=False`` (every process of a multi-process run but the first) reads the
    folder but never writes to it.
    """

    def __init__(self, folder, fingerprint: dict, writer: bool = True, resumed: bool = True):
        self.folder = Path(folder)
        # A new run has no chunks of its own at the start; the files on disk then are the
        # previous run's, which the writer removes (other processes may still see them).
        self.resumed = resumed
        self.fingerprint = json.loads(json.dumps(_jsonable(fingerprint), sort_keys=True, allow_nan=False))
        self.writer = writer

    @classmethod
    def open(cls, folder, fingerprint: dict, resume: bool, writer: bool = True) -> ChunkStore:
        """The store of a new run (``resume`` False: chunks on disk are removed) or of a resumed one.

        Raises :class:`StoreMismatch` when resuming chunks of a run with another fingerprint.
        """
        store = cls(folder, fingerprint, writer, resumed=resume)
        manifest = store.folder / MANIFEST
        if resume and manifest.exists():
            store.check()
        elif writer:
            for path in store.folder.glob("*/*.npz"):
                path.unlink()
        if writer:
            store.folder.mkdir(parents=True, exist_ok=True)
            write_json(manifest, store.fingerprint, fsync=True)
        return store

    def check(self) -> None:
        """:class:`StoreMismatch` when the chunks on disk (if any) belong to a run of another fingerprint."""
        manifest = self.folder / MANIFEST
        if not manifest.exists():
            return
        stored = json.loads(manifest.read_text())
        if stored != self.fingerprint:
            raise StoreMismatch(
                f"--resume: the chunks in {self.folder} belong to another run ({_differences(stored, self.fingerprint)}); "
                "rerun with the same inputs, or start again with --force"
            )

    def _dir(self, controller: str) -> Path:
        return self.folder / controller

    def done(self, controller: str) -> list[int]:
        """First draw indices of the chunks of ``controller`` on disk, ascending."""
        folder = self._dir(controller)
        if not self.resumed or not folder.is_dir():
            return []
        # A file whose zip directory is missing (cut short outside this program: the writes
        # here are atomic) is not done: the run computes that chunk again.
        return sorted(int(m.group(1)) for p in folder.iterdir()
                      if (m := _CHUNK_FILE.match(p.name)) and zipfile.is_zipfile(p))  # fmt: skip

    def save(self, controller: str, start: int, indices, columns: dict, csv_text: str) -> None:
        """One finished chunk: its draw indices, per-draw columns and draws.csv rows."""
        if not self.writer:
            return
        folder = self._dir(controller)
        folder.mkdir(parents=True, exist_ok=True)
        arrays = {name: np.asarray(v) for name, v in columns.items()}
        arrays[_INDICES_KEY] = np.asarray(indices, np.int64)
        arrays[_CSV_KEY] = np.frombuffer(csv_text.encode("utf-8"), np.uint8)
        write_npz(folder / f"{start:010d}.npz", arrays, fsync=True)

    def load(self, controller: str, start: int) -> tuple[np.ndarray, dict, str]:
        """(indices, columns, csv_text) of one stored chunk; :class:`DamagedChunk` when it cannot be read."""
        path = self._dir(controller) / f"{start:010d}.npz"
        try:
            with np.load(path, allow_pickle=False) as f:
                columns = {name: f[name] for name in f.files if name not in (_CSV_KEY, _INDICES_KEY)}
                return f[_INDICES_KEY], columns, f[_CSV_KEY].tobytes().decode("utf-8")
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, UnicodeDecodeError) as exc:
            raise DamagedChunk(
                f"the chunk file {path} cannot be read ({type(exc).__name__}); delete it and run "
                "again with --resume to compute that chunk again"
            ) from None


def _jsonable(x):
    """``x`` with tuples as lists, numpy scalars as numbers and non-finite floats as text."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (tuple, list)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return str(x)
    return x


def _differences(stored: dict, now: dict) -> str:
    keys = sorted(k for k in set(stored) | set(now) if stored.get(k) != now.get(k))
    shown = [f"{k}: {_short(stored.get(k))} then, {_short(now.get(k))} now" for k in keys[:3]]
    return "; ".join(shown) + (f"; and {len(keys) - 3} more" if len(keys) > 3 else "")


def _short(value) -> str:
    text = json.dumps(value, sort_keys=True)
    return text if len(text) <= 60 else text[:57] + "..."
