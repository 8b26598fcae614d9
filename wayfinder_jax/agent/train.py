"""The pure training core (PureJaxRL-shaped): `make_train(config)` builds `init` and `chunk`.

    fns = make_train(config)
    state = fns.init(key, env_params)                          # one seed's RunnerState
    state, metrics = jax.jit(fns.chunk)(env_params, state)     # chunk_iterations iterations
    states = jax.vmap(fns.init, in_axes=(0, None))(keys, env_params)       # several seeds
    states, metrics = jax.jit(jax.vmap(fns.chunk, in_axes=(None, 0)))(env_params, states)

One `chunk` is a `lax.scan` of `chunk_iterations` iterations: every iteration steps all
`num_envs` envs `train_freq` times (epsilon-greedy, curriculum resets, index transitions into
the replay buffer, the hard target copy on SB3's schedule), then makes `gradient_steps` DQN
updates on batches sampled from the buffer. The functions close over everything derived from
the config (network, optimizer, curriculum, schedules); `env_params` (the cache arrays and
the training paths, `env_params.paths`) stays an argument, so jit takes the cache as a
buffer instead of baking it into the program. The host side (data, validation, checkpoints,
the loop) is `experiments.runner`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from wayfinder_jax.agent.curriculum import Curriculum, sample_episodes, schedule_level
from wayfinder_jax.agent.dqn import (
    DQNTrainState,
    create_learner,
    linear_epsilon,
    make_optimizer,
    update_step,
)
from wayfinder_jax.agent.network import QNetwork, init_network
from wayfinder_jax.agent.policy import network_from_config
from wayfinder_jax.agent.replay import (
    ReplayBuffer,
    Transition,
    replay_add,
    replay_init,
    sample_batch,
)
from wayfinder_jax.agent.train_config import TrainConfig
from wayfinder_jax.base.config import NUM_ACTIONS
from wayfinder_jax.base.devices import DATA
from wayfinder_jax.envs.env import (
    EnvParams,
    EnvState,
    WayFinderEnv,
    observe_history,
    reset_to,
    tree_where,
)


@struct.dataclass
class RunnerState:
    """One seed's whole training state (checkpointed as msgpack; leading `(S,)` axes when
    several seeds run together)."""

    learner: DQNTrainState  # step = updates made
    buffer: ReplayBuffer
    env_state: EnvState  # leading axis (num_envs,)
    episode_optimal: jax.Array  # int32 (num_envs,)
    key: jax.Array  # raw uint32 key data (2,)
    env_steps: jax.Array  # int32 ()
    episodes: jax.Array  # int32 ()
    level: jax.Array  # int32 ()
    average: Any = None  # the Polyak average of learner.params (None: average_decay 0)

    def kept_params(self):
        """The parameters validation scores and the policy keeps: the average when the run
        keeps one, else the online parameters."""
        return self.learner.params if self.average is None else self.average


@dataclass(frozen=True)
class TrainFunctions:
    """`make_train`'s result: the pure `init(key, env_params) -> RunnerState` and
    `chunk(env_params, state) -> (state, metrics)`, with the network and optimizer they use."""

    init: Callable
    chunk: Callable
    network: QNetwork
    optimizer: optax.GradientTransformation


def make_network(config: TrainConfig) -> QNetwork:
    """The run's Q-network, built as a policy file's config builds it."""
    return network_from_config(config.to_json(), "TrainConfig")


def make_optimizer_of(config: TrainConfig):
    """The clipped Adam of a run, its step-size decay spanning the run's updates."""
    iterations = max(config.total_timesteps - config.learning_starts, 0) // (
        config.env_steps_per_iteration)
    return make_optimizer(config.learning_rate, config.max_grad_norm,
                          config.final_learning_rate, iterations * config.gradient_steps)


def empty_metrics(levels: int) -> dict:
    """The per-chunk metric sums: episodes and successes per level `(levels,)`, reward,
    the last epsilon, and loss / |td| / Q summed over `n_updates` updates."""
    return {"level_episodes": jnp.zeros(levels, jnp.int32),
            "level_successes": jnp.zeros(levels, jnp.int32),
            "reward": jnp.float32(0), "epsilon": jnp.float32(0), "loss": jnp.float32(0),
            "td": jnp.float32(0), "q": jnp.float32(0), "n_updates": jnp.int32(0)}


