"""The cached-grid navigation environment, in gymnax 1.x conventions.

One idea: the environment over a grid cache, its params, episode state, observation,
reward, transition and gymnax surface (over 400 lines, not split; the mirror augmentation,
which only the replay sampler uses, is `agent.mirror`'s).

`EnvParams` carries the cache arrays (device arrays, so jit takes them as arguments rather
than baking gigabytes into the program) and the reward constants; `EnvState` is one episode.
Observations are gathered from the cache: the tau = 3 newest-first depth frames (uint8, the
cache's own values; empty history slots are 0; the network scales them) and the released
code's 4 features per frame.

    env = WayFinderEnv.from_grid(load_grid("mini"), paths)    # holds its default_params
    obs, state = env.reset(key)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action)

`WayFinderEnv` has gymnax 1.x's surface without subclassing it (gymnax is an optional
extra; `wayfinder_jax.gymnax` registers `WayFinder-<map>` with `gymnax.make`); its
`observe(key, state, action, params)` is gymnax 1.x's observation hook (and `get_obs`
gymnax's legacy one), the observation of an `EnvState` in the env's mode. The project's own
callers use the module functions: `observe_history(params, history, target)` (the
observation of a frame history toward a target, as the network consumes it), `reset_to`,
`set_target` and `WayFinderEnv.transition` (the raw step without observation).
"""

from __future__ import annotations

import functools
import importlib
import math
import numbers
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from wayfinder_jax.base.config import (
    DEPTH_MAX_M,
    HISTORY_LEN,
    NUM_ACTIONS,
    NUM_HEADINGS,
    REACH_RADIUS_M,
)
from wayfinder_jax.paths.generate import LEVELS, make_paths
from wayfinder_jax.paths.pathset import PathSet, sample_path, step_limit
from wayfinder_jax.world.grid import Grid, load_grid, poses_of_states
from wayfinder_jax.world.maps import Map, load_map

MINI_LEVELS = range(2, 7)
"""`WayFinderEnv.for_map`'s default levels on `mini` (2-16 elsewhere, `paths.generate.LEVELS`)."""
NO_FRAME = -1
FEATURES_PER_FRAME = 4


LARGE_CACHE_BYTES = 256 << 20
"""A depth cache above this size (a whole reference map's is 1.6 GB; mini's 15 MB, the demo's
crop 65 MB) closed over by a jitted function draws `warn_if_closed_over`'s warning."""
_closure_warned = False

DEPTH_DTYPES = ("uint8", "float32")
OBS_MODES = ("structured", "dict", "flat")
"""`Observation` (the library's own), a dict of the same two arrays (what a `Dict` space
contains), or one flat float32 array (what every gymnax env returns)."""
GOAL_FRAMES = ("world", "body")
"""The vector features' frame: `world` (released: world bearing and heading) or `body`
(the bearing relative to the heading, `body_frame_vector`)."""


@struct.dataclass
class Observation:
    """depth: uint8 `(tau, H, W)` metres (0 = no frame), or float32 in [0, 1] (depth_dtype
    "float32"); vector: float32 `(tau * 4,)` in [0.1, 1] or 0, in the goal frame asked for."""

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
    max_steps_in_episode: int
    """The longest episode `reset` draws (gymnax's field; its `RolloutWrapper` scans this
    many steps): a drawn path's limit is min(ceil(step_multiplier x optimal), this).
    `params_from_tables` sets the path set's longest limit, so by default it cuts nothing;
    `reset_to`'s explicit limits and the trainer's own sampler ignore it."""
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


def frame_angles(vector):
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
    frames, bearing, heading = frame_angles(vector)
    relative = bearing - heading
    body = jnp.stack([frames[..., 0], scale_feature(jnp.sin(relative), -1.0, 1.0),
                      scale_feature(jnp.cos(relative), -1.0, 1.0), frames[..., 2]], axis=-1)
    body = jnp.where(frames[..., :1] > 0, body, 0.0)
    return body.reshape(vector.shape)


def to_goal_frame(vector, goal_frame: str) -> jax.Array:
    """Released features `(..., tau * 4)` in `goal_frame` (`GOAL_FRAMES`): unchanged for
    `world`, `body_frame_vector` for `body`."""
    _check_choice("goal_frame", goal_frame, GOAL_FRAMES)
    return body_frame_vector(vector) if goal_frame == "body" else vector


def depth_to_float(depth) -> jax.Array:
    """float32 depth in [0, 1] of uint8 depth `(..., H, W)` (x / 255); float input passes
    unchanged (it is already scaled)."""
    if depth.dtype == jnp.uint8:
        return depth.astype(jnp.float32) / 255.0
    return depth


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"{name} {value!r} is not one of {choices}")


