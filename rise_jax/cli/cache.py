"""The persistent JAX compilation cache every ``rise-jax`` command uses.

Compiling a closed-loop rollout takes tens of seconds on a laptop CPU; with the cache a
second run of the same command loads the compiled program from disk. Location, in order:
``$RISE_JAX_CACHE_DIR``, JAX's own ``$JAX_COMPILATION_CACHE_DIR``,
``$XDG_CACHE_HOME/rise_jax/jax``, ``~/.cache/rise_jax/jax``. ``--no-cache`` or
``RISE_JAX_NO_CACHE=1`` turns it off. The cache is trusted code: keep it in a folder
only you can write (JAX's documentation explains why).
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

ENV_DIR = "RISE_JAX_CACHE_DIR"
ENV_OFF = "RISE_JAX_NO_CACHE"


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

    A folder that cannot be created leaves the cache off (a warning-free fallback: the run
    itself does not need it).
    """
    if cache_disabled(no_cache_flag):
        return None
    path = cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    # Cache every program, even quick ones: a CLI run compiles a handful, each worth keeping.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return path