def make_train(config: TrainConfig) -> TrainFunctions:
    """The pure `init` and `chunk` of a training run (see the module docstring)."""
    net = make_network(config)
    optimizer = make_optimizer_of(config)
    curriculum = Curriculum(**config.curriculum_kwargs())
    return TrainFunctions(
        init=functools.partial(init_state, config, net, optimizer, curriculum),
        chunk=functools.partial(train_chunk, config, net, curriculum),
        network=net, optimizer=optimizer)


_reset_all = jax.vmap(reset_to, in_axes=(None, 0, 0, 0))
"""`reset_to` over envs: (env_params, start (N,), goal (N, 2), limit (N,))."""
_transition_all = jax.vmap(WayFinderEnv.transition, in_axes=(0, 0, None))
"""`WayFinderEnv.transition` over envs: (env_state (N,), action (N,), env_params)."""


def init_state(config: TrainConfig, net: QNetwork, optimizer, curriculum: Curriculum,
               key: jax.Array, env_params: EnvParams) -> RunnerState:
    """One seed's first state from its `key`: network, empty buffer, every env reset at
    `config.min_level`."""
    k_net, k_reset, k_run = jax.random.split(key, 3)
    params = init_network(k_net, net, config.preset)
    start, goal, limit, optimal = sample_episodes(
        jax.random.split(k_reset, config.num_envs), env_params.paths, config.min_level,
        curriculum, config.step_multiplier)
    return RunnerState(learner=create_learner(net.apply, params, optimizer),
                       buffer=replay_init(config.buffer_size),
                       env_state=_reset_all(env_params, start, goal, limit)[1],
                       episode_optimal=optimal, key=jax.random.key_data(k_run),
                       env_steps=jnp.int32(0), episodes=jnp.int32(0),
                       level=jnp.int32(config.min_level),
                       average=params if config.average_decay > 0 else None)


def train_chunk(config: TrainConfig, net: QNetwork, curriculum: Curriculum,
                env_params: EnvParams, state: RunnerState) -> tuple[RunnerState, dict]:
    """`chunk_iterations` iterations of one seed: each `train_freq` env steps of every env,
    then (past `learning_starts`) `gradient_steps` updates; the metric sums of the chunk
    (`empty_metrics`). With `config.data_devices` D > 1 this runs inside `shard_map` over
    `DATA` (`data_parallel.sharded_chunk`): `state` holds this device's `num_envs / D` envs
    and `buffer_size / D` buffer slots, and the counters, metrics and gradients are summed
    or averaged over the devices."""
    env_step = functools.partial(_env_step, config, net, curriculum, env_params)
    learn = functools.partial(_learn, config, env_params)

    def iteration(carry, _):
        (rs, m), _ = jax.lax.scan(env_step, carry, None, length=config.train_freq)
        learns = rs.env_steps > config.learning_starts
        learner, key_data, m = jax.lax.cond(  # the buffer is read, never passed through
            learns, lambda c: learn(rs.buffer, c), lambda c: c, (rs.learner, rs.key, m))
        average = rs.average
        if average is not None:
            average = jax.lax.cond(learns, functools.partial(
                polyak, config.average_decay), lambda a, _: a, average, learner.params)
        return (rs.replace(learner=learner, key=key_data, average=average), m), None

    (state, m), _ = jax.lax.scan(iteration, (state, empty_metrics(config.max_level + 2)),
                                 None, length=config.chunk_iterations)
    own = ("level_episodes", "level_successes", "reward")  # the rest is the same everywhere
    return state, {**m, **_over_devices(config, jax.lax.psum, {k: m[k] for k in own})}


def polyak(decay: float, average, params):
    """`decay * average + (1 - decay) * params`, leaf by leaf (one Polyak step)."""
    return jax.tree.map(lambda a, p: decay * a + (1.0 - decay) * p, average, params)


def _epsilon(config: TrainConfig, env_steps: jax.Array) -> jax.Array:
    """The exploration rate after `env_steps` steps: 1 before `learning_starts`, then SB3's
    linear schedule."""
    eps = linear_epsilon(env_steps, config.total_timesteps, config.exploration_fraction,
                         config.exploration_initial_eps, config.exploration_final_eps)
    return jnp.where(env_steps < config.learning_starts, 1.0, eps)


def _curriculum_level(curriculum: Curriculum, level: jax.Array,
                      episodes: jax.Array) -> jax.Array:
    """The level new episodes start at: the schedule's after `episodes`, the validated
    `level`, or the larger of the two (`curriculum.mode`)."""
    if curriculum.mode == "schedule":
        return schedule_level(episodes, curriculum)
    if curriculum.mode == "validation":
        return level
    return jnp.maximum(level, schedule_level(episodes, curriculum))


