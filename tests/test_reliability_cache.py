"""The compilation cache: an unwritable folder is one line, an entry replaced by another is
deleted before it can be loaded, and `rise-jax cache info` / `cache clear` report and empty it."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ENTRY = Path(sys.executable).with_name("rise-jax")
# The arm-less multirotor: the cache's behaviour does not depend on the vehicle, and its
# rollout compiles in about half the time of the paper arm's.
SIMULATE = ("simulate", "--model", str(Path(__file__).parent / "data" / "no_arm.toml"), "--duration", "0.02")
pytestmark = pytest.mark.skipif(not ENTRY.exists(), reason="the rise-jax script is installed by pip install -e .")


def _rise(*argv, cache, **kwargs):
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "RISE_JAX_NO_CACHE")}
    env["RISE_JAX_CACHE_DIR"] = str(cache)
    return subprocess.run(
        [str(ENTRY), *argv], check=False, capture_output=True, text=True, env=env, timeout=600, **kwargs
    )


def test_an_unwritable_cache_folder_is_said_once_and_the_run_goes_on(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    proc = _rise(*SIMULATE, "--out", str(tmp_path / "o"), cache=blocker / "cache")
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if "compilation cache" in line]
    assert len(lines) == 1 and "cannot be written" in lines[0] and str(blocker / "cache") in lines[0]


def test_an_entry_replaced_by_another_is_survived_and_info_and_clear_work(tmp_path):
    cache = tmp_path / "cache"
    first = _rise(*SIMULATE, "--out", str(tmp_path / "a"), cache=cache)
    assert first.returncode == 0, first.stderr
    entries = sorted(cache.glob("*-cache"), key=lambda p: p.stat().st_size)
    assert len(entries) >= 2 and (cache / "rise-jax-manifest.json").exists()
    # The largest entry (the rollout) now holds a small, valid entry of another program: JAX
    # would load it for the rollout and fail inside XLA.
    shutil.copyfile(entries[0], entries[-1])
    second = _rise(*SIMULATE, "--out", str(tmp_path / "b"), cache=cache)
    assert second.returncode == 0, second.stderr
    assert "Traceback" not in second.stderr and "deleted 1 entry" in second.stderr

    info = _rise("cache", "info", cache=cache)
    count = len(list(cache.glob("*-cache")))
    assert info.returncode == 0 and f"path: {cache}" in info.stdout and f"entries: {count}" in info.stdout
    assert "size: " in info.stdout and count >= 2
    clear = _rise("cache", "clear", cache=cache)
    assert clear.returncode == 0 and f"deleted {count} entries" in clear.stdout
    assert not list(cache.glob("*-cache"))
    assert "entries: 0" in _rise("cache", "info", cache=cache).stdout
