"""The device path set: episodes sorted by difficulty, and the jitted samplers that draw them.

    paths = records.to_pathset(grid)                      # `records.PathRecords` -> `PathSet`
    start, goal, limit = sample_path(key, paths, 4.0)     # pure, vmappable over keys

`step_limit` is the one ceil(multiplier x optimal) rule, for JAX and NumPy callers alike.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class PathSet:
    """Episodes to sample, sorted by difficulty.

    start: int32 `(P,)` state indices; goal: float32 `(P, 2)`; optimal: int32 `(P,)`;
    level_offsets: int32 `(L + 2,)`, paths of optimal count `l` are
    `[level_offsets[l], level_offsets[l + 1])` for l in [0, L].
    """

    start: jax.Array
    goal: jax.Array
    optimal: jax.Array
    level_offsets: jax.Array

    @property
    def size(self) -> int:
        return int(self.start.shape[0])


def level_offsets(optimal: np.ndarray) -> np.ndarray:
    """int32 `(max + 2,)` `PathSet.level_offsets` of optimal counts sorted ascending."""
    return np.searchsorted(optimal, np.arange(optimal.max() + 2)).astype(np.int32)


def sample_path(key, paths: PathSet, multiplier: float):
    """Uniformly draw `(start_state, goal_xy, step_limit)`; pure and vmappable over keys."""
    i = jax.random.randint(key, (), 0, paths.start.shape[0])
    return paths.start[i], paths.goal[i], step_limit(paths.optimal[i], multiplier)


def sample_path_at_level(key, paths: PathSet, level, multiplier: float):
    """Draw uniformly among paths of optimal count `level` (an empty level falls back to all)."""
    level = jnp.clip(level, 0, paths.level_offsets.shape[0] - 2)
    lo, hi = paths.level_offsets[level], paths.level_offsets[level + 1]
    i_level = lo + jax.random.randint(key, (), 0, jnp.maximum(hi - lo, 1))
    i_any = jax.random.randint(key, (), 0, paths.start.shape[0])
    i = jnp.where(hi > lo, i_level, i_any)
    return paths.start[i], paths.goal[i], step_limit(paths.optimal[i], multiplier)


def step_limit(optimal, multiplier):
    """The released step limit ceil(multiplier x optimal), int32: a JAX array for JAX input
    (traced or not), else a NumPy array, or an int for a Python number."""
    if isinstance(optimal, jax.Array) or isinstance(multiplier, jax.Array):
        return jnp.ceil(multiplier * jnp.asarray(optimal, jnp.float32)).astype(jnp.int32)
    limit = np.ceil(multiplier * np.asarray(optimal, np.float64)).astype(np.int32)
    return int(limit) if limit.ndim == 0 else limit