def _env_step(config: TrainConfig, net: QNetwork, curriculum: Curriculum,
              env_params: EnvParams, carry: tuple[RunnerState, dict], _):
    """One epsilon-greedy step of every env: its transitions into the buffer, finished
    episodes reset at the curriculum's level, the target copied on SB3's schedule."""
    rs, m = carry
    n_envs, levels = config.num_envs // config.data_devices, config.max_level + 2
    key, *own = jax.random.split(jax.random.wrap_key_data(rs.key), 4)
    k_act, k_eps, k_reset = _device_keys(config, own)
    es, learner = rs.env_state, rs.learner
    obs = jax.vmap(functools.partial(observe_history, goal_frame=config.goal_frame),
                   in_axes=(None, 0, 0))(env_params, es.history, es.target)
    greedy = jnp.argmax(net.apply(learner.params, obs.depth, obs.vector), -1)
    eps = _epsilon(config, rs.env_steps)
    explore = jax.random.uniform(k_eps, (n_envs,)) < eps
    action = jnp.where(explore, jax.random.randint(k_act, (n_envs,), 0, NUM_ACTIONS),
                       greedy).astype(jnp.int32)
    nxt, reward, terminated, truncated, _ = _transition_all(es, action, env_params)
    trans = Transition(states=jnp.concatenate([nxt.state[:, None], es.history], 1),
                       target=es.target, action=action,
                       reward=reward * config.reward_scale, terminated=terminated)
    done = terminated | truncated
    episodes = rs.episodes + _over_devices(config, jax.lax.psum, done.sum(dtype=jnp.int32))
    level = _curriculum_level(curriculum, rs.level, episodes)
    start, goal, limit, optimal = sample_episodes(
        jax.random.split(k_reset, n_envs), env_params.paths, level, curriculum,
        config.step_multiplier)
    fresh = _reset_all(env_params, start, goal, limit)[1]
    lvl = jnp.clip(rs.episode_optimal, 0, levels - 1)
    m = {**m, "level_episodes": m["level_episodes"].at[lvl].add(done),
         "level_successes": m["level_successes"].at[lvl].add(terminated),
         "reward": m["reward"] + reward.sum(), "epsilon": eps}
    env_steps = rs.env_steps + config.num_envs
    target_every = max(config.target_update_interval // config.num_envs, 1)
    target = jax.lax.cond((env_steps // config.num_envs) % target_every == 0,
                          lambda: learner.params, lambda: learner.target_params)
    rs = rs.replace(learner=learner.replace(target_params=target),
                    env_state=tree_where(done, fresh, nxt), buffer=replay_add(rs.buffer, trans),
                    episode_optimal=jnp.where(done, optimal, rs.episode_optimal),
                    key=jax.random.key_data(key), env_steps=env_steps, episodes=episodes,
                    level=level)
    return (rs, m), None


def _learn(config: TrainConfig, env_params: EnvParams, buffer: ReplayBuffer, carry):
    """`gradient_steps` DQN updates on batches from `buffer`: carry (learner, raw key data,
    metric sums) in and out."""
    def grad_step(carry, _):
        learner, key_data, m = carry
        key, *own = jax.random.split(jax.random.wrap_key_data(key_data), 3)
        k_sample, k_augment = _device_keys(config, own)
        shards = config.data_devices
        batch = sample_batch(k_sample, k_augment, buffer, env_params,
                             config.batch_size // shards, n_step=config.n_step,
                             stride=config.num_envs // shards, gamma=config.gamma,
                             mirror_prob=config.mirror_prob, goal_frame=config.goal_frame,
                             shift_pixels=config.shift_pixels)
        learner, loss, td, q = update_step(learner, batch, DATA if shards > 1 else None)
        m = {**m, "loss": m["loss"] + loss, "td": m["td"] + td, "q": m["q"] + q,
             "n_updates": m["n_updates"] + 1}
        return (learner, jax.random.key_data(key), m), None

    return jax.lax.scan(grad_step, carry, None, length=config.gradient_steps)[0]


def _device_keys(config: TrainConfig, keys: list) -> list:
    """`keys` as this device's own (folded with its index along `DATA`) when the run is
    split over devices; unchanged on one device, so its run is the one-device program's."""
    if config.data_devices == 1:
        return keys
    index = jax.lax.axis_index(DATA)
    return [jax.random.fold_in(k, index) for k in keys]


def _over_devices(config: TrainConfig, reduce, tree):
    """`reduce(tree, DATA)` when the run is split over devices, else `tree`."""
    return tree if config.data_devices == 1 else reduce(tree, DATA)
