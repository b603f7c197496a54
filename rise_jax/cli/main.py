"""The ``rise-jax`` command: the composition root of the project.

Subcommands are found through the ``rise_jax.commands`` entry-point group (see
``pyproject.toml``): the library registers ``gains``, ``simulate``, ``montecarlo`` and
``check-gains``; the ``tuning`` package registers ``tune``. So the command knows every
subcommand without the library importing the layers above it.

Every run goes through :func:`main`'s one path: parse (numeric flags checked by their
types) -> ``prepare`` (files and settings, nothing compiled) -> claim the output folder
(created, write-tested, locked) -> compilation cache -> the work. Bad input anywhere on
that path exits 2 with one line on stderr. Warnings found while preparing (Theorem 2's
gain condition) are printed once the inputs have passed, so an error is one line alone.

**Interrupts.** Run as the ``rise-jax`` program, the work runs in a worker thread while
the main thread waits for it in short steps, so SIGINT and SIGTERM are seen within a
fraction of a second even while XLA compiles or computes. The work is then interrupted
too and given half a second to finish its own clean-up, one line is printed, and the
process ends at once (``os._exit``): the computation stops with it, and the kernel drops
the folder's lock only then. Called as a function (``main(argv)``), the work runs in the
caller's thread and an interrupt is handled the same way without ending the process.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import os
import signal
import sys
import threading
import time
from importlib import metadata
from pathlib import Path

from rise_jax.cli import cache, check_gains, common, gains, montecarlo, simulate
from rise_jax.cli.cache import enable_compilation_cache, record_entries
from rise_jax.cli.common import Command, UsageError
from rise_jax.devices import device_count_warning, use_cpu_cores
from rise_jax.output_files import LOCK_NAME, RUN_MARKER, FolderError, OutputFolder, write_json

ENTRY_POINT_GROUP = "rise_jax.commands"
ORDER = ("gains", "simulate", "montecarlo", "tune", "check-gains", "cache")
INTERRUPT_GRACE_S = 0.5  # how long interrupted work may take to finish its own clean-up
DESCRIPTION = (
    "Differentiable simulation of an aerial manipulator under RISE control (Lee, Byun, Kim, L-CSS 2022): "
    "rollouts, Monte Carlo robustness, gain tuning and gain-condition checks. Bad input exits 2 with one line."
)


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled like SIGINT (a KeyboardInterrupt), so runs stop the same way."""


class Parser(argparse.ArgumentParser):
    """argparse, but errors are one line (no usage dump) and exit code 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def version() -> str:
    try:
        return metadata.version("rise_jax")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def commands() -> list[Command]:
    """Registered subcommands, in the documented order (then any others by name)."""
    found = {}
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        command = ep.load()
        found[command.name] = command
    if not found:  # a source tree that was never installed: the library's own commands
        found = {c.name: c for c in (simulate.COMMAND, montecarlo.COMMAND, check_gains.COMMAND, gains.COMMAND)}
    found.setdefault(cache.COMMAND.name, cache.COMMAND)  # the command's own housekeeping
    rank = {name: i for i, name in enumerate(ORDER)}
    return sorted(found.values(), key=lambda c: (rank.get(c.name, len(ORDER)), c.name))


def build_parser(available: list[Command]) -> argparse.ArgumentParser:
    parser = Parser(prog="rise-jax", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"rise-jax {version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=Parser)
    for command in available:
        p = sub.add_parser(
            command.name, help=command.help, description=command.description,
            formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        )  # fmt: skip
        command.add_arguments(p)
    return parser


@contextlib.contextmanager
def _sigterm_as_interrupt():
    def handler(signum, frame):
        raise Terminated()

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv=None) -> int:
    """Run one command; returns its exit code. ``argv`` None: this process is the ``rise-jax``
    program (work in a worker thread; an interrupt ends the process, module docstring)."""
    available = commands()
    args = build_parser(available).parse_args(argv)
    command = next(c for c in available if c.name == args.command)
    prefix = f"rise-jax {command.name}"
    common.take_warnings()  # none left over from an earlier call in this process
    owns_process = argv is None
    code = None
    with _sigterm_as_interrupt():
        try:
            code = _run(command, args, owns_process)
        except (UsageError, FolderError) as exc:
            print(f"{prefix}: error: {exc}", file=sys.stderr)
            code = 2
        except OSError as exc:
            where = f"{exc.filename}: " if exc.filename else ""
            print(f"{prefix}: error: {where}{exc.strerror or exc}", file=sys.stderr)
            code = 2
        except Terminated:
            print(f"{prefix}: terminated (SIGTERM); files written so far are complete", file=sys.stderr)
            code = 143
        except KeyboardInterrupt:
            print(f"{prefix}: interrupted; files written so far are complete", file=sys.stderr)
            code = 130
        finally:
            if owns_process and code in (130, 143):
                _end_process(code)
    return code


def _end_process(code: int) -> None:
    """End now: XLA's threads may still be computing, and a normal exit would wait for them."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