def observe_history(params: EnvParams, history, target, depth_dtype: str = "uint8",
                    goal_frame: str = "world") -> Observation:
    """Gather the observation of a state history `(tau,)` (newest first) from the cache, as
    the network consumes it.

    depth_dtype "uint8" (default) keeps the cache's values; "float32" divides by 255.
    goal_frame: the vector's frame (`GOAL_FRAMES`; a policy's is `Policy.goal_frame`).
    """
    _check_choice("depth_dtype", depth_dtype, DEPTH_DTYPES)
    present = history != NO_FRAME
    safe = jnp.where(present, history, 0)
    depth = params.depth[safe]
    if depth_dtype == "float32":
        depth = depth_to_float(depth)
    depth = jnp.where(present[:, None, None], depth, jnp.zeros((), depth.dtype))
    vec = jax.vmap(frame_features, in_axes=(None, 0, None))(params, safe, target)
    vec = jnp.where(present[:, None], vec, 0.0)
    return Observation(depth=depth, vector=to_goal_frame(vec.reshape(-1), goal_frame))


def flat_observation(obs: Observation) -> jax.Array:
    """float32 `(..., tau * H * W + tau * 4)`: depth / 255 (C order), then the vector."""
    depth = depth_to_float(obs.depth)
    batch = obs.vector.shape[:-1]
    return jnp.concatenate([depth.reshape((*batch, -1)), obs.vector], axis=-1)


def _check_concrete_range(name: str, value, size: int) -> None:
    """Raise ValueError for a concrete (not traced) value outside [0, size).

    Under jit the value is a tracer and cannot be checked: JAX wraps a negative index once
    and clamps the rest; `checkify.checkify(fn, errors=checkify.index_checks)` reports it.
    """
    if isinstance(value, jax.core.Tracer):
        return
    arr = np.asarray(value)
    if arr.size and (arr.min() < 0 or arr.max() >= size):
        raise ValueError(f"{name} {arr.tolist()} is out of range [0, {size})")


def tree_where(mask, a, b):
    """`a` where `mask` else `b`, leaf by leaf; `mask` `(B,)` (or `()`) selects along the
    leaves' leading axes."""
    return jax.tree_util.tree_map(
        lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim)), x, y),
        a, b)


def fresh_history(state) -> jax.Array:
    return jnp.full((HISTORY_LEN,), NO_FRAME, jnp.int32).at[0].set(state)


def start_state(start, goal_xy, max_steps) -> EnvState:
    """The first state of an episode (target = goal, empty history but the start)."""
    start = jnp.asarray(start, jnp.int32)
    goal = jnp.asarray(goal_xy, jnp.float32)
    return EnvState(state=start, history=fresh_history(start), goal=goal, target=goal,
                    time=jnp.int32(0), max_steps=jnp.asarray(max_steps, jnp.int32))


def reset_to(params: EnvParams, start, goal_xy, max_steps,
             goal_frame: str = "world") -> tuple[Observation, EnvState]:
    """Start an episode at a given state with a given goal (target = goal) and step limit."""
    _check_concrete_range("start state", start, params.next_state.shape[0])
    env_state = start_state(start, goal_xy, max_steps)
    return (observe_history(params, env_state.history, env_state.goal, goal_frame=goal_frame),
            env_state)


def set_target(params: EnvParams, env_state: EnvState, target_xy,
               goal_frame: str = "world") -> tuple[Observation, EnvState]:
    """Switch the target (a waypoint, or back to the goal); clears the frame history."""
    target = jnp.asarray(target_xy, jnp.float32)
    new = env_state.replace(target=target, history=fresh_history(env_state.state))
    return observe_history(params, new.history, target, goal_frame=goal_frame), new


def pose(params: EnvParams, env_state: EnvState) -> jax.Array:
    """float32 `(3,)`: world (x, y, heading_deg) of the current state."""
    return poses_of_states(params.state_xy, env_state.state)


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


def _under_jit() -> bool:
    """Whether a jit or a scan is tracing (JAX's own check, private; True where a JAX lacks
    it, the caller having seen a tracer)."""
    check = getattr(importlib.import_module("jax._src.core"), "unsafe_am_i_under_a_jit", None)
    return True if check is None else bool(check())


