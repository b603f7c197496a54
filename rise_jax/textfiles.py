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


def finite_number(value, on_error) -> float:
    """A TOML value that must be a finite number (booleans are not numbers here)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        on_error(f"must be a number, got {value!r}")
    if not math.isfinite(value):
        on_error(f"must be finite, got {value!r}")
    return float(value)