def _run(command: Command, args, owns_process: bool = False) -> int:
    try:
        requested = use_cpu_cores()  # one JAX device per core; before any JAX work
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    too_many = device_count_warning(requested)
    if too_many:
        common.warn(too_many)
    if command.output == "none":
        work = command.prepare(args)
        return work(None)
    if command.output == "file":
        return _run_to_file(command, args)
    folder = OutputFolder(args.out, command.name, overwrite=args.force, resume=getattr(args, "resume", False))
    folder.check()
    work = command.prepare(args)
    existed = folder.path.exists()
    folder.claim()
    marker = folder.path / RUN_MARKER
    cache_path = None
    try:
        record = {"command": command.name, "argv": sys.argv[1:], "version": version(), "pid": os.getpid(),
                  "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}  # fmt: skip
        write_json(marker, dict(record, finished=False))  # first: a stopped run still leaves its record
        for line in common.take_warnings():  # the inputs passed: now the warnings about them
            print(line, file=sys.stderr)
        cache_path = enable_compilation_cache(args.no_cache)
        try:
            code = _work(work, folder.path, owns_process)
        except UsageError:
            if not existed:  # nothing of value was written: leave no folder behind
                with contextlib.suppress(OSError):
                    marker.unlink()
                    folder.release()
                    folder.path.rmdir()
            raise
        write_json(marker, dict(record, finished=True, exit_code=code))
        record_entries(cache_path)
        return code
    except KeyboardInterrupt:
        if owns_process:  # keep the lock until the process ends (main ends it at once)
            with contextlib.suppress(OSError):
                (folder.path / LOCK_NAME).unlink()
            folder = None
        raise
    finally:
        if folder is not None:
            folder.release()


def _work(work, out, in_thread: bool):
    """``work(out)``, in a worker thread that the main thread waits for in short steps."""
    if not in_thread:
        return work(out)
    outcome = {}

    def target():
        try:
            outcome["code"] = work(out)
        except BaseException as exc:  # noqa: BLE001 -- handed to the main thread, raised there
            outcome["error"] = exc

    worker = threading.Thread(target=target, name="rise-jax-work", daemon=True)
    worker.start()
    try:
        while worker.is_alive():
            worker.join(0.1)
    except KeyboardInterrupt as exc:
        _interrupt(worker, type(exc))
        raise
    if "error" in outcome:
        raise outcome["error"]
    return outcome["code"]


def _interrupt(worker: threading.Thread, kind) -> None:
    """Raise ``kind`` in the worker (at its next Python step) and give it a moment to clean up."""
    if worker.ident is not None and worker.is_alive():
        ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(worker.ident), ctypes.py_object(kind))
        worker.join(INTERRUPT_GRACE_S)


def _run_to_file(command: Command, args) -> int:
    """A command whose --out is one file: checked before work, written atomically by the work."""
    target = Path(args.out)
    if str(args.out).strip() == "" or target.is_dir():
        raise UsageError(f"--out {args.out!r} must be a file path, e.g. --out gains.json")
    if target.exists() and not args.force:
        raise UsageError(f"--out {target} exists; pass --force to overwrite it, or choose another --out")
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise UsageError(f"--out {target}: the folder {parent} does not exist or is not writable")
    work = command.prepare(args)
    for line in common.take_warnings():
        print(line, file=sys.stderr)
    path = enable_compilation_cache(args.no_cache)
    code = work(target)
    record_entries(path)
    return code


if __name__ == "__main__":
    sys.exit(main())