def warn_if_closed_over(params: EnvParams, *traced) -> None:
    """Warn once per process when a jit traces the env with concrete `params` of a large
    cache (`traced`, the call's key, state or action, hold tracers): the jitted function
    closes over them, and XLA compiles the cache into the program as a constant."""
    global _closure_warned
    depth = params.depth
    if (_closure_warned or isinstance(depth, jax.core.Tracer)
            or depth.nbytes <= LARGE_CACHE_BYTES
            or not any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(traced))
            or not _under_jit()):
        return
    _closure_warned = True
    warnings.warn(
        f"a jitted function closed over WayFinder env params ({depth.nbytes / 2**30:.1f} GB "
        f"of cache): XLA compiles them into the program (a whole map: about 140 s and 12 GB "
        f"to compile, against seconds). pass params as an argument of the jitted function, "
        f"e.g. jax.jit(make_train(config))(key, env_params) (examples/purejaxrl_ppo.py)",
        stacklevel=3)


def _gymnax_spaces():
    try:
        from gymnax.environments import spaces
    except ImportError as err:
        raise ImportError("WayFinderEnv's spaces are gymnax spaces; install the extra: "
                          "pip install 'wayfinder-jax[gymnax]'") from err
    return spaces


def _observation(params: EnvParams, env_state: EnvState, view: tuple[str, str, str]):
    """The observation in `view` = (obs_mode, depth_dtype, goal_frame)."""
    obs_mode, depth_dtype, goal_frame = view
    obs = observe_history(params, env_state.history, env_state.target, depth_dtype, goal_frame)
    if obs_mode == "dict":
        return {"depth": obs.depth, "vector": obs.vector}
    return flat_observation(obs) if obs_mode == "flat" else obs


def draw_episode(key, params: EnvParams) -> EnvState:
    """The first state of a path drawn from `params.paths`, its limit capped at
    `params.max_steps_in_episode`."""
    start, goal, limit = sample_path(key, params.paths, params.step_multiplier)
    return start_state(start, goal, jnp.minimum(limit, params.max_steps_in_episode))


@functools.partial(jax.jit, static_argnames=("view",))
def _reset(key, params: EnvParams, view: tuple[str, str, str]):
    env_state = draw_episode(key, params)
    return _observation(params, env_state, view), env_state


@functools.partial(jax.jit, static_argnames=("view",))
def _auto_reset_step(key, env_state: EnvState, action, params: EnvParams,
                     view: tuple[str, str, str]):
    _, key_reset = jax.random.split(key)
    new, reward, terminated, truncated, info = WayFinderEnv.transition(env_state, action,
                                                                       params)
    fresh = draw_episode(key_reset, params)
    done = terminated | truncated
    nxt = tree_where(done, fresh, new)
    obs = _observation(params, nxt, view)  # after the auto-reset
    info = {**info, "terminated": terminated, "truncated": truncated,
            "final_observation": _observation(params, new, view)}
    return obs, nxt, reward, terminated, truncated, info



def check_episode_inputs(num_states: int, paths: PathSet, constants: dict) -> None:
    """What `make_params` refuses (concrete values only; nothing here runs under jit)."""
    start, goal = np.asarray(paths.start), np.asarray(paths.goal)
    if start.size and (start.min() < 0 or start.max() >= num_states):
        raise ValueError(f"path starts must be states of the grid, 0..{num_states - 1}; got "
                         f"{int(start.min())}..{int(start.max())}")
    if not np.isfinite(goal).all():
        row = int(np.flatnonzero(~np.isfinite(goal).all(axis=-1))[0])
        raise ValueError(f"path goals must be finite; path {row} has goal {goal[row].tolist()}")
    for name, value in constants.items():
        if (not isinstance(value, numbers.Real) or isinstance(value, bool)
                or not math.isfinite(float(value))):
            raise ValueError(f"{name} must be a finite number, got {value!r}")
        if name in ("reach_radius", "step_multiplier", "max_steps_in_episode") and value <= 0:
            raise ValueError(f"{name} must be > 0, got {value!r}")
        if name == "max_steps_in_episode" and value != int(value):
            raise ValueError(f"{name} must be a whole number of steps, got {value!r}")

def device_array(array) -> jax.Array:
    """`array` on the device. A read-only one (the cache's memory-mapped depth file) is
    handed over without a copy (the CPU backend aliases it: 0.01 s instead of 0.8 s for a
    whole map's 1.7 GB, and no second copy in memory); a writable one is copied, so that
    changing it later cannot change the device array."""
    host = np.asarray(array)
    return jnp.asarray(host) if host.flags.writeable else jax.device_put(host)


def longest_limit(paths: PathSet, step_multiplier: float) -> int:
    """The longest step limit a draw from `paths` can have (1 for an empty path set)."""
    optimal = np.asarray(paths.optimal)
    return max(1, int(step_limit(int(optimal.max()), step_multiplier)) if optimal.size else 1)


