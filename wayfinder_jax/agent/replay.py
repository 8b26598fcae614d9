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
    batch = replay_sample_nstep(key, buffer, 32, n_step=3, stride=num_envs, gamma=0.95)
    batch = sample_batch(key, augment_key, buffer, env_params, 32, n_step=3,
                         stride=num_envs, gamma=0.95, mirror_prob=0.5)  # observations
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from wayfinder_jax.agent.mirror import mirror_where
from wayfinder_jax.agent.shift import random_shift
from wayfinder_jax.base.config import HISTORY_LEN
from wayfinder_jax.envs.env import NO_FRAME, EnvParams, Observation, observe_history, to_goal_frame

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


def sample_slots(key, buffer: ReplayBuffer, batch_size: int) -> jax.Array:
    """int32 `(batch_size,)` filled slots drawn uniformly with replacement."""
    return jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))


def replay_sample(key, buffer: ReplayBuffer, batch_size: int) -> Transition:
    """Uniformly sample `batch_size` stored transitions (with replacement); size must be > 0."""
    idx = sample_slots(key, buffer, batch_size)
    return jax.tree_util.tree_map(lambda d: d[idx], buffer.data)


@struct.dataclass
class NStepBatch:
    """Sampled transitions with their n-step returns. history_tm1 / history_t: int32
    `(B, tau)` newest first (s_t is the state after the last step included); target `(B, 2)`;
    action `(B,)`; reward: sum of gamma^k r_k over the m <= n steps included `(B,)`; discount:
    gamma^m (1 - terminated of the last step) `(B,)`."""

    history_tm1: jax.Array
    history_t: jax.Array
    target: jax.Array
    action: jax.Array
    reward: jax.Array
    discount: jax.Array


def replay_sample_nstep(key, buffer: ReplayBuffer, batch_size: int, n_step: int, stride: int,
                        gamma: float) -> NStepBatch:
    """`replay_sample`, each transition extended by up to n_step - 1 later steps of its env.

    The buffer is written `stride` (= num_envs) transitions per vectorized env step, so the
    k-th later step of the env of slot i sits at slot i + k x stride. A step is included
    while it has been written after slot i and is not the first step of an episode
    (`states[2]` is "no frame" only there), so the return stops at termination and at
    truncation (which then bootstraps). n_step = 1 gives the one-step targets.
    """
    cap = buffer.capacity
    idx = sample_slots(key, buffer, batch_size)
    ks = jnp.arange(n_step, dtype=jnp.int32)
    seq = jax.tree_util.tree_map(lambda d: d[(idx[:, None] + stride * ks) % cap], buffer.data)
    written_after = (buffer.pos - 1 - idx) % cap  # (B,)
    same_episode = (ks == 0) | (seq.states[..., 2] != NO_FRAME)
    included = jnp.cumprod(same_episode & (stride * ks <= written_after[:, None]), axis=1)
    steps = included.sum(1)  # (B,) >= 1
    powers = gamma ** ks.astype(jnp.float32)
    last = jax.tree_util.tree_map(lambda d: jnp.take_along_axis(
        d, (steps - 1).reshape((-1,) + (1,) * (d.ndim - 1)), 1)[:, 0], seq)
    return NStepBatch(
        history_tm1=seq.states[:, 0, 1:], history_t=last.states[:, :-1],
        target=seq.target[:, 0], action=seq.action[:, 0],
        reward=(included * powers * seq.reward).sum(1),
        discount=gamma ** steps.astype(jnp.float32) * (1.0 - last.terminated.astype(
            jnp.float32)))


def gather(params: EnvParams, batch: Transition | NStepBatch) -> tuple[Observation,
                                                                      Observation]:
    """Observations `(B, tau, H, W)` / `(B, 12)` of s_tm1 and s_t, gathered from the cache."""
    obs = jax.vmap(observe_history, in_axes=(None, 0, 0))
    return obs(params, batch.history_tm1, batch.target), obs(params, batch.history_t,
                                                            batch.target)


@struct.dataclass
class ObservedBatch:
    """What one DQN update reads: observations of s_tm1 and s_t (`(B, tau, H, W)` depth,
    `(B, 12)` vector), action int32 `(B,)`, reward `(B,)` and bootstrap discount `(B,)`."""

    obs_tm1: Observation
    action: jax.Array
    reward: jax.Array
    discount: jax.Array
    obs_t: Observation


def sample_batch(key, augment_key, buffer: ReplayBuffer, env_params: EnvParams,
                 batch_size: int, *, n_step: int, stride: int, gamma: float,
                 mirror_prob: float, goal_frame: str = "world",
                 shift_pixels: int = 0) -> ObservedBatch:
    """Sample `batch_size` transitions with `key` (n-step returns when `n_step > 1`), gather
    their observations from the cache and, with `augment_key`, mirror each with probability
    `mirror_prob` across the heading axis (both observations and the action; 0 = no
    augmentation, as SB3); the vectors are then put in `goal_frame` (the mirror reflects the
    world bearing, so it acts before the frame change, as `observe_history` would make them).
    `shift_pixels` > 0 then moves each observation's frames by up to that many pixels
    (`shift.random_shift`, DrQ; the two observations of a transition independently)."""
    if n_step == 1:
        batch = replay_sample(key, buffer, batch_size)
        discount = gamma * (1.0 - batch.terminated.astype(jnp.float32))
    else:
        batch = replay_sample_nstep(key, buffer, batch_size, n_step, stride, gamma)
        discount = batch.discount
    obs_tm1, obs_t = gather(env_params, batch)
    action = batch.action.astype(jnp.int32)
    if mirror_prob:
        mirror = jax.random.bernoulli(jax.random.fold_in(augment_key, 1), mirror_prob,
                                      (batch_size,))
        obs_tm1, action = mirror_where(mirror, obs_tm1, action)
        obs_t, _ = mirror_where(mirror, obs_t, action)
    if shift_pixels:
        obs_tm1, obs_t = (o.replace(depth=random_shift(jax.random.fold_in(augment_key, 2 + i),
                                                       o.depth, shift_pixels))
                          for i, o in enumerate((obs_tm1, obs_t)))
    obs_tm1, obs_t = (o.replace(vector=to_goal_frame(o.vector, goal_frame))
                      for o in (obs_tm1, obs_t))
    return ObservedBatch(obs_tm1=obs_tm1, action=action, reward=batch.reward,
                         discount=discount, obs_t=obs_t)
