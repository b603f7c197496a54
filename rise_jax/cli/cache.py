"""The persistent JAX compilation cache every ``rise-jax`` command uses, and ``rise-jax cache``.

Compiling a closed-loop rollout takes tens of seconds on a laptop CPU; with the cache a
second run of the same command loads the compiled program from disk. Location, in order:
``$RISE_JAX_CACHE_DIR``, JAX's own ``$JAX_COMPILATION_CACHE_DIR``,
``$XDG_CACHE_HOME/rise_jax/jax``, ``~/.cache/rise_jax/jax``. ``--no-cache`` or
``RISE_JAX_NO_CACHE=1`` turns it off. The cache is trusted code: keep it in a folder
only you can write (JAX's documentation explains why).

**A folder that cannot be written** leaves the cache off for the run, and the run says so
in one line on stderr.

**Entries that would not load.** JAX names an entry by the hash of the program it holds,
but does not check that the file still holds that program: an entry replaced by another
one makes every later run fail inside XLA. So the cache keeps ``rise-jax-manifest.json``:
the size, modification time and sha256 of every entry, recorded at the end of each run
that used the cache. Before a run compiles anything, an entry whose content no longer
matches its record is deleted (one line on stderr says how many), and JAX compiles that
program again. An entry without a record (written by a run that was stopped) is trusted
and recorded at the end of the next run.

The traced programs of :mod:`rise_jax.files.programs` live in ``rise-jax-programs/`` inside
the folder; ``info`` counts them and ``clear`` deletes them with the entries.

``rise-jax cache info`` prints the folder, its entry count and size; ``rise-jax cache
clear`` deletes the entries.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sys
from pathlib import Path

from rise_jax.cli import Command, UsageError
from rise_jax.files.output_files import PROGRAM_SUFFIX, PROGRAMS_FOLDER, write_json

ENV_DIR = "RISE_JAX_CACHE_DIR"
ENV_OFF = "RISE_JAX_NO_CACHE"
MANIFEST = "rise-jax-manifest.json"
ENTRY_SUFFIX = "-cache"  # JAX's file cache: <name>-<hash>-cache, and <name>-<hash>-atime beside it
ATIME_SUFFIX = "-atime"


def cache_dir() -> Path:
    for env in (ENV_DIR, "JAX_COMPILATION_CACHE_DIR"):
        value = os.environ.get(env, "").strip()
        if value:
            return Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME", "").strip() or str(Path.home() / ".cache")
    return Path(base) / "rise_jax" / "jax"


def cache_disabled(no_cache_flag: bool = False) -> bool:
    return no_cache_flag or os.environ.get(ENV_OFF, "").strip() not in ("", "0")


def enable_compilation_cache(no_cache_flag: bool = False) -> Path | None:
    """Point JAX at the cache folder (before the first compile); returns it, or None when off.

    A folder that cannot be created or written leaves the cache off, with one line on
    stderr. Entries that changed since they were recorded are deleted first (module
    docstring); call :func:`record_entries` when the run ends.
    """
    if cache_disabled(no_cache_flag):
        return None
    path = cache_dir()
    problem = _unwritable(path)
    if problem:
        print(f"warning: compilation cache {path} cannot be written ({problem}); running without it "
              f"(set ${ENV_DIR} to another folder, or pass --no-cache)", file=sys.stderr)  # fmt: skip
        return None
    removed = remove_changed_entries(path)
    if removed:
        print(f"note: compilation cache {path}: deleted {removed} entr{'y' if removed == 1 else 'ies'} whose "
              "content changed after it was written; compiling again", file=sys.stderr)  # fmt: skip
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    # Cache every program, even quick ones: a CLI run compiles a handful, each worth keeping.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return path


def _unwritable(path: Path) -> str | None:
    """Why ``path`` cannot hold the cache, or None."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        return exc.strerror or type(exc).__name__
    return None


def entries(path: Path) -> list[Path]:
    try:
        return sorted(p for p in path.iterdir() if p.name.endswith(ENTRY_SUFFIX) and p.is_file())
    except OSError:
        return []