def params_from_tables(depth, next_state, state_xy, bound_distance, paths: PathSet,
                       **constants) -> EnvParams:
    """`EnvParams` of a cache's host tables (depth `(N, H, W)` through `device_array`, the
    rest copied to the device); `max_steps_in_episode` defaults to the path set's
    `longest_limit`. `make_params` and `layouts.stack_layouts` check their inputs first."""
    multiplier = constants.get("step_multiplier", EnvParams.step_multiplier)
    longest = int(constants.pop("max_steps_in_episode", longest_limit(paths, multiplier)))
    return EnvParams(depth=device_array(depth), next_state=jnp.asarray(next_state),
                     state_xy=jnp.asarray(state_xy),
                     bound_distance=jnp.asarray(bound_distance), paths=paths,
                     max_steps_in_episode=longest, **constants)


def _load_or_build(world: Map, preset: str) -> Grid:
    """The grid cache of `world`, built (after a line on stderr naming the build) when it is
    missing: `gymnax.make` and `gymnasium.make` would otherwise start minutes of work
    unannounced."""
    try:
        return load_grid(world, preset, build=False)
    except ValueError as err:
        print(f"{err}: building the {preset} grid cache of {world.name} once (a whole "
              f"reference map: minutes and about 1.7 GB; later makes load it)",
              file=sys.stderr, flush=True)
    return load_grid(world, preset)


