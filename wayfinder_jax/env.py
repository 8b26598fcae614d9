"""The cached-grid navigation environment, in gymnax 1.x conventions.

`EnvParams` carries the cache arrays (device arrays, so jit takes them as arguments rather
than baking gigabytes into the program) and the reward constants; `EnvState` is one episode.
Observations are gathered from the cache: the tau = 3 newest-first depth frames (float32,
/ 255; empty history slots are 0) and the released code's 4 features per frame.

    env = WayFinderEnv()
    params = env.make_params(load_grid("mini"), paths)
    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from wayfinder_jax.config import (
    DEPTH_MAX_M,
    HISTORY_LEN,
    NUM_ACTIONS,
    NUM_HEADINGS,
    REACH_RADIUS_M,
)
from wayfinder_jax.paths import PathSet, sample_path
from wayfinder_jax.world.grid import Grid

NO_FRAME = -1
FEATURES_PER_FRAME = 4
MIRRORED_ACTION = np.array([1, 0, *range(8, 14), *range(2, 8), *range(14, 20)], np.int32)
"""The action that mirrors each action across the heading axis (cw <-> ccw, right <-> left)."""


@struct.dataclass
class Observation:
    """depth: float32 `(tau, H, W)` in [0, 1]; vector: float32 `(tau * 4,)` in [0.1, 1] or 0."""

    depth: jax.Array
    vector: jax.Array


@struct.dataclass
class EnvState:
    """One episode. history: int32 `(tau,)` state indices, newest first, -1 = no frame."""

    state: jax.Array  # int32 ()
    history: jax.Array  # int32 (tau,)
    goal: jax.Array  # float32 (2,)
    target: jax.Array  # float32 (2,)
    time: jax.Array  # int32 ()
    max_steps: jax.Array  # int32 ()


@struct.dataclass
class EnvParams:
    """Cache arrays and constants (released values)."""

    depth: jax.Array  # uint8 (N, H, W)
    next_state: jax.Array  # int32 (N, 20)
    state_xy: jax.Array  # float32 (N, 2)
    bound_distance: jax.Array  # float32 (N,)
    paths: PathSet
    step_penalty: float = 1.0
    distance_weight: float = 1.0
    reach_bonus: float = 40.0
    progress_weight: float = 0.0
    timeout_penalty: float = 10.0
    reach_radius: float = REACH_RADIUS_M
    step_multiplier: float = 4.0


def scale_feature(value, low: float, high: float):
    """Map [low, high] linearly onto [0.1, 1] (clipped), as the released features."""
    return 0.1 + 0.9 * jnp.clip((value - low) / (high - low), 0.0, 1.0)


def frame_features(params: EnvParams, state, target) -> jax.Array:
    """float32 `(4,)`: distance to target, world bearing to target, distance to the bound
    ahead, heading code; each scaled to [0.1, 1]."""
    delta = target - params.state_xy[state]
    return jnp.stack([
        scale_feature(jnp.linalg.norm(delta), 0.0, DEPTH_MAX_M),
        scale_feature(jnp.arctan2(delta[1], delta[0]), -jnp.pi, jnp.pi),
        scale_feature(params.bound_distance[state], 0.0, DEPTH_MAX_M),
        scale_feature((state % NUM_HEADINGS).astype(jnp.float32), 0.0, NUM_HEADINGS - 1.0),
    ])


def _frame_angles(vector):
    """Undo `frame_features`' scaling of a vector `(..., tau * 4)`: the frames
    `(..., tau, 4)`, the world bearing and the heading in radians `(..., tau)`."""
    frames = vector.reshape((*vector.shape[:-1], -1, FEATURES_PER_FRAME))
    bearing = (frames[..., 1] - 0.1) / 0.9 * (2 * jnp.pi) - jnp.pi
    heading = (frames[..., 3] - 0.1) / 0.9 * (NUM_HEADINGS - 1.0) * (jnp.pi / 2)
    return frames, bearing, heading


def body_frame_vector(vector) -> jax.Array:
    """float32 `(..., tau * 4)` released features -> the same size in the drone's frame.

    Per frame: distance (kept), sin and cos of the target bearing relative to the heading
    (each scaled to [0.1, 1]; the world bearing has a jump at +-180 degrees), distance to
    the bound ahead (kept); the world heading is dropped. Empty frames (all 0) stay 0.
    """
    frames, bearing, heading = _frame_angles(vector)
    relative = bearing - heading
    body = jnp.stack([frames[..., 0], scale_feature(jnp.sin(relative), -1.0, 1.0),
                      scale_feature(jnp.cos(relative), -1.0, 1.0), frames[..., 2]], axis=-1)
    body = jnp.where(frames[..., :1] > 0, body, 0.0)
    return body.reshape(vector.shape)


def mirror_observation(obs: Observation) -> Observation:
    """The observation of the world mirrored across the drone's heading axis (a data
    augmentation): depth columns reversed, world bearing b -> 2 x heading - b; distances and
    the heading stay. Works on single or batched observations; empty frames stay 0."""
    frames, bearing, heading = _frame_angles(obs.vector)
    mirrored = jnp.mod(2 * heading - bearing + jnp.pi, 2 * jnp.pi) - jnp.pi
    bearing_feature = jnp.where(frames[..., 0] > 0, scale_feature(mirrored, -jnp.pi, jnp.pi),
                                0.0)
    frames = frames.at[..., 1].set(bearing_feature)
    return Observation(depth=obs.depth[..., ::-1], vector=frames.reshape(obs.vector.shape))


def observe(params: EnvParams, history, target) -> Observation:
    """Gather the observation of a state history `(tau,)` (newest first) from the cache."""
    present = history != NO_FRAME
    safe = jnp.where(present, history, 0)
    depth = params.depth[safe].astype(jnp.float32) / 255.0
    depth = jnp.where(present[:, None, None], depth, 0.0)
    vec = jax.vmap(frame_features, in_axes=(None, 0, None))(params, safe, target)
    vec = jnp.where(present[:, None], vec, 0.0)
    return Observation(depth=depth, vector=vec.reshape(-1))


def _check_concrete_range(name: str, value, size: int) -> None:
    """Raise ValueError for a concrete (not traced) value outside [0, size).

    Under jit the value is a tracer and cannot be checked; JAX then clamps the index.
    """
    if isinstance(value, jax.core.Tracer):
        return
    arr = np.asarray(value)
    if arr.size and (arr.min() < 0 or arr.max() >= size):
        raise ValueError(f"{name} {arr.tolist()} is out of range [0, {size})")


def fresh_history(state) -> jax.Array:
    return jnp.full((HISTORY_LEN,), NO_FRAME, jnp.int32).at[0].set(state)


def reset_to(params: EnvParams, start_state, goal_xy, max_steps) -> tuple[Observation, EnvState]:
    """Start an episode at a given state with a given goal (target = goal) and step limit."""
    _check_concrete_range("start state", start_state, params.next_state.shape[0])
    start_state = jnp.asarray(start_state, jnp.int32)
    goal = jnp.asarray(goal_xy, jnp.float32)
    env_state = EnvState(state=start_state, history=fresh_history(start_state), goal=goal,
                         target=goal, time=jnp.int32(0), max_steps=jnp.asarray(max_steps,
                                                                              jnp.int32))
    return observe(params, env_state.history, goal), env_state


def set_target(params: EnvParams, env_state: EnvState, target_xy) -> tuple[Observation,
                                                                            EnvState]:
    """Switch the target (a waypoint, or back to the goal); clears the frame history."""
    target = jnp.asarray(target_xy, jnp.float32)
    new = env_state.replace(target=target, history=fresh_history(env_state.state))
    return observe(params, new.history, target), new


def pose(params: EnvParams, env_state: EnvState) -> jax.Array:
    """float32 `(3,)`: world (x, y, heading_deg) of the current state."""
    xy = params.state_xy[env_state.state]
    heading = (env_state.state % NUM_HEADINGS).astype(jnp.float32) * 90.0
    return jnp.concatenate([xy, heading[None]])


def move_reward(params: EnvParams, prev_xy, xy, target):
    """The reward of moving from `prev_xy` to `xy` (..., 2) with `target` (..., 2), before
    the timeout penalty, and whether the target is reached: -step - distance_weight x
    distance after the move + progress_weight x (distance before - distance after) (+ bonus
    within the reach radius). Released: distance_weight 1, progress_weight 0."""
    to_target = jnp.linalg.norm(xy - target, axis=-1)
    progress = jnp.linalg.norm(prev_xy - target, axis=-1) - to_target
    reached = to_target <= params.reach_radius
    reward = (-params.step_penalty - params.distance_weight * to_target
              + params.progress_weight * progress
              + jnp.where(reached, params.reach_bonus, 0.0))
    return reward, reached


class WayFinderEnv:
    """Static configuration only; all arrays live in `EnvParams` and `EnvState`."""

    num_actions = NUM_ACTIONS

    @staticmethod
    def make_params(grid: Grid, paths: PathSet, **constants) -> EnvParams:
        """Device arrays of a grid cache plus a path set to sample episodes from."""
        return EnvParams(
            depth=jnp.asarray(np.asarray(grid.depth)),
            next_state=jnp.asarray(grid.next_state),
            state_xy=jnp.asarray(grid.state_xy()),
            bound_distance=jnp.asarray(grid.bound_distance),
            paths=paths,
            **constants,
        )

    @staticmethod
    def reset(key, params: EnvParams) -> tuple[Observation, EnvState]:
        """Sample a path from `params.paths` and start it (limit = ceil(multiplier x optimal))."""
        start, goal, limit = sample_path(key, params.paths, params.step_multiplier)
        return reset_to(params, start, goal, limit)

    @staticmethod
    def transition(env_state: EnvState, action, params: EnvParams):
        """The raw transition without an observation: (state, reward, terminated, truncated,
        info)."""
        _check_concrete_range("action", action, NUM_ACTIONS)
        action = jnp.asarray(action, jnp.int32)
        nxt = params.next_state[env_state.state, action]
        history = jnp.concatenate([nxt[None], env_state.history[:-1]])
        time = env_state.time + 1
        xy = params.state_xy[nxt]
        terminated = jnp.linalg.norm(xy - env_state.goal) <= params.reach_radius
        truncated = (time >= env_state.max_steps) & ~terminated
        reward, reached_target = move_reward(params, params.state_xy[env_state.state], xy,
                                             env_state.target)
        reward = reward - jnp.where(truncated, params.timeout_penalty, 0.0)
        new = env_state.replace(state=nxt, history=history, time=time)
        return new, reward.astype(jnp.float32), terminated, truncated, {
            "reached_target": reached_target}

    @staticmethod
    def step_env(key, env_state: EnvState, action, params: EnvParams):
        """The raw transition: (obs, state, reward, terminated, truncated, info)."""
        del key
        new, reward, terminated, truncated, info = WayFinderEnv.transition(env_state, action,
                                                                           params)
        return (observe(params, new.history, new.target), new, reward, terminated, truncated,
                info)

    @staticmethod
    def step(key, env_state: EnvState, action, params: EnvParams):
        """`step_env` with gymnax's auto-reset: a finished episode restarts from a new path,
        and the observation returned is the new episode's first."""
        new, reward, terminated, truncated, info = WayFinderEnv.transition(env_state, action,
                                                                           params)
        start, goal, limit = sample_path(key, params.paths, params.step_multiplier)
        fresh = EnvState(state=start, history=fresh_history(start), goal=goal, target=goal,
                         time=jnp.int32(0), max_steps=limit)
        done = terminated | truncated
        new = jax.tree_util.tree_map(lambda x, y: jnp.where(done, x, y), fresh, new)
        return (observe(params, new.history, new.target), new, reward, terminated, truncated,
                info)

    @staticmethod
    def state_index(env_state: EnvState) -> jax.Array:
        return env_state.state

    pose = staticmethod(pose)
    set_target = staticmethod(set_target)
    reset_to = staticmethod(reset_to)
    observe = staticmethod(observe)
