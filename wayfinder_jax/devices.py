"""Using every CPU core: one JAX CPU device per core, and batches sharded across them.

XLA runs one computation per device on its own thread, so a batch split over two CPU
devices renders on both cores. The `wayfinder` command calls `use_all_cpu_cores()` before
JAX starts; library users choose for themselves (`jax.config.update("jax_num_cpu_devices",
n)` before the first JAX computation).
"""

from __future__ import annotations

import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def use_all_cpu_cores() -> int:
    """Ask for one CPU device per core unless already configured; returns the count asked."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return 0
    try:
        jax.config.update("jax_num_cpu_devices", int(cores or 1))
    except RuntimeError:  # the backend is already running: keep what it has
        return 0
    return int(cores or 1)


def batch_mesh() -> Mesh:
    """The local devices as one mesh axis, "batch"."""
    return Mesh(np.array(jax.local_devices()), ("batch",))


def _sharding(spec: PartitionSpec) -> NamedSharding:
    return NamedSharding(batch_mesh(), spec)


def shard_leading(*arrays):
    """Place arrays split along axis 0 over all local devices (unchanged on one device)."""
    if jax.local_device_count() == 1:
        return arrays
    split = _sharding(PartitionSpec("batch"))
    return tuple(jax.device_put(a, split) for a in arrays)


def shard_tree(tree):
    """Every array of a pytree split along axis 0 over all local devices (scalars are
    replicated; the leading size must be a multiple of the device count)."""
    if jax.local_device_count() == 1:
        return tree
    split, whole = _sharding(PartitionSpec("batch")), _sharding(PartitionSpec())
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, split if a.ndim else whole),
                                  tree)


def replicate(tree):
    """A full copy of every array of a pytree on every local device."""
    if jax.local_device_count() == 1:
        return tree
    whole = _sharding(PartitionSpec())
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, whole), tree)
