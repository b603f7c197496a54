"""Where batches of draws run: one JAX device per CPU core, and the draw axis split over them.

XLA:CPU executes one program on about one core: a vmapped batch of 256 closed-loop
rollouts keeps a 2-core machine at 1.1 cores busy. Splitting the host into one JAX CPU
device per core (``jax_num_cpu_devices``) and sharding the draw axis over a 1-D mesh of
those devices runs the shards side by side; every lane of a vmapped batch is independent,
so the statuses are identical and the metrics agree to about 1e-12 relative (XLA may
fuse a shard's arithmetic differently from the whole batch's, so not bit for bit). Measured on the 2-core CI machine, batch 256,
f32 closed-loop RISE: 9.1e4 -> 2.1e5 steps/s (``experiments/bench.py``).

``use_cpu_cores()`` must run before JAX initialises its backends (before the first
array is made or function compiled); our command-line entry points call it first thing.
On a machine with a GPU the default devices are the GPUs and this changes nothing.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from jax.sharding import Mesh

# JAX and numpy are imported where they are used: the command line reads the device
# settings before it parses its flags, and ``rise-jax --help`` loads no numerical library.

AXIS = "draws"
ENV_OVERRIDE = "RISE_JAX_CPU_DEVICES"  # e.g. 1 to keep JAX's single CPU device


def host_core_count() -> int:
    """Cores this process may run on (respects taskset/cgroup affinity where the OS reports it)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def use_cpu_cores(count: int | None = None) -> int:
    """Ask JAX for ``count`` CPU devices (default: one per core, or $RISE_JAX_CPU_DEVICES).

    Leaves an explicit user choice alone (``jax_num_cpu_devices`` already set, or
    ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS``), and does nothing once
    the backends are initialised. Returns the number of CPU devices requested, or 0 when
    it changed nothing.
    """
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return 0
    import jax

    if jax.config.jax_num_cpu_devices != -1:
        return 0
    if count is None:
        override = os.environ.get(ENV_OVERRIDE, "").strip()
        if override:  # unset and empty (a script that sets it conditionally) mean the default
            if not override.strip().isdigit() or int(override) < 1:
                raise ValueError(f"${ENV_OVERRIDE} must be a positive integer, got {override!r}")
            count = int(override)
        else:
            count = host_core_count()
    try:
        jax.config.update("jax_num_cpu_devices", int(count))
    except RuntimeError:  # backends already initialised: too late, keep what is there
        return 0
    return int(count)


def device_count_warning(requested: int) -> str | None:
    """A line for a CPU device count above the core count (each batch is padded to the device
    count, and the extra devices share the cores: more work, no more speed), or None."""
    cores = host_core_count()
    if requested > cores:
        return (
            f"${ENV_OVERRIDE}={requested} asks for more CPU devices than the {cores} core(s) this process may use: "
            f"every batch is padded to a multiple of {requested} draws and runs slower; use at most {cores}"
        )
    return None


def draw_mesh(devices=None) -> Mesh:
    """A 1-D mesh with axis ``"draws"`` over ``devices`` (default: every global device)."""
    import jax
    import numpy as np
    from jax.sharding import Mesh

    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), (AXIS,))
