"""Output files that are never half written, and output folders that one run owns at a time.

Every file goes to a unique temporary file in its own folder and is then moved over the
target with :func:`os.replace` (atomic on POSIX), so a reader, a crash or SIGINT sees
either the previous file or the new one, never a mix. Checkpoints are also fsynced.

:class:`OutputFolder` is the lock a run takes on its folder: a second run into the same
folder is refused (naming the holder's pid), and a folder that already holds a run is
refused unless the caller allows overwriting or resuming it.
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import os
import tempfile
from pathlib import Path

LOCK_NAME = ".rise-jax.lock"
_UMASK = os.umask(0)
os.umask(_UMASK)  # read once: mkstemp creates 0600 files, outputs get the usual 0666 & ~umask
RUN_MARKER = "run.json"  # written by every command: what ran, so a later run can tell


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


def write_npz(path, arrays: dict, fsync: bool = False) -> Path:
    import numpy as np

    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    return write_bytes(path, buffer.getvalue(), fsync=fsync)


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


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class OutputFolder:
    """Exclusive use of an output folder for the lifetime of one run.

    ``claim()`` creates the folder, proves it writable, takes the lock file (O_EXCL, with
    the holder's pid inside; a lock left by a dead process is taken over) and refuses a
    folder that holds a previous run (a ``run.json``) unless ``overwrite`` or ``resume``.
    ``release()`` removes the lock. Errors are :class:`FolderError` with one line.
    """

    def __init__(self, path, command: str, overwrite: bool = False, resume: bool = False):
        self.path = Path(path)
        self.command, self.overwrite, self.resume = command, overwrite, resume
        self._lock: Path | None = None

    def check(self) -> None:
        """The checks that need no lock (cheap; run before any work to fail fast)."""
        path = self.path
        if str(path) == "":
            raise FolderError("--out is empty; give an output folder, e.g. --out results/run1")
        if path.exists() and not path.is_dir():
            raise FolderError(f"--out {path} exists and is not a folder; choose another --out")
        self._check_previous_run()

    def _check_previous_run(self) -> None:
        if (self.path / RUN_MARKER).exists() and not (self.overwrite or self.resume):
            raise FolderError(
                f"--out {self.path} already holds a run ({RUN_MARKER}); pass --force to overwrite it"
                + (" or --resume to continue it" if self.command == "tune" else "")
                + ", or choose another --out"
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
        except BaseException:
            self.release()
            raise
        return self

    def _take_lock(self) -> None:
        lock = self.path / LOCK_NAME
        for _ in range(2):
            try:
                fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                holder = _read_pid(lock)
                if holder is not None and _pid_alive(holder) and holder != os.getpid():
                    raise FolderError(
                        f"--out {self.path} is in use by another rise-jax run (pid {holder}); "
                        "wait for it or choose another --out"
                    ) from None
                with contextlib.suppress(FileNotFoundError):
                    lock.unlink()  # stale: its holder is gone
                continue
            except OSError as exc:
                raise FolderError(f"--out {self.path} is not writable ({_reason(exc)}); choose another --out") from None
            with os.fdopen(fd, "w") as f:
                f.write(f"{os.getpid()}\n")
            self._lock = lock
            return
        raise FolderError(f"--out {self.path}: could not take the lock {lock}; remove it if no run is using the folder")

    def _check_writable(self) -> None:
        try:
            write_bytes(self.path / ".write-test", b"")
            (self.path / ".write-test").unlink()
        except OSError as exc:
            raise FolderError(f"--out {self.path} is not writable ({_reason(exc)}); choose another --out") from None

    def release(self) -> None:
        if self._lock is not None:
            with contextlib.suppress(OSError):
                self._lock.unlink()
            self._lock = None

    def __enter__(self) -> "OutputFolder":
        return self.claim()

    def __exit__(self, *exc) -> None:
        self.release()


def _read_pid(lock: Path) -> int | None:
    try:
        return int(lock.read_text().strip() or "0") or None
    except (OSError, ValueError):
        return None


def _reason(exc: OSError) -> str:
    return exc.strerror or errno.errorcode.get(exc.errno or 0, type(exc).__name__)
