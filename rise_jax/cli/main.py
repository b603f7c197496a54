"""The ``rise-jax`` command: the composition root of the project.

Subcommands are found through the ``rise_jax.commands`` entry-point group (see
``pyproject.toml``): the library registers ``gains``, ``simulate``, ``montecarlo`` and
``check-gains``; the ``tuning`` package registers ``tune``; ``cache`` and ``view`` belong
to the command itself. So the command knows every subcommand without the library
importing the layers above it.

**Start-up.** Only the subcommand that runs is loaded (``EntryPoint.load``): ``rise-jax
simulate`` does not import the tuning package. ``rise-jax --help`` loads none of them: it
lists :data:`SUMMARIES`, each command's one-line ``help`` (a test checks them against the
commands), so it starts without JAX (docs/performance.md, "Start-up").

Every run goes through :func:`main`'s one path: parse (numeric flags checked by their
types) -> compilation cache -> ``prepare`` (files and settings) -> claim the output
folder (created, write-tested, locked) -> the work. The cache comes before ``prepare``
because loading a model evaluates small JAX functions, whose compiled programs it keeps
too. Bad input anywhere on that path exits 2 with one line on stderr. Warnings found
while preparing (Theorem 2's gain condition, the cache's own notes) are printed once the
inputs have passed, so an error is one line alone.

**Interrupts.** Run as the ``rise-jax`` program, the work runs in a worker thread while
the main thread waits for it in short steps, so SIGINT and SIGTERM are seen within a
fraction of a second even while XLA compiles or computes. The work is then interrupted
too and given half a second to finish its own clean-up, one line is printed, and the
process ends at once (``os._exit``): the computation stops with it, and the kernel drops
the folder's lock only then. Called as a function (``main(argv)``), the work runs in the
caller's thread and an interrupt is handled the same way without ending the process.

**A short-lived process.** As the ``rise-jax`` program, the command also owns the
interpreter's memory management: the cyclic garbage collector runs far less often
(importing and tracing JAX allocate millions of small objects, and at CPython's default
threshold one ``simulate`` collected about 440 times), what is alive once the inputs are
prepared (modules, the model) is frozen out of its scans, and once the exit handlers have
run (``atexit``: JAX's, logging's) the process ends without tearing its modules down,
which took longer than a short run's figures. A multi-process run exits normally. Called
as ``main(argv)``, the command changes none of these.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import ctypes
import gc
import io
import os
import re
import signal
import sys
import threading
import time
from importlib import metadata
from pathlib import Path

from rise_jax.batch.devices import device_count_warning, use_cpu_cores
from rise_jax.batch.processes import check_processes, is_writer, start_processes
from rise_jax.cli import Command, UsageError, hold, take_warnings, warn
from rise_jax.cli.cache import enable_compilation_cache, record_entries
from rise_jax.files.output_files import LOCK_NAME, RUN_MARKER, FolderError, OutputFolder, write_json

ENTRY_POINT_GROUP = "rise_jax.commands"
# The documented subcommands, in the order --help lists them, with each one's ``help`` line:
# the top-level help shows these without importing the commands (tests/test_view.py checks
# that each matches its command's own).
SUMMARIES = {
    "gains": "write a complete gains file for a model (any joint count) -> gains.json",
    "simulate": "one closed-loop rollout -> metrics.json, trajectory.npz, errors.png, tool.png",
    "montecarlo": "uncertainty draws -> summary.json, draws.csv, histogram",
    "tune": "tune gains by gradient over uncertainty draws -> gains.json, report.json",
    "check-gains": "evaluate Lemma 2 / Theorem 2 gain conditions over uncertainty draws -> check.json, nd.png",
    "cache": "the compilation cache: info (folder, entries, size) or clear",
    "view": "replay a run's trajectory.npz in MuJoCo's viewer",
}
ORDER = tuple(SUMMARIES)
# The library's commands as pyproject.toml registers them: found here in a source tree that
# was never installed (no entry points).
LIBRARY = {
    "gains": "rise_jax.cli.gains:COMMAND",
    "simulate": "rise_jax.cli.simulate:COMMAND",
    "montecarlo": "rise_jax.cli.montecarlo:COMMAND",
    "check-gains": "rise_jax.cli.check_gains:COMMAND",
}
# The command's own subcommands, present whatever is installed.
OWN = {"cache": "rise_jax.cli.cache:COMMAND", "view": "rise_jax.cli.view:COMMAND"}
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


def registered() -> dict[str, metadata.EntryPoint]:
    """Every subcommand's entry point by name, none of them loaded yet."""
    found = {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}
    if not found:  # a source tree that was never installed: the library's own commands
        found = {name: metadata.EntryPoint(name, value, ENTRY_POINT_GROUP) for name, value in LIBRARY.items()}
    for name, value in OWN.items():  # the command's own housekeeping and viewer
        found.setdefault(name, metadata.EntryPoint(name, value, ENTRY_POINT_GROUP))
    return found


