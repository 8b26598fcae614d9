"""A fixed-capacity circular replay buffer of state indices (never images).

A transition stores the tau + 1 = 4 newest-first state indices `[s_t, s_tm1, s_tm2, s_tm3]`
(-1 = no frame): the history of s_tm1 is `states[1:]` and that of s_t is `states[:-1]`,
because a step only shifts the history. Observations are gathered from the grid cache at
sample time (`gather`).

Bytes per transition: states 4 x int32 (16) + target 2 x float32 (8) + action uint8 (1) +
reward float32 (4) + terminated bool (1) = 30 bytes, so 1,000,000 transitions take 30 MB
(the released buffer of 144 x 256 images took ~100 GB).

    buffer = replay_init(capacity)
    buffer = replay_add(buffer, batch)        # batch: Transition with leading axis (n,)
    batch = replay_sample(key, buffer, 32)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from wayfinder_jax.config import HISTORY_LEN
from wayfinder_jax.env import EnvParams, Observation, observe

BYTES_PER_TRANSITION = 4 * (HISTORY_LEN + 1) + 8 + 1 + 4 + 1


@struct.dataclass
class Transition:
    """states: int32 `(tau + 1,)` newest first; target: float32 `(2,)`; action: uint8 ();
    reward: float32 (); terminated: bool () (leading batch axes allowed)."""

    states: jax.Array
    target: jax.Array
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array

    @property
    def history_tm1(self):
        return self.states[..., 1:]

    @property
    def history_t(self):
        return self.states[..., :-1]


@struct.dataclass
class ReplayBuffer:
    """data: Transition with leading axis `(capacity,)`; pos: next write slot; size: filled."""

    data: Transition
    pos: jax.Array
    size: jax.Array

    @property
    def capacity(self) -> int:
        return int(self.data.action.shape[0])


def empty_transition(shape=()) -> Transition:
    return Transition(states=jnp.full((*shape, HISTORY_LEN + 1), -1, jnp.int32),
                      target=jnp.zeros((*shape, 2), jnp.float32),
                      action=jnp.zeros(shape, jnp.uint8),
                      reward=jnp.zeros(shape, jnp.float32),
                      terminated=jnp.zeros(shape, bool))


def replay_init(capacity: int) -> ReplayBuffer:
    if capacity < 1:
        raise ValueError(f"replay capacity must be >= 1, got {capacity}")
    return ReplayBuffer(empty_transition((capacity,)), jnp.int32(0), jnp.int32(0))


def replay_add(buffer: ReplayBuffer, batch: Transition) -> ReplayBuffer:
    """Write `n` transitions (leading axis) at `pos`, wrapping around; oldest are overwritten.

    n must not exceed the capacity.
    """
    cap = buffer.capacity
    n = batch.action.shape[0]
    if n > cap:
        raise ValueError(f"cannot add {n} transitions to a buffer of capacity {cap}")
    idx = (buffer.pos + jnp.arange(n, dtype=jnp.int32)) % cap
    batch = batch.replace(action=batch.action.astype(jnp.uint8))
    data = jax.tree_util.tree_map(lambda d, b: d.at[idx].set(b.astype(d.dtype)), buffer.data,
                                  batch)
    return ReplayBuffer(data, (buffer.pos + n) % cap, jnp.minimum(buffer.size + n, cap))


def replay_sample(key, buffer: ReplayBuffer, batch_size: int) -> Transition:
    """Uniformly sample `batch_size` stored transitions (with replacement); size must be > 0."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree_util.tree_map(lambda d: d[idx], buffer.data)


def gather(params: EnvParams, batch: Transition) -> tuple[Observation, Observation]:
    """Observations `(B, tau, H, W)` / `(B, 12)` of s_tm1 and s_t, gathered from the cache."""
    obs = jax.vmap(observe, in_axes=(None, 0, 0))
    return obs(params, batch.history_tm1, batch.target), obs(params, batch.history_t,
                                                            batch.target)