class WayFinderEnv:
    """gymnax 1.x's `Environment` surface over a grid cache (gymnax is not needed to step).

    params: the `default_params` used when a call passes none (`from_grid` builds them).
    obs_mode: "structured" (an `Observation`), "dict" (`{"depth", "vector"}`, what its `Dict`
    space contains) or "flat" (float32 `(tau * H * W + 12,)`, `flat_observation`, for
    wrappers that need arrays). depth_dtype: "uint8" or "float32" (structured and dict modes;
    flat is always float32 in [0, 1]). goal_frame: the vector's frame,
    "world" (released) or "body" (`GOAL_FRAMES`; a policy's is `Policy.goal_frame`).
    """

    num_actions = NUM_ACTIONS

    def __init__(self, params: EnvParams | None = None, *, obs_mode: str = "structured",
                 depth_dtype: str = "uint8", goal_frame: str = "world",
                 name: str = "WayFinder"):
        _check_choice("obs_mode", obs_mode, OBS_MODES)
        _check_choice("depth_dtype", depth_dtype, DEPTH_DTYPES)
        _check_choice("goal_frame", goal_frame, GOAL_FRAMES)
        self._params, self.obs_mode, self.depth_dtype = params, obs_mode, depth_dtype
        self.goal_frame, self._name = goal_frame, name

    @property
    def _view(self) -> tuple[str, str, str]:
        return self.obs_mode, self.depth_dtype, self.goal_frame

    @classmethod
    def from_grid(cls, grid: Grid, paths: PathSet, *, obs_mode: str = "structured",
                  depth_dtype: str = "uint8", goal_frame: str = "world",
                  name: str | None = None, **constants) -> WayFinderEnv:
        """An env holding `make_params(grid, paths, **constants)` as its default params."""
        return cls(cls.make_params(grid, paths, **constants), obs_mode=obs_mode,
                   depth_dtype=depth_dtype, goal_frame=goal_frame,
                   name=name or f"WayFinder-{grid.map_name}")

    @classmethod
    def for_map(cls, map_name: str, *, preset: str = "cpu", obs_mode: str = "structured",
                depth_dtype: str = "uint8", goal_frame: str = "world", per_level: int = 10,
                levels=None, seed: int = 0, **constants) -> WayFinderEnv:
        """The env of a reference map (or `.npz` file) with a whole-map path set (split `all`,
        `per_level` paths per level; levels 2-6 on `mini`, else 2-16) as default params;
        builds the map's cache once, into the user cache dir, saying so first."""
        grid = _load_or_build(load_map(map_name), preset)
        if levels is None:
            levels = MINI_LEVELS if grid.map_name == "mini" else LEVELS
        records = make_paths(map_name, "all", per_level, levels=levels, seed=seed,
                             show_progress=False)
        return cls.from_grid(grid, records.to_pathset(grid), obs_mode=obs_mode,
                             depth_dtype=depth_dtype, goal_frame=goal_frame, **constants)

    @property
    def name(self) -> str:
        return self._name

    @property
    def default_params(self) -> EnvParams:
        if self._params is None:
            raise ValueError("this WayFinderEnv holds no params: build it with "
                             "WayFinderEnv.from_grid(grid, paths) or pass params to each call")
        return self._params

    def _resolve(self, params: EnvParams | None) -> EnvParams:
        return self.default_params if params is None else params

    @staticmethod
    def make_params(grid: Grid, paths: PathSet, **constants) -> EnvParams:
        """Device arrays of a grid cache plus a path set to sample episodes from; ValueError
        for a start off the grid, a goal that is not finite, or a constant that is not a
        finite number (`reach_radius` and `step_multiplier` also > 0)."""
        check_episode_inputs(grid.num_states, paths, constants)
        return params_from_tables(grid.depth, grid.next_state, grid.state_xy(),
                                  grid.bound_distance, paths, **constants)

    def reset(self, key, params: EnvParams | None = None):
        """Draw a path from `params.paths` with the whole key (limit = ceil(multiplier x
        optimal)) and start it: (obs, state)."""
        params = self._resolve(params)
        warn_if_closed_over(params, key)
        return _reset(key, params, self._view)

    def reset_env(self, key, params: EnvParams):
        return self.reset(key, params)

    def step(self, key, env_state: EnvState, action, params: EnvParams | None = None):
        """gymnax's step: (obs, state, reward, terminated, truncated, info) with auto-reset.

        The key is split; its second half draws the next path. A finished episode restarts
        and `obs` is the new episode's first; `info` adds `terminated`, `truncated` and
        `final_observation` (the observation before the reset) to `reached_target`.
        """
        _check_concrete_range("action", action, NUM_ACTIONS)
        params = self._resolve(params)
        warn_if_closed_over(params, key, env_state, action)
        return _auto_reset_step(key, env_state, action, params, self._view)

    def step_env(self, key, env_state: EnvState, action, params: EnvParams):
        """gymnax's raw transition: (obs, state, reward, terminated, info); no reset, and
        the step limit is not folded into `terminated` (the reward's timeout penalty is)."""
        del key
        warn_if_closed_over(params, env_state, action)
        new, reward, terminated, _, info = self.transition(env_state, action, params)
        return _observation(params, new, self._view), new, reward, terminated, info

    def observe(self, key, env_state: EnvState, action, params: EnvParams):
        """gymnax 1.x's observation hook: the observation of `env_state` in this env's mode
        (`observe_history` of its history toward its target); key and action are unused."""
        del key, action
        warn_if_closed_over(params, env_state)
        return _observation(params, env_state, self._view)

    def get_obs(self, env_state: EnvState, params: EnvParams | None = None, key=None):
        """gymnax's legacy observation hook: `observe` without the action."""
        return self.observe(key, env_state, None, self._resolve(params))

    @staticmethod
    def is_terminated(env_state: EnvState, params: EnvParams) -> jax.Array:
        return jnp.linalg.norm(params.state_xy[env_state.state] - env_state.goal) \
            <= params.reach_radius

    def is_terminal(self, env_state: EnvState, params: EnvParams) -> jax.Array:
        return self.is_terminated(env_state, params)

    def is_truncated(self, env_state: EnvState, params: EnvParams) -> jax.Array:
        """The episode's own limit `state.max_steps` (drawn capped at
        `params.max_steps_in_episode`); a step that reaches the goal is not truncated."""
        return (env_state.time >= env_state.max_steps) & ~self.is_terminated(env_state, params)

    def discount(self, env_state: EnvState, params: EnvParams) -> jax.Array:
        return jnp.where(self.is_terminated(env_state, params), 0.0, 1.0)

    def action_space(self, params: EnvParams | None = None):
        return _gymnax_spaces().Discrete(NUM_ACTIONS)

    def observation_space(self, params: EnvParams | None = None):
        """Box (flat) or Dict(depth, vector) (dict, structured) with the exact shapes and
        dtypes."""
        spaces = _gymnax_spaces()
        height, width = self._resolve(params).depth.shape[1:]
        vec_size = HISTORY_LEN * FEATURES_PER_FRAME
        if self.obs_mode == "flat":
            return spaces.Box(0.0, 1.0, (HISTORY_LEN * height * width + vec_size,),
                              jnp.float32)
        depth = (spaces.Box(0, 255, (HISTORY_LEN, height, width), jnp.uint8)
                 if self.depth_dtype == "uint8"
                 else spaces.Box(0.0, 1.0, (HISTORY_LEN, height, width), jnp.float32))
        return spaces.Dict({"depth": depth,
                            "vector": spaces.Box(0.0, 1.0, (vec_size,), jnp.float32)})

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
    def state_index(env_state: EnvState) -> jax.Array:
        return env_state.state

    pose = staticmethod(pose)
    set_target = staticmethod(set_target)
    reset_to = staticmethod(reset_to)
    observe_history = staticmethod(observe_history)
