"""The ``rise-jax`` command: the composition root of the project.

Subcommands are found through the ``rise_jax.commands`` entry-point group (see
``pyproject.toml``): the library registers ``gains``, ``simulate``, ``montecarlo`` and
``check-gains``; the ``tuning`` package registers ``tune``. So the command knows every
subcommand without the library importing the layers above it.

Every run goes through :func:`main`'s one path: parse (numeric flags checked by their
types) -> ``prepare`` (files and settings, nothing compiled) -> claim the output folder
(created, write-tested, locked) -> compilation cache -> the work. Bad input anywhere on
that path exits 2 with one line on stderr; SIGINT and SIGTERM stop a run cleanly.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import time
from importlib import metadata
from pathlib import Path

from rise_jax.cli import check_gains, gains, montecarlo, simulate
from rise_jax.cli.cache import enable_compilation_cache
from rise_jax.cli.common import Command, UsageError
from rise_jax.devices import use_cpu_cores
from rise_jax.output_files import RUN_MARKER, FolderError, OutputFolder, write_json

ENTRY_POINT_GROUP = "rise_jax.commands"
ORDER = ("gains", "simulate", "montecarlo", "tune", "check-gains")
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
    available = commands()
    args = build_parser(available).parse_args(argv)
    command = next(c for c in available if c.name == args.command)
    prefix = f"rise-jax {command.name}"
    with _sigterm_as_interrupt():
        try:
            return _run(command, args)
        except (UsageError, FolderError) as exc:
            print(f"{prefix}: error: {exc}", file=sys.stderr)
            return 2
        except OSError as exc:
            where = f"{exc.filename}: " if exc.filename else ""
            print(f"{prefix}: error: {where}{exc.strerror or exc}", file=sys.stderr)
            return 2
        except Terminated:
            print(f"{prefix}: terminated (SIGTERM); files written so far are complete", file=sys.stderr)
            return 143
        except KeyboardInterrupt:
            print(f"{prefix}: interrupted; files written so far are complete", file=sys.stderr)
            return 130


def _run(command: Command, args) -> int:
    try:
        use_cpu_cores()  # one JAX device per core; before any JAX work
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if command.output == "file":
        return _run_to_file(command, args)
    folder = OutputFolder(args.out, command.name, overwrite=args.force, resume=getattr(args, "resume", False))
    folder.check()
    work = command.prepare(args)
    existed = folder.path.exists()
    folder.claim()
    marker = folder.path / RUN_MARKER
    try:
        record = {"command": command.name, "argv": sys.argv[1:], "version": version(), "pid": os.getpid(),
                  "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}  # fmt: skip
        write_json(marker, dict(record, finished=False))  # first: a stopped run still leaves its record
        enable_compilation_cache(args.no_cache)
        try:
            code = work(folder.path)
        except UsageError:
            if not existed:  # nothing of value was written: leave no folder behind
                with contextlib.suppress(OSError):
                    marker.unlink()
                    folder.release()
                    folder.path.rmdir()
            raise
        write_json(marker, dict(record, finished=True, exit_code=code))
        return code
    finally:
        folder.release()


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
    enable_compilation_cache(args.no_cache)
    return work(target)


if __name__ == "__main__":
    sys.exit(main())
