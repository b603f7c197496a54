"""Output files that are never half written, and output folders that one run owns at a time.

Every file goes to a unique temporary file in its own folder and is then moved over the
target with :func:`os.replace` (atomic on POSIX), so a reader, a crash or SIGINT sees
either the previous file or the new one, never a mix. Checkpoints are also fsynced.

:class:`OutputFolder` is the lock a run takes on its folder (an ``flock`` the kernel
drops when the process ends): a second run into the same folder is refused (naming the
holder's pid), and a folder that already holds a run is refused unless the caller allows
replacing or resuming it.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import io
import json
import os
import shutil
import tempfile
from pathlib import Path

LOCK_NAME = ".rise-jax.lock"
_UMASK = os.umask(0)
os.umask(_UMASK)  # read once: mkstemp creates 0600 files, outputs get the usual 0666 & ~umask
RUN_MARKER = "run.json"  # written by every command: what ran, so a later run can tell
# Traced programs kept beside the compiled ones (rise_jax.files.programs): <cache>/<folder>/<key><suffix>
PROGRAMS_FOLDER = "rise-jax-programs"
PROGRAM_SUFFIX = ".jaxexport"
CHECKPOINT_NAME = "checkpoint.json"  # what tune --resume continues from (written by tuning.checkpoint)
CHUNKS_MANIFEST = "chunks/manifest.json"  # what montecarlo --resume continues from (rise_jax.batch.chunk_store)
REPLACED_NAME = ".rise-jax-replaced"  # the previous run's files while --force removes them


class FolderError(Exception):
    """The output folder cannot be used (locked, not writable, holds another run)."""


def write_bytes(path, data: bytes, fsync: bool = False) -> Path:
    """Write ``data`` to ``path`` atomically (unique temporary file + os.replace)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    if fsync:
        _fsync_dir(path.parent)
    return path


def write_text(path, text: str, fsync: bool = False) -> Path:
    return write_bytes(path, text.encode("utf-8"), fsync=fsync)


def write_json(path, doc, fsync: bool = False) -> Path:
    return write_text(path, json.dumps(doc, indent=2, allow_nan=False) + "\n", fsync=fsync)


def write_npz(path, arrays: dict, fsync: bool = False, compress: bool = True) -> Path:
    """``arrays`` as an .npz file, atomically; ``compress=False`` stores them as they are
    (floating-point traces shrink by about 14 % compressed, at 50 ms a megabyte)."""
    import numpy as np

    buffer = io.BytesIO()
    (np.savez_compressed if compress else np.savez)(buffer, **arrays)
    return write_bytes(path, buffer.getvalue(), fsync=fsync)


