"""Several processes, one run: JAX's distributed runtime (``jax.distributed``) on CPUs or accelerators.

Every process runs the same command. :func:`start_processes` joins them before JAX makes
its devices: afterwards ``jax.devices()`` lists the devices of every process, and the
draw mesh of :mod:`rise_jax.batch.montecarlo` splits each chunk over all of them (each
process computes its own shard; the results are gathered to every process). CPU
processes exchange data through JAX's CPU collectives (gloo).

Which process is which comes from the flags (``coordinator``, ``num_processes``,
``process_id``), or from the cluster scheduler when ``auto`` is set (SLURM and the
other environments ``jax.distributed.initialize`` detects).

**A process that dies.** The coordination service notices the missing heartbeats after
``heartbeat_s`` and ends every other process with JAX's own fatal message ("Terminating
process because the JAX distributed service detected fatal errors"; exit status 134).
A process that never joins makes the others fail after ``timeout_s``.
"""

from __future__ import annotations

import re

# JAX is imported where it is used, as in rise_jax.batch.devices: the command line reads these
# settings before it parses its flags, and ``rise-jax --help`` loads no numerical library.

DEFAULT_TIMEOUT_S = 120  # waiting for every process to join
DEFAULT_HEARTBEAT_S = 30  # a process silent this long counts as dead

_ADDRESS = re.compile(r"^\[?[A-Za-z0-9_.:-]+\]?:(\d{1,5})$")


def check_processes(coordinator=None, num_processes=None, process_id=None, auto: bool = False) -> bool:
    """ValueError unless the flags name one valid setup; returns whether several processes are asked for."""
    given = [x is not None for x in (coordinator, num_processes, process_id)]
    if auto and any(given):
        raise ValueError("--cluster detects the processes from the scheduler; give it alone, without "
                         "--coordinator, --num-processes or --process-id")  # fmt: skip
    if auto:
        return True
    if not any(given):
        return False
    if not all(given):
        raise ValueError("several processes need all three of --coordinator HOST:PORT, --num-processes N and "
                         "--process-id I (or --cluster to read them from the scheduler)")  # fmt: skip
    match = _ADDRESS.match(str(coordinator))
    if not match or not 0 < int(match.group(1)) < 65536:
        raise ValueError(f"--coordinator {coordinator!r} must be HOST:PORT with a port in 1..65535, e.g. "
                         "127.0.0.1:12345")  # fmt: skip
    if num_processes < 1:
        raise ValueError(f"--num-processes must be >= 1, got {num_processes}")
    if not 0 <= process_id < num_processes:
        raise ValueError(f"--process-id must be in 0 .. {num_processes - 1} for --num-processes {num_processes}, "
                         f"got {process_id}")  # fmt: skip
    return True


def start_processes(coordinator=None, num_processes=None, process_id=None, auto: bool = False,
                    timeout_s: int = DEFAULT_TIMEOUT_S, heartbeat_s: int = DEFAULT_HEARTBEAT_S) -> bool:  # fmt: skip
    """Join this process to the others (before any JAX computation); False when one process was asked for.

    Raises ValueError for flags that name no valid setup, and RuntimeError with one line
    when the processes do not all join within ``timeout_s``.
    """
    if not check_processes(coordinator, num_processes, process_id, auto):
        return False
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    where = {} if auto else {"coordinator_address": coordinator, "num_processes": num_processes,
                             "process_id": process_id}  # fmt: skip
    try:
        jax.distributed.initialize(**where, initialization_timeout=int(timeout_s), heartbeat_timeout_seconds=int(heartbeat_s))
    except (RuntimeError, ValueError) as exc:  # JaxRuntimeError is a RuntimeError
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise RuntimeError(
            f"the processes did not all join within {timeout_s} s ({first[:200]}); start every process with the "
            "same --coordinator and --num-processes and a distinct --process-id"
        ) from None
    return True


def is_writer() -> bool:
    """This process writes the run's files (process 0; the only process of a one-process run)."""
    import jax

    return jax.process_index() == 0
