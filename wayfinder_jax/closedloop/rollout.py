"""The device half of the closed loop: many WayFinder episodes stepped together under jit.

A fixed pool of `B` slots runs episodes from a queue (hardest first). Each loop iteration,
every slot that is running and not waiting for an answer:

1. acts with the low-level policy (`agent.lowlevel.low_level_actions`: the DQN's argmax or
   the greedy rule) and takes the environment transition;
2. writes its new state into the episode's trajectory;
3. ends on the goal (success) or the step limit L (failure), or, flying to a waypoint and
   within 4 m of it, switches the target back to the goal (history cleared, window reset);
4. pushes its distance to the goal into the stall window; a trigger (eq. 5) with queries
   left freezes the slot (`waiting`) until the host answers;
5. with a partially observed map, ray-traces its new depth frame into its global map.

A finished slot takes the next queued episode (`episode_pool.Pool`). The same loop with
the trigger statically off (`LOW_LEVEL`, `fly_low_level`) is the low level's evaluation:
steps 1-3 only, no slot ever waits, and its compiled program holds no window or ray tracing.
`advance` returns to the host once `query_batch` slots wait, or no slot can move.
`apply_answers` switches accepted slots to their waypoint (history cleared, window reset:
the pause) and unfreezes every slot. Waiting costs an episode no steps, and each episode's
trajectory depends only on its own answers, so the result does not depend on the number of
slots or devices.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.sharding import PartitionSpec

try:
    from jax import shard_map
except ImportError:  # jax < 0.7
    from jax.experimental.shard_map import shard_map

from wayfinder_jax.agent.lowlevel import LowLevel, low_level_actions
from wayfinder_jax.base.config import Camera, get_preset
from wayfinder_jax.base.devices import DATA, data_mesh
from wayfinder_jax.envs.env import (
    EnvParams,
    EnvState,
    WayFinderEnv,
    fresh_history,
    pose,
    tree_where,
)
from wayfinder_jax.envs.episode_pool import Pool, padded_count, queue_order
from wayfinder_jax.highlevel.raytrace import UNKNOWN, raytrace_grid_update
from wayfinder_jax.highlevel.trigger import StallWindow

NO_STATE = -1
EVENT_NONE, EVENT_TRIGGER, EVENT_WAYPOINT_REACHED = 0, 1, 2


@struct.dataclass
class Episodes:
    """The episodes to run. start int32 `(P,)`; goal float32 `(P, 2)`; limit int32 `(P,)`
    step limits; order int32 `(P,)` the queue (`episode_pool.queue_order`)."""

    start: jax.Array
    goal: jax.Array
    limit: jax.Array
    order: jax.Array

    @classmethod
    def make(cls, start, goal, limit) -> Episodes:
        limit = jnp.asarray(limit, jnp.int32)
        return cls(jnp.asarray(start, jnp.int32), jnp.asarray(goal, jnp.float32), limit,
                   queue_order(limit))

    @property
    def size(self) -> int:
        return int(self.start.shape[0])


@struct.dataclass
class Slots:
    """`B` running episodes. env, window: batched `(B,)`; global_map int8 `(B, NX, NY)`
    (`(B, 1, 1)` when the map is fully observed); pool: which episode each slot runs
    (`episode_pool.Pool`); waiting, on_waypoint bool `(B,)`; queries_left int32
    `(B,)`."""

    env: EnvState
    window: StallWindow
    global_map: jax.Array
    pool: Pool
    waiting: jax.Array
    on_waypoint: jax.Array
    queries_left: jax.Array


@struct.dataclass
class Outcomes:
    """Per episode `(P,)`: done, success; steps int32; final_distance float32 metres;
    trajectory int32 `(P, T + 1)` state after each step (index 0 = start, -1 = none);
    events int8 `(P, T + 1)` what happened at that step (1 trigger, 2 waypoint reached)."""

    done: jax.Array
    success: jax.Array
    steps: jax.Array
    final_distance: jax.Array
    trajectory: jax.Array
    events: jax.Array


@dataclass(frozen=True)
class LoopStatics:
    """Static (hashable) settings of the device loop, derived from the run's settings by
    `LoopStatics.of`. map_shape None = no ray-traced map (the fully observed variant).
    trigger False = the low level alone (`LOW_LEVEL`): the compiled loop holds no stall
    window, trigger or event work, and no slot ever waits."""

    camera: Camera | None
    map_origin: tuple[int, int]
    map_shape: tuple[int, int] | None
    window: int
    epsilon_m: float
    max_queries: int
    query_batch: int
    trigger: bool = True

    @classmethod
    def of(cls, config, grid) -> LoopStatics:
        """The loop's statics for the `WayFinderConfig` `config` on `grid`: the camera, the
        map's origin and (partially observed only) its shape, the trigger's settings."""
        region = grid.region
        return cls(camera=get_preset(grid.preset).camera, map_origin=region.origin,
                   map_shape=region.shape if config.effective_observed == "partial" else None,
                   window=config.window, epsilon_m=config.epsilon_m,
                   max_queries=config.max_queries, query_batch=config.query_batch)


LOW_LEVEL = LoopStatics(camera=None, map_origin=(0, 0), map_shape=None, window=1,
                        epsilon_m=0.0, max_queries=0, query_batch=1, trigger=False)
"""The loop with the trigger off: every episode flown by the low level to its end."""


def _distance_to_goal(env_params: EnvParams, env: EnvState) -> jax.Array:
    return jnp.linalg.norm(env_params.state_xy[env.state] - env.goal, axis=-1)


def _raytrace(statics: LoopStatics, env_params: EnvParams, maps, env: EnvState, sees):
    """Each slot's map `(B, NX, NY)` with its current frame written in where `sees` `(B,)`;
    elsewhere the map is left as it is: the frame is replaced by NaN depths, which mark no
    cell (`raytrace.column_obstacles`), so no whole-map select is needed."""
    poses = jax.vmap(pose, in_axes=(None, 0))(env_params, env)
    depth = env_params.depth[env.state].astype(jnp.float32)  # uint8 -> float32: exact
    depth = jnp.where(sees[:, None, None], depth, jnp.nan)
    return jax.vmap(raytrace_grid_update, in_axes=(0, 0, 0, None, None))(
        maps, depth, poses, statics.camera, statics.map_origin)


def _forget(maps, where):
    """`maps` `(B, NX, NY)` with the slots `where` `(B,)` all unknown again: each device
    writes a blank map into its own such slots, one at a time (a scatter over the batch
    would build a `(B, NX, NY)` block of updates every step)."""
    def local(m, w):
        slots = jnp.nonzero(w, size=w.shape[0], fill_value=0)[0]
        blank = jnp.full((1, *m.shape[1:]), UNKNOWN, jnp.int8)
        return jax.lax.fori_loop(0, w.sum(), lambda k, m: jax.lax.dynamic_update_slice(
            m, blank, (slots[k], 0, 0)), m)

    batch = PartitionSpec(DATA)
    return shard_map(local, mesh=data_mesh(), in_specs=(batch, batch),
                     out_specs=batch)(maps, where)


def _load(env_params: EnvParams, episodes: Episodes, episode):
    """Fresh env states `(B,)` of `episode` int32 `(B,)` (clipped: an empty slot's is
    ignored)."""
    ep = jnp.clip(episode, 0, episodes.size - 1)
    return jax.vmap(WayFinderEnv.reset_to, in_axes=(None, 0, 0, 0))(
        env_params, episodes.start[ep], episodes.goal[ep], episodes.limit[ep])[1]


def init_loop(statics: LoopStatics, env_params: EnvParams, episodes: Episodes, slots: int):
    """Slots holding the first `slots` queued episodes, and empty outcomes (one compiled
    program: run op by op, its few hundred operations would each compile on their own)."""
    horizon = padded_count(int(np.max(np.asarray(episodes.limit))) + 1)  # nearby limits
    return _init_loop(statics, env_params, episodes, slots, horizon)       # share a program


@partial(jax.jit, static_argnames=("statics", "slots", "horizon"))
def _init_loop(statics: LoopStatics, env_params: EnvParams, episodes: Episodes, slots: int,
               horizon: int):
    n = episodes.size
    pool = Pool.start(episodes.order, slots)
    env = _load(env_params, episodes, pool.episode)
    window = StallWindow.init(statics.window, (slots,)).push(_distance_to_goal(env_params, env))
    shape = statics.map_shape or (1, 1)
    maps = jnp.full((slots, *shape), UNKNOWN, jnp.int8)
    if statics.map_shape is not None:
        maps = _raytrace(statics, env_params, maps, env, pool.active)
    out = Outcomes(done=jnp.zeros(n, bool), success=jnp.zeros(n, bool),
                   steps=jnp.zeros(n, jnp.int32), final_distance=jnp.zeros(n, jnp.float32),
                   trajectory=jnp.full((n, horizon), NO_STATE, jnp.int32)
                   .at[pool.episode, 0].set(env.state, mode="drop"),
                   events=jnp.zeros((n, horizon), jnp.int8))
    zeros = jnp.zeros(slots, bool)
    return Slots(env=env, window=window, global_map=maps, pool=pool, waiting=zeros,
                 on_waypoint=zeros,
                 queries_left=jnp.full(slots, statics.max_queries, jnp.int32)), out


@partial(jax.jit, static_argnames=("statics", "max_iterations"))
def advance(policy: LowLevel, env_params: EnvParams, episodes: Episodes, slots: Slots,
            out: Outcomes, statics: LoopStatics, max_iterations: int = 1_000_000):
    """Step every movable slot with the low level `policy` (a pytree: the DQN `Policy` or
    `GreedyPolicy`) until `statics.query_batch` slots wait, none can move, or `max_iterations`
    iterations ran. Returns `(slots, outcomes, iterations)`."""
    n = episodes.size

    def movable(s: Slots):
        return s.pool.active & ~s.waiting

    def cond(c):
        s, _, it = c
        return movable(s).any() & (s.waiting.sum() < statics.query_batch) & (it < max_iterations)

    def body(c):
        s, o, it = c
        pool, env = s.pool, s.env
        action = low_level_actions(policy, env_params, env)
        stepped, _, terminated, truncated, info = jax.vmap(
            WayFinderEnv.transition, in_axes=(0, 0, None))(env, action, env_params)
        moved = movable(s)
        env = tree_where(moved, stepped, env)
        ep = jnp.where(moved, pool.episode, n)  # n: dropped by the scatters below
        o = o.replace(trajectory=o.trajectory.at[ep, env.time].set(env.state, mode="drop"))

        done = moved & (terminated | truncated)
        window, fired, reached = s.window, jnp.zeros_like(done), jnp.zeros_like(done)
        if statics.trigger:
            env, window, fired, reached, o = _watch(statics, env_params, s, env, o, moved, done,
                                                    info["reached_target"], ep)
        distance = _distance_to_goal(env_params, env)
        o = o.replace(**pool.scatter(
            {"done": o.done, "success": o.success, "steps": o.steps,
             "final_distance": o.final_distance}, done,
            {"done": done, "success": terminated, "steps": env.time, "final_distance": distance}))

        # finished slots take the next queued episodes
        pool, loaded = pool.refill(episodes.order, done)
        fresh = _load(env_params, episodes, pool.episode)
        env = tree_where(loaded, fresh, env)
        if statics.trigger:
            fresh_window = window.reset().push(_distance_to_goal(env_params, fresh))
            window = tree_where(loaded, fresh_window, window)
        o = o.replace(trajectory=o.trajectory.at[jnp.where(loaded, pool.episode, n), 0].set(
            fresh.state, mode="drop"))
        maps = s.global_map
        if statics.map_shape is not None:
            maps = _raytrace(statics, env_params, _forget(maps, loaded), env, moved)
        s = Slots(env=env, window=window, global_map=maps, pool=pool,
                  waiting=(s.waiting | fired) & ~done,
                  on_waypoint=s.on_waypoint & ~reached & ~done,
                  queries_left=jnp.where(loaded, statics.max_queries, s.queries_left))
        return s, o, it + 1

    return jax.lax.while_loop(cond, body, (slots, out, jnp.int32(0)))


def _watch(statics: LoopStatics, env_params: EnvParams, s: Slots, env: EnvState, o: Outcomes,
           moved, done, reached_target, ep):
    """The high level's half of a step (`statics.trigger`): a slot flying to its waypoint and
    within reach of it switches back to the goal (history cleared, window reset); every
    moved slot pushes its distance into its stall window; a trigger with queries left
    fires; both events are written. Returns `(env, window, fired, reached, outcomes)`."""
    n = o.done.shape[0]
    reached = moved & ~done & s.on_waypoint & reached_target
    env = env.replace(
        target=jnp.where(reached[:, None], env.goal, env.target),
        history=jnp.where(reached[:, None], jax.vmap(fresh_history)(env.state),
                          env.history))
    window = s.window.reset_where(reached)
    window = tree_where(moved, window.push(_distance_to_goal(env_params, env)), window)
    fired = moved & ~done & window.triggered(statics.epsilon_m) & (s.queries_left > 0)
    event = jnp.where(fired, EVENT_TRIGGER, jnp.where(reached, EVENT_WAYPOINT_REACHED,
                                                      EVENT_NONE)).astype(jnp.int8)
    o = o.replace(events=o.events.at[jnp.where(event > 0, ep, n), env.time].set(
        event, mode="drop"))
    return env, window, fired, reached, o


def fly_low_level(policy: LowLevel, env_params: EnvParams, episodes: Episodes,
                  slots: int) -> Outcomes:
    """Every episode flown by the low level `policy` alone to its end, `slots` at a time:
    the loop with the trigger off (`LOW_LEVEL`), so the compiled program carries no ray
    tracing, stall window or trigger. Outcomes `(P,)` (no events)."""
    pool, out = init_loop(LOW_LEVEL, env_params, episodes, slots)
    return advance(policy, env_params, episodes, pool, out, LOW_LEVEL)[1]


@jax.jit
def apply_answers(env_params: EnvParams, slots: Slots, accept, waypoint, queries_left):
    """Unfreeze every slot; where `accept` `(B,)`, fly to `waypoint` `(B, 2)` (history
    cleared, stall window restarted). `queries_left` `(B,)` replaces the slots' budget."""
    env = slots.env
    env = env.replace(
        target=jnp.where(accept[:, None], waypoint.astype(jnp.float32), env.target),
        history=jnp.where(accept[:, None], jax.vmap(fresh_history)(env.state), env.history))
    restarted = slots.window.reset().push(_distance_to_goal(env_params, env))
    return slots.replace(env=env, window=tree_where(accept, restarted, slots.window),
                         waiting=jnp.zeros_like(slots.waiting),
                         on_waypoint=slots.on_waypoint | accept,
                         queries_left=jnp.asarray(queries_left, jnp.int32))
