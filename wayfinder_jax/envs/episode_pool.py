"""One scheduler for every batched evaluation: `P` episodes through a fixed pool of `B` slots.

    order = queue_order(limit)                # limit int32 (P,): the step limits
    pool = Pool.start(order, slots)
    ...                                       # step every slot; done bool (B,)
    outcomes = pool.scatter(outcomes, done, {"steps": env.time})
    pool, loaded = pool.refill(order, done)   # finished slots take the next episodes

The queue runs the longest step limit first, so the tail of a run is short episodes. A
slot whose episode ends takes the next queued one: a cumulative sum over the finished
slots hands them consecutive queue positions. An empty slot holds episode `P`, so a
per-episode write from it (`scatter`, JAX's `mode="drop"`) is dropped. The one device
loop (`closedloop.rollout`: WayFinder, and the low level's evaluation with the trigger off)
runs on it; deterministic policies make every outcome independent of the schedule.

It compiles one program per episode count and pool size, so its callers pad the episodes to
`padded_count(P)` (a multiple of `PAD_TO`) with copies of episode 0 at step limit 0, which
end at their first step and whose outcomes are not read: runs of nearby sizes (a resumed
run, `--limit`, another map's failures) share one compiled program.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

PAD_TO = 64
"""Episode counts and trajectory lengths are padded to a multiple of this."""


def padded_count(n: int) -> int:
    """`n` rounded up to a multiple of `PAD_TO` (at least `PAD_TO`)."""
    return max(PAD_TO, -(-n // PAD_TO) * PAD_TO)


def pad_episodes(start, goal, limit, size: int):
    """`start` `(P,)`, `goal` `(P, 2)` and `limit` `(P,)` (NumPy) padded to `size` episodes
    with copies of episode 0 at step limit 0 (they end at their first step)."""
    extra = size - len(start)
    return (np.concatenate([start, np.repeat(start[:1], extra, 0)]),
            np.concatenate([goal, np.repeat(goal[:1], extra, 0)]),
            np.concatenate([limit, np.zeros(extra, limit.dtype)]))


def queue_order(limit) -> jax.Array:
    """int32 `(P,)`: queue position -> episode, the longest step limit `limit` `(P,)` first
    (ties in episode order)."""
    return jnp.argsort(-jnp.asarray(limit, jnp.int32), stable=True).astype(jnp.int32)


@struct.dataclass
class Pool:
    """episode int32 `(B,)`: each slot's episode (`size` = empty); next_rank int32 `()`:
    the next queue position to load; size: P, the number of episodes (static)."""

    episode: jax.Array
    next_rank: jax.Array
    size: int = struct.field(pytree_node=False)

    @classmethod
    def start(cls, order, slots: int) -> Pool:
        """A pool of `slots` holding the first episodes of the queue `order` `(P,)`."""
        n = order.shape[0]
        rank = jnp.arange(slots, dtype=jnp.int32)
        return cls(jnp.where(rank < n, order[jnp.clip(rank, 0, n - 1)], n),
                   jnp.int32(min(slots, n)), n)

    @property
    def active(self) -> jax.Array:
        """bool `(B,)`: the slot holds an episode."""
        return self.episode < self.size

    def refill(self, order, done) -> tuple[Pool, jax.Array]:
        """Finished slots (`done` bool `(B,)`) take the next episodes of the queue `order`;
        returns the pool and `loaded` bool `(B,)`, the slots that took one (the others of
        `done` are empty now)."""
        n = self.size
        rank = self.next_rank + jnp.cumsum(done, dtype=jnp.int32) - 1
        loaded = done & (rank < n)
        episode = jnp.where(loaded, order[jnp.clip(rank, 0, n - 1)],
                            jnp.where(done, n, self.episode))
        return self.replace(episode=episode,
                            next_rank=self.next_rank + done.sum(dtype=jnp.int32)), loaded

    def scatter(self, outcomes, where, values):
        """`outcomes` (a pytree of `(P, ...)` arrays) with `values` (the same structure,
        `(B, ...)`) written at the episodes of the slots `where` bool `(B,)`."""
        at = jnp.where(where, self.episode, self.size)
        return jax.tree_util.tree_map(lambda a, v: a.at[at].set(v, mode="drop"), outcomes,
                                      values)
