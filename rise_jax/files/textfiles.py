"""Reading the project's TOML input files with one-line, file-naming errors."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path


def read_toml(path, kind: str) -> dict:
    """Parse a TOML file; any failure is one ``ValueError`` naming the file and the ``kind`` of file."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read {kind} file ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text file (a {kind} file is UTF-8 TOML)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML ({exc})") from None
    except ValueError as exc:  # an integer beyond Python's 4300-digit conversion limit
        raise ValueError(f"{path}: a number in this {kind} file is out of range ({exc})") from None


def finite_number(value, on_error) -> float:
    """A TOML value that must be a finite number (booleans are not numbers here).

    An integer too large for a float (TOML and JSON integers have no size limit) is
    reported like an infinite value, through ``on_error``, never as an OverflowError.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        on_error(f"must be a number, got {value!r}")
    try:
        number = float(value)
    except OverflowError:
        on_error(f"must be finite, got an integer of {len(str(abs(value)))} digits (beyond a float's range)")
    if not math.isfinite(number):
        on_error(f"must be finite, got {value!r}")
    return number

