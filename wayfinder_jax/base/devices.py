"""Using every core: one JAX CPU device per core, one mesh axis `DATA` over the devices, and
batches sharded along it.

XLA runs one computation per device on its own thread, so a batch split over two CPU
devices runs on both cores. The `wayfinder` command calls `use_cpu_devices(n)` before JAX
starts (`--devices N`; default one per core); library users choose for themselves
(`jax.config.update("jax_num_cpu_devices", n)` before the first JAX computation). On GPUs
the devices are the GPUs and the count is not set here.
"""

from __future__ import annotations

import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

DATA = "data"  # the one mesh axis: episodes, envs, replay samples are split along it


def cpu_cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def use_cpu_devices(count: int | None = None) -> int:
    """Ask for `count` CPU devices (default one per core) unless XLA_FLAGS already sets a
    count or JAX has started; returns the count asked (0: left as it was)."""
    if count is not None and count < 1:
        raise ValueError(f"--devices {count}: at least 1")
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return 0
    count = int(count or cpu_cores() or 1)
    try:
        jax.config.update("jax_num_cpu_devices", count)
    except RuntimeError:  # the backend is already running: keep what it has
        return 0
    return count


def data_mesh(devices=None) -> Mesh:
    """`devices` (default: this process's) as the one mesh axis `DATA`; pass `jax.devices()`
    for the mesh over every process."""
    return Mesh(np.array(jax.local_devices() if devices is None else devices), (DATA,))


def _sharding(spec: PartitionSpec) -> NamedSharding:
    return NamedSharding(data_mesh(), spec)


def shard_leading(*arrays):
    """Place arrays split along axis 0 over all local devices (unchanged on one device)."""
    if jax.local_device_count() == 1:
        return arrays
    split = _sharding(PartitionSpec(DATA))
    return tuple(jax.device_put(a, split) for a in arrays)


def shard_tree(tree):
    """Every array of a pytree split along axis 0 over all local devices (scalars are
    replicated; the leading size must be a multiple of the device count)."""
    if jax.local_device_count() == 1:
        return tree
    split, whole = _sharding(PartitionSpec(DATA)), _sharding(PartitionSpec())
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, split if a.ndim else whole),
                                  tree)


def replicate(tree):
    """A full copy of every array of a pytree on every local device."""
    if jax.local_device_count() == 1:
        return tree
    whole = _sharding(PartitionSpec())
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, whole), tree)
