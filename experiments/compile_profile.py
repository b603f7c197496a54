"""Where a test run's time goes: XLA compile seconds per test and per jitted function.

A pytest plugin and its summary. With the plugin on, JAX logs every trace, lowering and
compile (``jax_log_compiles``); the plugin files each record under the test that caused
it and appends one JSON line per test to ``$COMPILE_PROFILE_DIR/tests-<worker>.jsonl``
(default ``compile_profile/``). Run the suite with a cold cache to see what a first run
compiles, then summarise:

    COMPILE_PROFILE_DIR=runs/profile python -m pytest -p experiments.compile_profile -o cache_dir=/tmp/cold
    python -m experiments.compile_profile runs/profile

Compiles inside a subprocess (the CLI tests that start the installed command) are not seen.
"""

from __future__ import annotations

import collections
import json
import logging
import os
import re
import sys
from pathlib import Path

_PATTERNS = [
    ("compile", re.compile(r"Finished XLA compilation of (.*) in ([0-9.e-]+) sec")),
    ("lower", re.compile(r"Finished jaxpr to MLIR module conversion (.*) in ([0-9.e-]+) sec")),
    ("cache_hit", re.compile(r"Persistent compilation cache hit for '([^']*)'()")),
]
_records: list = []
_recording = [True]  # False in an xdist controller: its workers run the tests and write the lines


class _Collector(logging.Handler):
    def emit(self, record):
        message = record.getMessage()
        for kind, pattern in _PATTERNS:
            match = pattern.search(message)
            if match:
                _records.append((kind, match.group(1)[:120], float(match.group(2) or 0.0)))
                return


def pytest_configure(config):
    import jax

    _recording[0] = hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None)

    jax.config.update("jax_log_compiles", True)
    handler = _Collector(level=logging.DEBUG)
    logger = logging.getLogger("jax")
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    logger.propagate = False  # the records are collected here, not printed


def pytest_runtest_logstart(nodeid, location):
    _records.clear()


def pytest_runtest_logfinish(nodeid, location):
    if not _recording[0]:
        return
    folder = Path(os.environ.get("COMPILE_PROFILE_DIR", "compile_profile"))
    folder.mkdir(parents=True, exist_ok=True)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    with open(folder / f"tests-{worker}.jsonl", "a") as f:
        f.write(json.dumps({"test": nodeid, "records": list(_records)}) + "\n")


def summarise(folder: Path, top: int = 25) -> str:
    by_function, count, by_test, by_kind = collections.Counter(), collections.Counter(), [], collections.Counter()
    for path in sorted(folder.glob("tests-*.jsonl")):
        for line in path.read_text().splitlines():
            row = json.loads(line)
            seconds = collections.Counter()
            for kind, name, secs in row["records"]:
                by_kind[kind] += secs if kind != "cache_hit" else 1
                seconds[kind] += secs
                if kind == "compile":
                    by_function[name] += secs
                    count[name] += 1
            by_test.append((seconds["compile"], row["test"]))
    lines = [f"compile {by_kind['compile']:.1f} s, lowering {by_kind['lower']:.1f} s, "
             f"{by_kind['cache_hit']:.0f} persistent-cache hits over {len(by_test)} tests", "",
             "compile s  count  function"]  # fmt: skip
    lines += [f"{secs:9.1f}  {count[name]:5d}  {name}" for name, secs in by_function.most_common(top)]
    lines += ["", "compile s  test"]
    lines += [f"{secs:9.1f}  {test}" for secs, test in sorted(by_test, reverse=True)[:top]]
    return "\n".join(lines)


if __name__ == "__main__":
    print(summarise(Path(sys.argv[1] if len(sys.argv) > 1 else "compile_profile")))
