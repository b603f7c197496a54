"""The ``rise-jax`` command line: :mod:`rise_jax.cli.main` is the entry point, one module per
library subcommand beside it, and :mod:`rise_jax.cli.common` holds what they share.

This package's own namespace holds the few definitions that the entry point needs before it
knows which subcommand runs -- the command record, the usage error and the held-back
warnings -- with the standard library alone, so ``rise-jax --help`` loads no numerical
library. :mod:`rise_jax.cli.common` re-exports them.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import NamedTuple


class UsageError(Exception):
    """Bad input found after parsing (files, values); reported as one line, exit 2."""


class Command(NamedTuple):
    """A subcommand, registered through the ``rise_jax.commands`` entry-point group.

    ``prepare(args)`` validates and loads everything cheap (files, settings) and returns
    ``work(out)``, which does the run into the claimed output folder and returns the exit
    code. Nothing compiles before ``work``.
    """

    name: str
    help: str
    description: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    prepare: Callable[[argparse.Namespace], Callable]
    # what --out names: "folder" (claimed and locked), "file" (written atomically), or
    # "none": the command has no --out and writes nothing (work is called with None)
    output: str = "folder"


_WARNINGS: list[str] = []  # found while preparing; printed by main once every input has passed


def warn(message: str) -> None:
    """A warning about the inputs: held back until they have all passed (an error comes alone)."""
    hold(f"warning: {message}")


def hold(line: str) -> None:
    """A line for stderr, held back with the warnings (printed once every input has passed)."""
    if line not in _WARNINGS:
        _WARNINGS.append(line)


def take_warnings() -> list[str]:
    """The warnings held back so far (and forget them)."""
    lines = list(_WARNINGS)
    _WARNINGS.clear()
    return lines


def say(message: str) -> None:
    """A progress line on stderr (results go to stdout)."""
    print(message, file=sys.stderr, flush=True)
