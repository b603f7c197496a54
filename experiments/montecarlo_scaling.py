"""A streamed Monte Carlo's memory over the draw count, and its throughput over local processes.

Two measurements of ``rise-jax montecarlo``, each configuration in a fresh subprocess:

* **memory**: peak RSS (``wait4``'s ru_maxrss) of runs of ``--draws`` 10^3 and 10^4 (by
  default) on a short horizon. A streamed run keeps about 200 bytes a draw, so the peak
  should barely move between them.
* **processes**: draws/s of the same run with 1, 2 and 4 local processes on
  ``jax.distributed`` (one CPU device each), against one process with one device per core
  (the default), measured in the same invocation. On a 2-core machine, processes beyond
  the core count share the cores.

    python -m experiments.montecarlo_scaling --out experiments/outputs/mc_scaling

writes memory.json and processes.json and prints one line per configuration.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from rise_jax.batch.devices import host_core_count
from rise_jax.files.output_files import write_json


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _command(flags: list[str]) -> list[str]:
    return [sys.executable, "-m", "rise_jax.cli.main", "montecarlo", *flags]


def _peak_rss_mb(command: list[str], env: dict) -> tuple[int, float, float]:
    """(exit code, peak RSS in MB, wall s) of one subprocess."""
    start = time.perf_counter()
    proc = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, usage.ru_maxrss / 1024, time.perf_counter() - start


def memory(out: Path, draws: list[int], duration: float, chunk: int) -> list[dict]:
    rows = []
    # Compiling sets a high-water mark of its own (about 0.8 GB here): one run first fills
    # the compilation cache, so that every measured run loads its program instead.
    warm = ["--scenario", "2", "--duration", str(duration), "--draws", str(min(draws)), "--chunk", str(chunk),
            "--out", str(out / "memory_warmup"), "--force"]  # fmt: skip
    _peak_rss_mb(_command(warm), dict(os.environ))
    for n in draws:
        folder = out / f"memory_{n}"
        flags = ["--scenario", "2", "--duration", str(duration), "--draws", str(n), "--chunk", str(chunk),
                 "--out", str(folder), "--force"]  # fmt: skip
        code, peak, wall = _peak_rss_mb(_command(flags), dict(os.environ))
        if code != 0:
            raise SystemExit(f"montecarlo --draws {n} exited {code}")
        row = {"draws": n, "duration_s": duration, "chunk": chunk, "peak_rss_mb": round(peak, 1), "wall_s": round(wall, 1)}
        print(f"memory: {n} draws x {duration} s -> peak RSS {peak:.0f} MB, wall {wall:.0f} s", flush=True)
        rows.append(row)
    return rows


def processes(out: Path, counts: list[int], draws: int, duration: float, chunk: int) -> list[dict]:
    rows = []
    base = ["--scenario", "2", "--duration", str(duration), "--draws", str(draws), "--chunk", str(chunk), "--force"]
    setups = [("1 process, one device per core", 0)] + [(f"{n} process(es), 1 device each", n) for n in counts]
    for label, n in setups:
        folder = out / f"processes_{n}"
        start = time.perf_counter()
        if n == 0:
            subprocess.run(_command([*base, "--out", str(folder)]), check=True, capture_output=True)
        else:
            port = _free_port()
            env = dict(os.environ, RISE_JAX_CPU_DEVICES="1")
            procs = [subprocess.Popen(_command([*base, "--out", str(folder), "--coordinator", f"127.0.0.1:{port}",
                                                "--num-processes", str(n), "--process-id", str(i)]),
                                      env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
                     for i in range(n)]  # fmt: skip
            for p in procs:
                _, err = p.communicate()
                if p.returncode != 0:
                    raise SystemExit(f"{label}: a process exited {p.returncode}: {err.decode()[-400:]}")
        wall = time.perf_counter() - start
        summary = json.loads((folder / "summary.json").read_text())
        row = {"setup": label, "processes": max(n, 1), "devices": summary["devices"], "draws": draws,
               "draws_per_second": summary["draws_per_second"], "compile_s": summary["compile_time_s"],
               "wall_s": round(wall, 1)}  # fmt: skip
        print(f"processes: {label}: {row['draws_per_second']:.2f} draws/s ({row['devices']} devices), wall {wall:.0f} s",
              flush=True)  # fmt: skip
        rows.append(row)
    reference = rows[0]["draws_per_second"]
    for row in rows:
        row["ratio_to_one_process"] = row["draws_per_second"] / reference
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True)
    p.add_argument("--memory-draws", default="1000,10000,100000")
    p.add_argument("--memory-duration", type=float, default=0.05)
    p.add_argument("--processes", default="1,2,4")
    p.add_argument("--draws", type=int, default=64)
    p.add_argument("--duration", type=float, default=2.0)
    p.add_argument("--chunk", type=int, default=16)
    p.add_argument("--skip-memory", action="store_true")
    p.add_argument("--skip-processes", action="store_true")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"cores": host_core_count(), "command": "python -m experiments.montecarlo_scaling " + " ".join(argv or sys.argv[1:])}
    if not args.skip_memory:
        rows = memory(out, [int(x) for x in args.memory_draws.split(",")], args.memory_duration, 256)
        write_json(out / "memory.json", dict(doc, memory=rows))
    if not args.skip_processes:
        rows = processes(out, [int(x) for x in args.processes.split(",")], args.draws, args.duration, args.chunk)
        write_json(out / "processes.json", dict(doc, processes=rows))
    print(f"-> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