@contextlib.contextmanager
def atomic_text(path):
    """``with atomic_text(path) as f: f.write(...)``: a text file written piece by piece that
    appears at ``path`` only when the block ends without an error (for files too large to
    build in memory first)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_figure(path, fig, **savefig_kwargs) -> Path:
    """Save a matplotlib figure atomically (format from the file name's suffix)."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format=Path(path).suffix.lstrip(".") or "png", **savefig_kwargs)
    return write_bytes(path, buffer.getvalue())


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


class OutputFolder:
    """Exclusive use of an output folder for the lifetime of one run.

    ``claim()`` creates the folder, takes its lock, proves it writable, and refuses a
    folder that holds a previous run (a ``run.json``) unless ``overwrite`` or ``resume``.
    With ``overwrite`` the previous run's files are removed before the new run writes
    anything, so a folder never holds the files of two runs. ``release()`` removes the
    lock file. Errors are :class:`FolderError` with one line.

    **The lock** is an exclusive ``flock`` on ``.rise-jax.lock``, held through an open file
    for as long as the run lasts. The kernel drops it when the process ends, however it
    ends (SIGKILL included), so a lock file whose flock is free is stale whatever pid it
    contains, and the next run takes it over. The pid in the file only names the holder
    in the message a second run gets.
    """

    def __init__(self, path, command: str, overwrite: bool = False, resume: bool = False):
        self.path = Path(path)
        self.command, self.overwrite, self.resume = command, overwrite, resume
        self._fd: int | None = None

    @property
    def locked(self) -> bool:
        return self._fd is not None

    def check(self) -> None:
        """The checks that need no lock (cheap; run before any work to fail fast)."""
        path = self.path
        if str(path) == "":
            raise FolderError("--out is empty; give an output folder, e.g. --out results/run1")
        if path.exists() and not path.is_dir():
            raise FolderError(f"--out {path} exists and is not a folder; choose another --out")
        self._check_previous_run()

    def _check_previous_run(self) -> None:
        marker = self.path / RUN_MARKER
        has_run = os.path.lexists(marker)
        resumable = any(os.path.lexists(self.path / name) for name in (CHECKPOINT_NAME, CHUNKS_MANIFEST))
        if self.resume and has_run and not resumable:
            raise FolderError(
                f"--out {self.path} holds a run that stopped before its first checkpoint, so there is nothing to "
                "resume; start it again with --force instead of --resume"
            )
        if not has_run or self.overwrite or self.resume:
            return
        if self.command == "tune" and resumable:
            raise FolderError(
                f"--out {self.path} already holds a tuning run ({RUN_MARKER}, {CHECKPOINT_NAME}); pass --resume to "
                "continue it or --force to start again, or choose another --out"
            )
        state = "a finished run" if _finished(marker) else "a run that did not finish"
        resume = " or --resume to continue it" if resumable and not _finished(marker) else ""
        raise FolderError(
            f"--out {self.path} already holds {state} ({RUN_MARKER}); pass --force to replace it{resume}, or choose "
            "another --out"
        )

    def claim(self) -> "OutputFolder":
        path = self.path
        if str(path) == "":
            raise FolderError("--out is empty; give an output folder, e.g. --out results/run1")
        if path.exists() and not path.is_dir():
            raise FolderError(f"--out {path} exists and is not a folder; choose another --out")
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise FolderError(f"--out {path}: cannot create the folder ({_reason(exc)}); choose another --out") from None
        self._take_lock()
        try:
            self._check_writable()
            self._check_previous_run()
            if self.overwrite and os.path.lexists(path / RUN_MARKER):
                self._remove_previous_run()
        except BaseException:
            self.release()
            raise
        return self

    def _take_lock(self) -> None:
        lock = self.path / LOCK_NAME
        for _ in range(10):
            try:
                fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise FolderError(f"--out {self.path} is not writable ({_reason(exc)}); choose another --out") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read_pid(fd)
                os.close(fd)
                who = f"pid {holder}" if holder is not None else "its pid not yet written"
                raise FolderError(
                    f"--out {self.path} is in use by another rise-jax run ({who}); wait for it to end, or choose "
                    "another --out"
                ) from None
            except OSError as exc:
                os.close(fd)
                raise FolderError(
                    f"--out {self.path}: cannot lock {lock} ({_reason(exc)}); choose a folder on a local disk"
                ) from None
            # The previous holder removes the file when it releases: the flock we got may be on
            # a file that is no longer at that path. Then try again on the one that is.
            try:
                current = os.stat(lock)
            except FileNotFoundError:
                current = None
            if current is None or not os.path.samestat(os.fstat(fd), current):
                os.close(fd)
                continue
            try:
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode())
            except OSError as exc:
                os.close(fd)
                raise FolderError(f"--out {self.path} is not writable ({_reason(exc)}); choose another --out") from None
            self._fd = fd
            return
        raise FolderError(f"--out {self.path}: could not take the lock {lock}; other runs keep replacing it")

    def _check_writable(self) -> None:
        try:
            write_bytes(self.path / ".write-test", b"")
            (self.path / ".write-test").unlink()
        except OSError as exc:
            raise FolderError(f"--out {self.path} is not writable ({_reason(exc)}); choose another --out") from None

    def _remove_previous_run(self) -> None:
        """Everything in the folder but the lock goes: first moved into one hidden folder
        (so a stop part-way leaves no mix of two runs), then deleted."""
        trash = self.path / REPLACED_NAME
        try:
            if os.path.lexists(trash):
                shutil.rmtree(trash)
            trash.mkdir()
            for entry in os.listdir(self.path):
                if entry not in (LOCK_NAME, REPLACED_NAME):
                    os.replace(self.path / entry, trash / entry)
            shutil.rmtree(trash)
        except OSError as exc:
            raise FolderError(
                f"--out {self.path}: cannot remove the previous run ({_reason(exc)}); empty the folder by hand"
            ) from None

    def release(self) -> None:
        """Remove the lock file, then drop the flock (removing first: no one can lock it in between)."""
        if self._fd is not None:
            with contextlib.suppress(OSError):
                (self.path / LOCK_NAME).unlink()
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "OutputFolder":
        return self.claim()

    def __exit__(self, *exc) -> None:
        self.release()


def _finished(marker: Path) -> bool:
    try:
        return json.loads(marker.read_text()).get("finished") is True
    except (OSError, ValueError, AttributeError):
        return False


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 64, 0).decode("ascii", "replace").strip()
        return int(text) if text.isdigit() and int(text) > 0 else None
    except (OSError, ValueError):
        return None


def _reason(exc: OSError) -> str:
    return exc.strerror or errno.errorcode.get(exc.errno or 0, type(exc).__name__)