def _read_manifest(path: Path) -> dict:
    try:
        doc = json.loads((path / MANIFEST).read_text())
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def _digest(file: Path) -> str:
    h = hashlib.sha256()
    with open(file, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _stamp(file: Path) -> list:
    st = file.stat()
    return [st.st_size, st.st_mtime_ns]


def remove_changed_entries(path: Path) -> int:
    """Delete the entries whose content differs from their manifest record; returns how many."""
    manifest, removed = _read_manifest(path), 0
    for file in entries(path):
        record = manifest.get(file.name)
        if not isinstance(record, list) or len(record) != 3:
            continue
        try:
            if _stamp(file) == record[:2] or _digest(file) == record[2]:
                continue
        except OSError:
            continue
        with contextlib.suppress(OSError):
            file.unlink()
            removed += 1
        with contextlib.suppress(OSError):
            file.with_name(file.name[: -len(ENTRY_SUFFIX)] + ATIME_SUFFIX).unlink()
    return removed


def record_entries(path: Path | None) -> None:
    """Record every entry's size, time and sha256 in the manifest (rehashing only changed files)."""
    if path is None:
        return
    old, new = _read_manifest(path), {}
    for file in entries(path):
        try:
            stamp = _stamp(file)
            record = old.get(file.name)
            known = isinstance(record, list) and len(record) == 3 and record[:2] == stamp
            new[file.name] = record if known else [*stamp, _digest(file)]
        except OSError:
            continue
    if new != old:
        with contextlib.suppress(OSError):
            write_json(path / MANIFEST, new)


def programs(path: Path) -> list[Path]:
    """The traced programs kept in the cache folder ``path``."""
    try:
        return sorted(p for p in (path / PROGRAMS_FOLDER).iterdir() if p.name.endswith(PROGRAM_SUFFIX))
    except OSError:
        return []


def clear(path: Path) -> tuple[int, int, int]:
    """Delete every entry and traced program (and the manifest); returns (entries deleted,
    traced programs deleted, bytes freed)."""
    count, traced, freed = 0, 0, 0
    for file in entries(path) + programs(path):
        with contextlib.suppress(OSError):
            size = file.stat().st_size
            file.unlink()
            freed += size
            if file.name.endswith(PROGRAM_SUFFIX):
                traced += 1
            else:
                count += 1
    try:
        others = [p for p in path.iterdir() if p.name.endswith(ATIME_SUFFIX) or p.name == MANIFEST]
    except OSError:
        others = []
    for file in others:
        with contextlib.suppress(OSError):
            file.unlink()
    return count, traced, freed


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"


# --- rise-jax cache -------------------------------------------------------------------------


def add_arguments(p) -> None:
    p.add_argument("action", choices=("info", "clear"),
                   help="info: the folder, its entry count and size; clear: delete every entry")  # fmt: skip


def prepare(args):
    path = cache_dir()
    if path.exists() and not path.is_dir():
        raise UsageError(f"compilation cache {path} is not a folder; set ${ENV_DIR} to a folder")

    def work(_out) -> int:
        if args.action == "clear":
            count, traced, freed = clear(path) if path.is_dir() else (0, 0, 0)
            print(f"{path}: deleted {count} entr{'y' if count == 1 else 'ies'} and {traced} traced "
                  f"program{'' if traced == 1 else 's'}, {_size(freed)}")  # fmt: skip
            return 0
        files, traced = entries(path), programs(path)
        total = 0
        for file in files + traced:
            with contextlib.suppress(OSError):
                total += file.stat().st_size
        state = f"off (${ENV_OFF})" if cache_disabled() else "on"
        print(f"path: {path}\nentries: {len(files)}\ntraced programs: {len(traced)}\n"
              f"size: {_size(total)} ({total} bytes)\ncache: {state}")  # fmt: skip
        return 0

    return work


COMMAND = Command(
    name="cache",
    help="the compilation cache: info (folder, entries, size) or clear",
    description=__doc__.split("\n\n")[0] + " `info` prints its folder, entry count and size; `clear` deletes it.",
    add_arguments=add_arguments,
    prepare=prepare,
    output="none",
)
