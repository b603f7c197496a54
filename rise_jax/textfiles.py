"""Reading the project's TOML input files with one-line, file-naming errors."""

from __future__ import annotations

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
