"""The one batch engine: how a batch of draws is placed on the devices and how it comes back.

Monte Carlo (:mod:`rise_jax.batch.montecarlo`) and the tuner (``tuning.tuner``: forward,
gradient, held-out and validation batches) run every batch the same way:

    placement = Placement(mesh)              1-D mesh, axis "draws" (default: every global device)
    draws     = placement.split(tree)        leading (draw) axis split over the mesh
    shared    = placement.replicate(tree)    gains, nominal parameters, reference: on every device
    results   = jitted(draws, shared, ...)   one compiled program; each device runs its shard
    host      = placement.gather(results)    numpy, the whole batch, in every process

Every input is made with ``jax.make_array_from_callback`` and every result gathered with
``multihost_utils.process_allgather`` when there are several processes, so the same code
runs on one CPU device, on one device per core, on a GPU, and over the processes of
``jax.distributed`` (:mod:`rise_jax.batch.processes`). A draw's values depend on (key,
index) only (:mod:`rise_jax.batch.uncertainty`), never on where it runs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from rise_jax.batch.devices import AXIS, draw_mesh


class Placement:
    """Where the batches of one run live: the draw mesh and its two shardings."""

    def __init__(self, mesh: Mesh | None = None):
        self.mesh = draw_mesh() if mesh is None else mesh
        self.split_sharding = NamedSharding(self.mesh, PartitionSpec(AXIS))
        self.replicated = NamedSharding(self.mesh, PartitionSpec())

    @property
    def n_devices(self) -> int:
        return int(self.mesh.devices.size)

    def divides(self, tree) -> bool:
        """Every leaf has a leading axis that splits evenly over the mesh."""
        leaves = jax.tree.leaves(tree)
        return bool(leaves) and all(np.ndim(x) > 0 and np.shape(x)[0] % self.n_devices == 0 for x in leaves)

    def split(self, tree, dtype=None):
        """``tree``'s leaves split along axis 0 over the mesh (floats cast to ``dtype`` when given)."""
        return jax.tree.map(lambda x: to_global(x, self.split_sharding, dtype), tree)

    def replicate(self, tree, dtype=None):
        """``tree``'s leaves on every device of the mesh (floats cast to ``dtype`` when given)."""
        return jax.tree.map(lambda x: to_global(x, self.replicated, dtype), tree)

    @staticmethod
    def gather(tree):
        """Results -> numpy arrays of the whole batch, in every process."""
        return gather(tree)


def shard_draws(tree, mesh: Mesh | None = None):
    """``tree``'s leaves split along axis 0 over ``mesh`` (default: every device).

    When the leading size is not a multiple of the mesh size (or there is one device) the
    tree is returned as it is (one device runs it), so callers need not pad.
    """
    placement = Placement(mesh)
    if placement.n_devices == 1 or not placement.divides(tree):
        return tree
    return placement.split(tree)


def to_global(x, sharding, dtype=None):
    """A global ``jax.Array`` with ``sharding`` (floats cast to ``dtype``); multi-process safe.

    An array already placed so (and of that dtype) is returned as it is; typed PRNG keys
    (which have no numpy form) travel as their raw data and are wrapped again.
    """
    if isinstance(x, jax.Array):
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            if x.sharding == sharding:
                return x
            data, impl = key_parts(x)
            return jax.random.wrap_key_data(to_global(data, sharding), impl=impl)
        if x.sharding == sharding and (dtype is None or x.dtype == dtype or not jnp.issubdtype(x.dtype, jnp.floating)):
            return x
    x = np.asarray(x)
    if dtype is not None and np.issubdtype(x.dtype, np.floating):
        x = x.astype(dtype)
    return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


def gather(tree):
    """Global arrays -> numpy arrays of their whole value, in every process."""
    if jax.process_count() == 1:
        return jax.tree.map(np.asarray, tree)
    return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))


def key_parts(key):
    """(raw key data, impl or None): typed keys travel through jit as their uint32 data."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        return np.asarray(jax.random.key_data(key)), jax.random.key_impl(key)
    return np.asarray(key), None