def _rank(name: str):
    rank = {n: i for i, n in enumerate(ORDER)}
    return rank.get(name, len(ORDER)), name


def commands() -> list[Command]:
    """Registered subcommands, loaded, in the documented order (then any others by name)."""
    return sorted((ep.load() for ep in registered().values()), key=lambda c: _rank(c.name))


def build_parser(available: list[Command], listed: dict[str, str] | None = None) -> argparse.ArgumentParser:
    """The parser of ``available`` (loaded commands, with their flags); ``listed`` (name ->
    help line) adds subcommands shown in ``--help`` without their flags."""
    parser = Parser(prog="rise-jax", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"rise-jax {version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=Parser)
    entries = {c.name: c for c in available}
    names = sorted(set(entries) | set(listed or {}), key=_rank)
    for name in names:
        command = entries.get(name)
        if command is None:
            sub.add_parser(name, help=listed[name])
            continue
        p = sub.add_parser(
            command.name, help=command.help, description=command.description,
            formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        )  # fmt: skip
        command.add_arguments(p)
    return parser


def _command_word(words: list[str]) -> str | None:
    """The subcommand named on the command line: its first word that is not an option (the
    top level's own options, --help and --version, take no value)."""
    return next((w for w in words if not w.startswith("-")), None)


def _parser_for(words: list[str]) -> tuple[argparse.ArgumentParser, dict[str, Command]]:
    """A parser that has loaded only the subcommand ``words`` name (none for --help)."""
    found = registered()
    name = _command_word(words)
    available = [found[name].load()] if name in found else []
    listed = {}
    for other, ep in found.items():
        if other != name:
            listed[other] = SUMMARIES[other] if other in SUMMARIES else ep.load().help
    return build_parser(available, listed), {c.name: c for c in available}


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
    owns_process = argv is None
    if owns_process:
        gc.set_threshold(*_COLLECTOR_THRESHOLDS)
    words = sys.argv[1:] if argv is None else [str(w) for w in argv]
    parser, loaded = _parser_for(words)
    args = parser.parse_args(words)
    command = loaded[args.command]
    prefix = f"rise-jax {command.name}"
    take_warnings()  # none left over from an earlier call in this process
    code = None
    with _sigterm_as_interrupt():
        try:
            code = _run(command, args, owns_process, words)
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
        except Exception as exc:
            if not _out_of_memory(exc):
                raise
            print(f"{prefix}: error: {_out_of_memory(exc)}", file=sys.stderr)
            code = 2
        finally:
            if owns_process and code in (130, 143):
                _end_process(code)
    if owns_process and not _asked_for_processes(args):
        atexit._run_exitfuncs()  # what a normal exit runs, then no module teardown
        _end_process(code)
    return code


# Generation 0 is collected after 50000 net allocations instead of 700; the older
# generations keep CPython's ratio to it (10).
_COLLECTOR_THRESHOLDS = (50_000, 10, 10)


def _asked_for_processes(args) -> bool:
    """The flags join a multi-process run (``check_processes``): its distributed runtime shuts
    down with the interpreter. Flags that name no valid setup joined nothing."""
    if not hasattr(args, "coordinator"):
        return False
    try:
        return check_processes(args.coordinator, args.num_processes, args.process_id, auto=args.cluster)
    except ValueError:
        return False


def _out_of_memory(exc: BaseException) -> str:
    """The one-line message for XLA running out of memory ("" for any other error).

    Matched by name, so that this module (and ``--help``) does not import JAX.
    """
    text = str(exc)
    if type(exc).__name__ not in ("JaxRuntimeError", "XlaRuntimeError") or "RESOURCE_EXHAUSTED" not in text:
        return ""
    size = re.search(r"allocating (\d+) bytes", text)
    need = f" (one buffer of {int(size.group(1)) / 2**30:.1f} GiB)" if size else ""
    return (f"out of memory{need}; files written so far are complete. Use fewer draws (--draws, --chunk, "
            "--heldout-draws), a shorter --duration, or for tune a larger --stability-every or a --checkpoint-every")


def _end_process(code: int) -> None:
    """End now: XLA's threads may still be computing, and a normal exit would wait for them."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


def _run(command: Command, args, owns_process: bool = False, words: list[str] | None = None) -> int:
    try:
        requested = use_cpu_cores()  # one JAX device per core; before any JAX work
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    too_many = device_count_warning(requested)
    if too_many:
        warn(too_many)
    if _start_processes(args) and not is_writer():
        return _run_as_helper(command, args, owns_process)
    if command.output == "none":
        work = command.prepare(args)
        return work(None)
    if command.output == "file":
        return _run_to_file(command, args)
    folder = OutputFolder(args.out, command.name, overwrite=args.force, resume=getattr(args, "resume", False))
    folder.check()
    cache_path = _enable_cache(args.no_cache)
    work = command.prepare(args)
    existed = folder.path.exists()
    folder.claim()
    marker = folder.path / RUN_MARKER
    try:
        # cwd: where the relative paths in argv (--model, --scenario) are (rise-jax view reads them)
        record = {"command": command.name, "argv": sys.argv[1:] if words is None else words, "version": version(),
                  "pid": os.getpid(), "cwd": os.getcwd(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}  # fmt: skip
        write_json(marker, dict(record, finished=False))  # first: a stopped run still leaves its record
        for line in take_warnings():  # the inputs passed: now the warnings about them
            print(line, file=sys.stderr)
        if owns_process:
            gc.freeze()  # what is alive now (modules, the model) lives until the end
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


def _start_processes(args) -> bool:
    """Join the other processes of a multi-process run (its flags: rise_jax.cli.common.add_process_flags)."""
    if not hasattr(args, "coordinator"):
        return False
    try:
        return start_processes(args.coordinator, args.num_processes, args.process_id, auto=args.cluster,
                               timeout_s=args.join_timeout, heartbeat_s=args.heartbeat_timeout)  # fmt: skip
    except (ValueError, RuntimeError) as exc:
        raise UsageError(str(exc)) from None


def _run_as_helper(command: Command, args, owns_process: bool) -> int:
    """A process other than 0 of a multi-process run: it computes its share and writes nothing
    (process 0 claims, locks and writes the output folder)."""
    _enable_cache(args.no_cache)
    work = command.prepare(args)
    take_warnings()  # process 0 prints them
    return _work(work, Path(args.out), owns_process)


def _enable_cache(no_cache: bool):
    """:func:`enable_compilation_cache`, its lines on stderr held back with the warnings."""
    lines = io.StringIO()
    with contextlib.redirect_stderr(lines):
        path = enable_compilation_cache(no_cache)
    for line in lines.getvalue().splitlines():
        hold(line)
    return path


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
    path = _enable_cache(args.no_cache)
    work = command.prepare(args)
    for line in take_warnings():
        print(line, file=sys.stderr)
    code = work(target)
    record_entries(path)
    return code


if __name__ == "__main__":
    sys.exit(main())
