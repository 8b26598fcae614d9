"""Stall trigger (paper eqs. 4-5): progress toward the goal over a rolling window.

`stall_progress(d) = d[0] - min(d)`; the trigger fires when at least `n + 1` distances exist
since the last reset and the progress over the last `n + 1` of them is below `epsilon`.
`StallWindow` is the same rule as a fixed-shape state for the closed loop (vmappable); its
`reset` after an accepted waypoint is the whole pause: nothing fires until `n + 1` new
distances have been pushed.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from wayfinder_jax.base.config import DEFAULT_EPSILON_M, DEFAULT_WINDOW


def stall_progress(distances) -> jax.Array:
    """Eq. 4: distance at the start of the window minus the minimum within it. `(T,) -> ()`."""
    d = jnp.asarray(distances, jnp.float32)
    return d[..., 0] - jnp.min(d, axis=-1)


def stall_trigger(distances, n: int = DEFAULT_WINDOW, epsilon: float = DEFAULT_EPSILON_M):
    """Eq. 5 over the distances to the goal since the last reset, oldest first, `(T,)`.

    False while `T < n + 1`; otherwise True when the progress over the last `n + 1` distances
    is below `epsilon`. Returns a bool scalar (a JAX array).
    """
    d = jnp.asarray(distances, jnp.float32)
    if d.shape[-1] < n + 1:
        return jnp.zeros(d.shape[:-1], bool)
    return stall_progress(d[..., -(n + 1):]) < epsilon


@struct.dataclass
class StallWindow:
    """The last `n + 1` distances to the goal (oldest first) and how many were pushed.

    Build with `StallWindow.init(n)`; `push` one distance per step, ask `triggered(epsilon)`,
    and `reset()` after each accepted waypoint. All methods are pure and vmappable, e.g.
    `jax.vmap(StallWindow.push)(windows, d)`.
    """

    distances: jax.Array  # (n + 1,) float32
    count: jax.Array  # () int32, distances pushed since the last reset, saturating at n + 1

    @classmethod
    def init(cls, n: int = DEFAULT_WINDOW, batch_shape: tuple[int, ...] = ()) -> StallWindow:
        return cls(distances=jnp.zeros((*batch_shape, n + 1), jnp.float32),
                   count=jnp.zeros(batch_shape, jnp.int32))

    @property
    def n(self) -> int:
        return self.distances.shape[-1] - 1

    def push(self, distance) -> StallWindow:
        d = jnp.asarray(distance, jnp.float32)
        shifted = jnp.concatenate([self.distances[..., 1:], d[..., None]], axis=-1)
        return self.replace(distances=shifted, count=jnp.minimum(self.count + 1, self.n + 1))

    def reset(self) -> StallWindow:
        return self.replace(distances=jnp.zeros_like(self.distances),
                            count=jnp.zeros_like(self.count))

    def reset_where(self, mask) -> StallWindow:
        """Reset the episodes where `mask` is True (batched closed loop without `lax.cond`)."""
        mask = jnp.asarray(mask, bool)
        return self.replace(distances=jnp.where(mask[..., None], 0.0, self.distances),
                            count=jnp.where(mask, 0, self.count))

    def progress(self) -> jax.Array:
        """Eq. 4 over the window (meaningful once `full()`)."""
        return stall_progress(self.distances)

    def full(self) -> jax.Array:
        return self.count >= self.n + 1

    def triggered(self, epsilon: float = DEFAULT_EPSILON_M) -> jax.Array:
        """Eq. 5: the window is full and its progress is below `epsilon`."""
        return self.full() & (self.progress() < epsilon)
