"""Gymnasium 1.x (and Stable-Baselines3) adapters: one env and a jitted, vmapped vector env.

One idea: `WayFinderEnv` behind Gymnasium's API, a single env and a vector env over the
same jitted steppers, spaces and env construction (over 400 lines, not split).

    import gymnasium, wayfinder_jax.gymnasium           # registers WayFinder-v0, WayFinderFlat-v0
    env = gymnasium.make("WayFinder-v0", map="mini", preset="cpu", render_mode="rgb_array")
    obs, info = env.reset(seed=0)                       # {"depth": uint8, "vector": float32}
    obs, info = env.reset(options={"start": (-9, 3, 90), "goal": (10, -1)})
    flat = gymnasium.make("WayFinderFlat-v0", map="mini")   # one float32 Box, for MLPs
    envs = gymnasium.make_vec("WayFinderFlat-v0", num_envs=64, map="mini",
                              vectorization_mode="vector_entry_point")

`WayFinderGymEnv` steps the same transition as `WayFinderEnv`, with the pose, the
observation and the numpy conversion in one jitted call and one transfer (a flat env's array
is made by numpy from the uint8 depth, bit for bit the device's); its episodes end
by the env's own per-path limit (`truncated`), which is never above the registered
`max_episode_steps` (64) for the shipped path sets (levels <= 16 x multiplier 4);
`gymnasium.make`'s TimeLimit cuts longer ones, so a longer `options["max_steps"]` (the
evaluation multiplier 8 gives up to 128) needs `gymnasium.make(..., max_episode_steps=N)`.
`WayFinderVectorEnv` runs `WayFinderEnv.step` under `jax.vmap`, with Gymnasium's default
NEXT_STEP auto-reset or, by option, SAME_STEP. In a subprocess (SB3's `SubprocVecEnv`,
Gymnasium's `AsyncVectorEnv`) name the ids with their module,
`wayfinder_jax.gymnasium:WayFinder-v0`, so the child imports it, and start the children
with `spawn` (or SB3's default `forkserver`): JAX deadlocks in a child forked after it started,
so the envs refuse to start there. Gymnasium is the optional extra `[gym]`.
"""

from __future__ import annotations

import functools
import math

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from wayfinder_jax._fork import forked_after_jax
from wayfinder_jax.base.config import HISTORY_LEN, NUM_ACTIONS, NUM_HEADINGS
from wayfinder_jax.envs.env import FEATURES_PER_FRAME, WayFinderEnv, pose, reset_to, tree_where
from wayfinder_jax.paths.generate import LEVELS, optimal_counts
from wayfinder_jax.paths.pathset import step_limit
from wayfinder_jax.world.grid import Region
from wayfinder_jax.world.maps import load_map
from wayfinder_jax.world.topview import crop_top_view, episode_frame

ENV_ID = "WayFinder-v0"
FLAT_ENV_ID = "WayFinderFlat-v0"
"""`WayFinder-v0` with `obs_mode="flat"`: one float32 Box, what MLP policies and Gymnasium's
observation wrappers expect."""
QUALIFIED_ID = f"wayfinder_jax.gymnasium:{ENV_ID}"
"""The id a process that has not imported this module resolves (Gymnasium imports it)."""
AUTORESET_MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)
TRAIN_MULTIPLIER = 4.0
MAX_EPISODE_STEPS = step_limit(max(LEVELS), TRAIN_MULTIPLIER)
"""The registered step limit (64): the longest per-path limit of the shipped path sets."""
OPTIMAL_SEARCH_ACTIONS = 128
"""`reset(options=...)` without `max_steps` looks this many actions deep for the optimal."""
OBS_MODES = ("dict", "flat")
RESET_OPTIONS = ("start", "goal", "max_steps")
MAX_RESET_STEPS = 1 << 20
"""The longest episode `reset(options=...)` starts (the step counter is int32)."""
FRAME_SIDE_PX = 480
"""`render()` scales the map's region to about this many pixels on its longer side."""


def observation_space(env: WayFinderEnv) -> spaces.Space:
    """Dict(depth uint8 `(3, H, W)` in [0, 255], vector float32 `(12,)` in [0, 1]), or the
    flat float32 Box `(3 H W + 12,)` in [0, 1] (`env.obs_mode == "flat"`)."""
    _, height, width = env.default_params.depth.shape
    vector = HISTORY_LEN * FEATURES_PER_FRAME
    if env.obs_mode == "flat":
        return spaces.Box(0.0, 1.0, (HISTORY_LEN * height * width + vector,), np.float32)
    return spaces.Dict({
        "depth": spaces.Box(0, 255, (HISTORY_LEN, height, width), np.uint8),
        "vector": spaces.Box(0.0, 1.0, (vector,), np.float32),
    })


@functools.cache
def _stepper(obs_mode: str, depth_dtype: str, goal_frame: str) -> WayFinderEnv:
    """A param-less env per observation view: the static argument of the jitted calls below,
    so N envs of the same view (N params, same shapes) share one compiled step."""
    return WayFinderEnv(obs_mode=obs_mode, depth_dtype=depth_dtype, goal_frame=goal_frame)


def _stepper_of(env: WayFinderEnv) -> WayFinderEnv:
    """`env`'s stepper; a flat env's is the dict one (`_numpy_obs` flattens on the host)."""
    mode = "dict" if env.obs_mode == "flat" else env.obs_mode
    return _stepper(mode, env.depth_dtype, env.goal_frame)


def _episode_info(params, env_state):
    """pose float32 (3,) (x, y, heading_deg), time and max_steps of one episode."""
    return {"pose": pose(params, env_state), "time": env_state.time,
            "max_steps": env_state.max_steps}


@functools.partial(jax.jit, static_argnums=0)
def _single_reset(stepper: WayFinderEnv, key, params):
    obs, env_state = stepper.reset(key, params)
    return env_state, (obs, _episode_info(params, env_state))


@functools.partial(jax.jit, static_argnums=0)
def _single_start(stepper: WayFinderEnv, env_state, params):
    return stepper.get_obs(env_state, params), _episode_info(params, env_state)


def _step_outputs(stepper: WayFinderEnv, env_state, action, params):
    """One step without reset: the new state and, for the host, (obs, reward, terminated,
    truncated, info)."""
    new, reward, terminated, truncated, info = stepper.transition(env_state, action, params)
    info = {"reached_target": info["reached_target"], **_episode_info(params, new)}
    return new, (stepper.get_obs(new, params), reward, terminated, truncated, info)


def _to_bytes(tree) -> jax.Array:
    """uint8 `(total bytes,)`: every leaf of `tree` (bools as uint8) in C order, one after
    the other, so the host receives one buffer instead of a transfer per leaf."""
    return jnp.concatenate([
        jax.lax.bitcast_convert_type(
            leaf.astype(jnp.uint8) if leaf.dtype == jnp.bool_ else leaf, jnp.uint8).reshape(-1)
        for leaf in jax.tree.leaves(tree)])


def _from_bytes(buffer: np.ndarray, layout):
    """`_to_bytes`'s inverse on the host: `layout` is the tree of `jax.ShapeDtypeStruct`s."""
    leaves, treedef = jax.tree.flatten(layout)
    out, at = [], 0
    for leaf in leaves:
        dtype = np.dtype(leaf.dtype)
        size = math.prod(leaf.shape) * dtype.itemsize
        raw = buffer[at:at + size].view(np.uint8 if dtype.kind == "b" else dtype)
        out.append(raw.astype(dtype).reshape(leaf.shape))  # a copy: aligned, owned
        at += size
    return jax.tree.unflatten(treedef, out)


@functools.partial(jax.jit, static_argnums=0)
def _single_step(stepper: WayFinderEnv, env_state, action, params):
    """`_step_outputs` with the host part as `_to_bytes`."""
    new, host = _step_outputs(stepper, env_state, action, params)
    return new, _to_bytes(host)


def _capped(env_state, cap):
    return env_state.replace(max_steps=jnp.minimum(env_state.max_steps, cap))


def _vector_info(params, env_state, reached, success) -> dict:
    """The vector env's info, per env: `WayFinderGymEnv`'s keys."""
    return {"reached_target": reached, "is_success": success,
            **jax.vmap(_episode_info, in_axes=(None, 0))(params, env_state)}


@functools.partial(jax.jit, static_argnums=0)
def _vector_reset(stepper: WayFinderEnv, keys, params, cap):
    obs, env_state = jax.vmap(stepper.reset, in_axes=(0, None))(keys, params)
    env_state = _capped(env_state, cap)
    no = jnp.zeros(keys.shape[0], bool)
    return env_state, (obs, _vector_info(params, env_state, no, no))


@functools.partial(jax.jit, static_argnums=0)
def _vector_step_same(stepper: WayFinderEnv, key, env_state, actions, params, cap):
    """SAME_STEP: each env steps; a finished one restarts in the same call."""
    keys = jax.random.split(key, actions.shape[0])
    final = jax.vmap(stepper.transition, in_axes=(0, 0, None))(env_state, actions, params)[0]
    obs, env_state, reward, terminated, truncated, info = jax.vmap(
        stepper.step, in_axes=(0, 0, 0, None))(keys, env_state, actions, params)
    env_state = _capped(env_state, cap)
    no = jnp.zeros(actions.shape[0], bool)
    infos = {**_vector_info(params, env_state, no, no),
             "final_info": _vector_info(params, final, info["reached_target"], terminated)}
    done = terminated | truncated
    infos.update({k: jnp.where(done, infos[k], infos["final_info"][k])
                  for k in ("reached_target", "is_success")})
    return env_state, (obs, reward, terminated, truncated, infos,
                       info["final_observation"])


@functools.partial(jax.jit, static_argnums=0)
def _vector_step_next(stepper: WayFinderEnv, key, env_state, actions, params, cap,
                      restart):
    """NEXT_STEP: envs with `restart` (finished on the previous step) begin a new episode,
    their action ignored, reward 0, not done; the others step and are not reset."""
    keys = jax.random.split(key, actions.shape[0])
    _, fresh = jax.vmap(stepper.reset, in_axes=(0, None))(keys, params)
    new, reward, terminated, truncated, info = jax.vmap(
        stepper.transition, in_axes=(0, 0, None))(env_state, actions, params)
    nxt = _capped(tree_where(restart, fresh, new), cap)
    obs = jax.vmap(stepper.get_obs, in_axes=(0, None))(nxt, params)
    terminated = terminated & ~restart
    info = _vector_info(params, nxt, info["reached_target"] & ~restart, terminated)
    return nxt, (obs, jnp.where(restart, 0.0, reward), terminated, truncated & ~restart,
                 info)


def _grid_box(state_xy: np.ndarray) -> Region:
    """The grid's bounding box: where a goal may be, what `render` draws."""
    return Region(int(state_xy[:, 0].min()), int(state_xy[:, 1].min()),
                  int(state_xy[:, 0].max()), int(state_xy[:, 1].max()))


def _top_view(map, box: Region):
    """(`crop_top_view` of `box` at about `FRAME_SIDE_PX`, box, scale) of `map` (a name, a
    map file or a `Map`): what `episode_frame` draws on."""
    world = load_map(map) if isinstance(map, str) else map
    scale = max(1, FRAME_SIDE_PX // max(box.shape))
    return crop_top_view(world, box, scale), box, scale


def _key_from(rng: np.random.Generator) -> jax.Array:
    return jax.random.PRNGKey(int(rng.integers(0, 2**31 - 1)))


def _refuse_forked_jax() -> None:
    if forked_after_jax():
        raise RuntimeError(
            "a WayFinder env cannot start in a process forked after JAX started (JAX "
            "deadlocks there): use gymnasium.vector.AsyncVectorEnv(..., context='spawn'), "
            "SB3's SubprocVecEnv(..., start_method='spawn' or 'forkserver'), with the id "
            f"'{QUALIFIED_ID}' so the children import it, or the faster in-process "
            f"gymnasium.make_vec('{ENV_ID}', num_envs, vectorization_mode='vector_entry_point')")


def _jax_env(env: WayFinderEnv | None, map, preset: str, obs_mode: str, per_level: int,
             levels, path_seed: int, constants: dict) -> WayFinderEnv:
    """`env` itself, or the env of a reference map (or map file) with a whole-map path set,
    in the adapter's `obs_mode` (`dict` is the env's `dict`, numpy after the transfer)."""
    _refuse_forked_jax()
    if obs_mode not in OBS_MODES:
        raise ValueError(f"obs_mode {obs_mode!r} is not one of {OBS_MODES}")
    if env is not None:
        return env
    return WayFinderEnv.for_map(map, preset=preset, obs_mode=obs_mode, per_level=per_level,
                                levels=levels, seed=path_seed,
                                **{"step_multiplier": TRAIN_MULTIPLIER, **constants})


def _numpy_obs(obs, flat: bool):
    """The stepper's observation, already numpy, as Gymnasium's: a dict (a `structured`
    env's `Observation`, an `env=` of the user's, becomes one), or for a flat env
    `env.flat_observation`'s array, made here: the device sends the uint8 depth, a quarter of
    the float32 bytes, and numpy converts it (XLA's CPU conversion and 6,924-wide row
    concatenation took 4-10x the Dict step's time)."""
    if hasattr(obs, "depth") and not isinstance(obs, dict):
        obs = {"depth": obs.depth, "vector": obs.vector}
    if not flat:
        return obs
    depth, vector = obs["depth"], obs["vector"]
    batch = vector.shape[:-1]
    depth = depth.reshape((*batch, -1))
    out = np.empty((*batch, depth.shape[-1] + vector.shape[-1]), np.float32)
    if depth.dtype == np.uint8:
        # XLA's `/ 255.0` is a multiply by the float32 reciprocal: the same bits here
        np.multiply(depth, np.float32(1 / 255), out=out[..., :depth.shape[-1]],
                    dtype=np.float32)
    else:
        out[..., :depth.shape[-1]] = depth
    out[..., depth.shape[-1]:] = vector
    return out


def _numbers(value) -> np.ndarray | None:
    """`value` (a number or a sequence of numbers) as a float64 array; None when a part of
    it is a bool, a string or anything else that is not a real number."""
    parts = value if isinstance(value, list | tuple) else [value]
    a = np.asarray(value)
    if any(isinstance(v, bool | np.bool_) for v in parts) or a.dtype.kind not in "iuf":
        return None
    return a.astype(np.float64)


def _whole(a: np.ndarray) -> bool:
    """Every value of `a` a whole number (integers, or finite floats with no fraction)."""
    return a.dtype.kind in "iu" or (a.dtype.kind == "f" and bool(np.isfinite(a).all())
                                    and bool((a == np.round(a)).all()))


def valid_actions(actions, shape: tuple[int, ...]) -> np.ndarray:
    """`actions` as int32 of `shape` when each is a whole number in [0, NUM_ACTIONS);
    ValueError otherwise (NaN, 2.5 or -1 are not actions: NaN passed a range check once)."""
    a = np.asarray(actions)
    whole = _whole(a)
    if a.shape != shape or not whole or (a.size and (a.min() < 0 or a.max() >= NUM_ACTIONS)):
        what = "an integer" if shape == () else f"{shape[0]} integers"
        raise ValueError(f"actions must be {what} in [0, {NUM_ACTIONS}), got {actions!r}")
    return a.astype(np.int32)


def _whole_option(options: dict, name: str) -> int | None:
    """`options[name]` as an int when it is one whole number (as an action is checked: 2.0
    is 2; 2.7, True, "5" and NaN are not), else None."""
    value = _numbers(options[name])
    if value is None or value.shape != () or not _whole(value):
        return None
    return int(value)


class WayFinderGymEnv(gymnasium.Env):
    """One WayFinder episode at a time, numpy in and out.

    map: a reference map name or `.npz` file; preset: `cpu` (36 x 64) or `paper`;
    obs_mode: `dict` (uint8 depth + float32 vector) or `flat` (one float32 array, depth /
    255); paths: `per_level` whole-map paths per level of `levels` (default 2-6 on `mini`,
    else 2-16) drawn with `path_seed`; `constants` go to `EnvParams` (rewards, reach radius,
    `step_multiplier`). `env` instead: a `WayFinderEnv` holding its params (your own grid and
    path set; `map` then names the map file or reference map to draw `render` from).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, map="mini", preset: str = "cpu", obs_mode: str = "dict",
                 render_mode: str | None = None, per_level: int = 10, levels=None,
                 path_seed: int = 0, env: WayFinderEnv | None = None, **constants):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode {render_mode!r} is not None or one of "
                             f"{self.metadata['render_modes']}")
        self.jax_env = _jax_env(env, map, preset, obs_mode, per_level, levels, path_seed,
                                constants)
        self._stepper = _stepper_of(self.jax_env)
        self._flat = self.jax_env.obs_mode == "flat"
        self.params = self.jax_env.default_params
        self.num_states = self.params.next_state.shape[0]
        self._step_layout = jax.eval_shape(
            functools.partial(_step_outputs, self._stepper), self._reset_layout_state(),
            np.int32(0), self.params)[1]
        self.observation_space = observation_space(self.jax_env)
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self.render_mode = render_mode
        self._state_xy = np.asarray(self.params.state_xy)
        self._box = _grid_box(self._state_xy)
        self._map = map
        self._view = None
        self._env_state = None
        self._trajectory: list[tuple[float, float, float]] = []

    # ------------------------------------------------------------ gymnasium API

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Draw a path from the env's path set with a key from `np_random` (seeded by
        `seed`), or start `options["start"]` (a state index or (x, y, heading_deg)) towards
        `options["goal"]` (x, y) with `options["max_steps"]` (default ceil(multiplier x the
        optimal action count)). Returns (obs, info)."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown reset options {unknown}; known: {list(RESET_OPTIONS)}")
        if options:
            self._env_state = self._reset_to_options(options)
            out = _single_start(self._stepper, self._env_state, self.params)
        else:
            self._env_state, out = _single_reset(self._stepper, _key_from(self.np_random),
                                                 self.params)
        obs, info = jax.device_get(out)
        self._trajectory = []
        return _numpy_obs(obs, self._flat), self._info(info, reached=False, success=False)

    def step(self, action):
        """One jitted call (transition, pose, observation) and one transfer to numpy."""
        if self._env_state is None:
            raise RuntimeError("call reset() before step()")
        self._env_state, buffer = _single_step(self._stepper, self._env_state,
                                               valid_actions(action, ()), self.params)
        obs, reward, terminated, truncated, info = _from_bytes(np.asarray(buffer),
                                                               self._step_layout)
        return (_numpy_obs(obs, self._flat), float(reward), bool(terminated), bool(truncated),
                self._info(info, reached=bool(info["reached_target"]),
                           success=bool(terminated)))

    def render(self):
        """uint8 `(H, W, 3)` top view: the flown path, start, goal, target and the drone
        (`render_mode="rgb_array"`); None without a render mode."""
        if self.render_mode is None:
            return None
        if self._env_state is None:
            raise RuntimeError("call reset() before render()")
        if self._view is None:
            self._view = _top_view(self._map, self._box)
        view, box, scale = self._view
        goal = np.asarray(self._env_state.goal, np.float64)
        target = np.asarray(self._env_state.target, np.float64)
        return episode_frame(view, box, scale, self._trajectory, goal, target)

    # ------------------------------------------------------------ helpers

    def _reset_layout_state(self):
        """The shapes and dtypes of an episode state (for the step's byte layout)."""
        return jax.eval_shape(self._stepper.reset, jax.random.PRNGKey(0), self.params)[1]

    def _info(self, info: dict, reached: bool, success: bool) -> dict:
        """numpy/Python values: reached_target, is_success (the goal reached: SB3's and
        CleanRL's success rate read it where an episode ends), pose float32 (x, y,
        heading_deg), time, max_steps; the pose joins the trajectory `render` draws."""
        self._trajectory.append(tuple(float(v) for v in info["pose"]))
        return {"reached_target": reached, "is_success": success, "pose": info["pose"],
                "time": int(info["time"]), "max_steps": int(info["max_steps"])}

    def _start_index(self, options: dict) -> int:
        start = options["start"]
        values = _numbers(start)
        if values is not None and values.shape == (3,) and np.isfinite(values).all():
            x, y, heading = values
            matches = np.flatnonzero(np.all(self._state_xy == (x, y), axis=1))
            if heading % 90 or not len(matches):
                raise ValueError(f"options['start'] {tuple(start)} is not a free cell and a "
                                 f"heading in 0/90/180/270 of this grid")
            index = int(matches[0] - matches[0] % NUM_HEADINGS) + int(heading // 90) % 4
        else:
            index = _whole_option(options, "start")
        if index is None:
            raise ValueError(f"options['start'] must be a state index (a whole number) or "
                             f"(x, y, heading_deg), got {start!r}")
        if not 0 <= index < self.num_states:
            raise ValueError(f"options['start'] state {index} is out of range "
                             f"[0, {self.num_states})")
        return index

    def _goal(self, options: dict) -> np.ndarray:
        """float32 (x, y) of `options["goal"]`: two finite numbers within the grid's box."""
        goal, box = _numbers(options["goal"]), self._box
        if goal is None or goal.shape != (2,) or not np.isfinite(goal).all():
            raise ValueError(f"options['goal'] must be finite (x, y), got {options['goal']!r}")
        if not (box.x0 <= goal[0] <= box.x1 and box.y0 <= goal[1] <= box.y1):
            raise ValueError(f"options['goal'] ({goal[0]:g}, {goal[1]:g}) is off the grid: "
                             f"x in [{box.x0}, {box.x1}], y in [{box.y0}, {box.y1}]")
        return goal.astype(np.float32)

    def _reset_to_options(self, options: dict):
        if "start" not in options or "goal" not in options:
            raise ValueError("reset options need both 'start' and 'goal' (and optionally "
                             "'max_steps')")
        start, goal = self._start_index(options), self._goal(options)
        if options.get("max_steps") is None:
            optimal = self.optimal_actions(start, goal)
            options["max_steps"] = step_limit(optimal, float(self.params.step_multiplier))
        max_steps = _whole_option(options, "max_steps")
        if max_steps is None or not 1 <= max_steps <= MAX_RESET_STEPS:
            raise ValueError(f"options['max_steps'] must be an integer in [1, "
                             f"{MAX_RESET_STEPS:,}], got {options['max_steps']!r}")
        return reset_to(self.params, start, goal, int(max_steps))[1]

    def optimal_actions(self, start: int, goal) -> int:
        """Fewest actions from state `start` to within the reach radius of `goal` (x, y);
        ValueError when it is already there or farther than 128 actions."""
        near = np.linalg.norm(self._state_xy - goal, axis=1) <= float(self.params.reach_radius)
        counts = optimal_counts(self.params.next_state, jnp.asarray(near)[None],
                                jnp.ones((1, self.num_states), bool), OPTIMAL_SEARCH_ACTIONS)
        optimal = int(counts[0, start])
        if optimal == 0 or optimal > OPTIMAL_SEARCH_ACTIONS:
            where = "already within the reach radius of" if optimal == 0 else \
                f"more than {OPTIMAL_SEARCH_ACTIONS} actions from"
            raise ValueError(f"options['start'] state {start} is {where} goal "
                             f"{tuple(goal.tolist())}; pass options['max_steps'] yourself")
        return optimal



def _autoreset_mode(mode) -> AutoresetMode:
    """`mode` (an `AutoresetMode` or its value, "NextStep" / "SameStep") as the enum."""
    try:
        mode = AutoresetMode(mode)
    except ValueError:
        mode = None
    if mode not in AUTORESET_MODES:
        raise ValueError(f"autoreset_mode must be one of "
                         f"{[m.value for m in AUTORESET_MODES]}, got {mode!r}")
    return mode


class WayFinderVectorEnv(VectorEnv):
    """`num_envs` episodes stepped by one jitted, vmapped `WayFinderEnv` step.

    Episodes end at their path's own limit, or at `max_episode_steps` (what
    `gymnasium.make_vec` passes from the spec) when that is sooner. `autoreset_mode`
    (`metadata["autoreset_mode"]`): `AutoresetMode.NEXT_STEP` (Gymnasium's default) returns
    a finished env's last observation, and its next `step` starts a new episode (action
    ignored, reward 0, not done); `AutoresetMode.SAME_STEP` returns the next episode's first
    observation at once, the last in `infos["final_obs"][i]` (an object array, None
    elsewhere; mask `infos["_final_obs"]`), that step's info in `infos["final_info"]`.
    `render_mode="rgb_array"`: `render()` tiles every env's `WayFinderGymEnv` frame in a
    square grid, row-major. Other arguments as `WayFinderGymEnv`.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"],
                "render_fps": 4}

    def __init__(self, num_envs: int = 8, map="mini", preset: str = "cpu",
                 obs_mode: str = "dict", per_level: int = 10, levels=None,
                 path_seed: int = 0, env: WayFinderEnv | None = None,
                 render_mode: str | None = None, max_episode_steps: int | None = None,
                 autoreset_mode=AutoresetMode.NEXT_STEP, **constants):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode {render_mode!r} is not None or one of "
                             f"{self.metadata['render_modes']}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if max_episode_steps is not None and max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
        self.metadata = {**self.metadata, "autoreset_mode": _autoreset_mode(autoreset_mode)}
        self.jax_env = _jax_env(env, map, preset, obs_mode, per_level, levels, path_seed,
                                constants)
        self._stepper = _stepper_of(self.jax_env)
        self._flat = self.jax_env.obs_mode == "flat"
        self.params = self.jax_env.default_params
        self.num_envs = num_envs
        self._cap = jnp.int32(max_episode_steps or np.iinfo(np.int32).max)
        self.single_observation_space = observation_space(self.jax_env)
        self.single_action_space = spaces.Discrete(NUM_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.render_mode, self._map = render_mode, map
        self._view = None
        self._trajectories: list[list[tuple[float, float, float]]] = []
        self._env_state = None
        self._key = None
        self._restart = np.zeros(num_envs, bool)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Draw `num_envs` paths: `seed` (an int) seeds `np_random` and one JAX key stream
        for all envs; a list of `num_envs` seeds (None for a random one) draws env i's path
        as `WayFinderGymEnv.reset(seed=seed[i])` (SyncVectorEnv's sub-env i) does. Infos as
        `step`'s."""
        if options:
            raise ValueError(f"WayFinderVectorEnv.reset takes no options, got "
                             f"{sorted(options)}")
        keys = self._reset_keys(seed)
        self._env_state, out = _vector_reset(self._stepper, keys, self.params, self._cap)
        self._restart = np.zeros(self.num_envs, bool)
        obs, info = jax.device_get(out)
        self._track(info["pose"], np.ones(self.num_envs, bool))
        return _numpy_obs(obs, self._flat), self._infos(info)

    def step(self, actions):
        """Infos as `SyncVectorEnv` of `WayFinderGymEnv`s gives them: reached_target,
        is_success, pose, time and max_steps per env (each with its `_key` mask);
        SAME_STEP adds final_obs and final_info where an episode ended."""
        if self._env_state is None:
            raise RuntimeError("call reset() before step()")
        actions = valid_actions(actions, (self.num_envs,))
        self._key, k_step = jax.random.split(self._key)
        if self.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP:
            self._env_state, out = _vector_step_next(
                self._stepper, k_step, self._env_state, actions, self.params, self._cap,
                self._restart)
            obs, reward, terminated, truncated, info = jax.device_get(out)
            self._track(info["pose"], self._restart)
            self._restart = terminated | truncated
            return _numpy_obs(obs, self._flat), reward, terminated, truncated, self._infos(info)
        self._env_state, out = _vector_step_same(
            self._stepper, k_step, self._env_state, actions, self.params, self._cap)
        obs, reward, terminated, truncated, info = jax.device_get(out[:5])
        done = terminated | truncated
        final_info = info.pop("final_info")
        self._track(info["pose"], done)
        infos = self._infos(info)
        if done.any():
            final = _numpy_obs(jax.device_get(out[5]), self._flat)
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):  # finished envs only (a handful per step)
                final_obs[i] = (final[i] if isinstance(final, np.ndarray)
                                else {k: v[i] for k, v in final.items()})
            infos.update(final_obs=final_obs, _final_obs=done,
                         final_info=self._infos(final_info, done), _final_info=done)
        return _numpy_obs(obs, self._flat), reward, terminated, truncated, infos

    def render(self):
        """uint8 `(rows H, cols W, 3)`: each env's frame (`WayFinderGymEnv.render`'s) in a
        square grid of `cols = ceil(sqrt(num_envs))`, row-major, empty cells black; None
        without a render mode."""
        if self.render_mode is None:
            return None
        if self._env_state is None:
            raise RuntimeError("call reset() before render()")
        if self._view is None:
            self._view = _top_view(self._map, _grid_box(np.asarray(self.params.state_xy)))
        goals, targets = jax.device_get((self._env_state.goal, self._env_state.target))
        frames = [episode_frame(*self._view, trajectory, goals[i].astype(np.float64),
                                targets[i].astype(np.float64))
                  for i, trajectory in enumerate(self._trajectories)]
        h, w, _ = frames[0].shape
        cols = math.ceil(math.sqrt(self.num_envs))
        tiled = np.zeros((math.ceil(self.num_envs / cols) * h, cols * w, 3), np.uint8)
        for i, frame in enumerate(frames):
            tiled[i // cols * h:(i // cols + 1) * h, i % cols * w:(i % cols + 1) * w] = frame
        return tiled

    def _track(self, poses: np.ndarray, fresh: np.ndarray) -> None:
        """Each env's flown poses for `render`: `fresh` envs start a new episode's."""
        if self.render_mode is None:
            return
        if not self._trajectories:
            self._trajectories = [[] for _ in range(self.num_envs)]
        for i, pose_i in enumerate(np.asarray(poses, np.float64)):
            if fresh[i]:
                self._trajectories[i] = []
            self._trajectories[i].append(tuple(pose_i))

    def _reset_keys(self, seed) -> jax.Array:
        """One reset key per env (`reset`'s seeding); sets the step key stream."""
        if not isinstance(seed, list | tuple):
            super().reset(seed=seed)
            self._key, k_reset = jax.random.split(_key_from(self.np_random))
            return jax.random.split(k_reset, self.num_envs)
        if len(seed) != self.num_envs:
            raise ValueError(f"reset(seed=...) takes one int or {self.num_envs} seeds, one "
                             f"per env; got {len(seed)}")
        super().reset(seed=next((s for s in seed if s is not None), None))
        self._key = _key_from(self.np_random)
        return jnp.stack([_key_from(self.np_random if s is None else seeding.np_random(s)[0])
                          for s in seed])

    def _infos(self, info: dict, mask: np.ndarray | None = None) -> dict:
        """Per-env info arrays with their `_key` masks (`mask`, default every env), in the
        dtypes `SyncVectorEnv` batches `WayFinderGymEnv`'s Python values to."""
        mask = np.ones(self.num_envs, bool) if mask is None else mask
        infos = {}
        for key, value in info.items():
            value = np.asarray(value, np.int64 if key in ("time", "max_steps") else None)
            value = np.where(mask.reshape(-1, *[1] * (value.ndim - 1)), value,
                             np.zeros((), value.dtype))  # SyncVectorEnv's 0 where masked
            infos.update({key: value, f"_{key}": mask.copy()})
        return infos


def _register() -> None:
    for env_id, kwargs in ((ENV_ID, {}), (FLAT_ENV_ID, {"obs_mode": "flat"})):
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point=WayFinderGymEnv,
                               vector_entry_point=WayFinderVectorEnv,
                               max_episode_steps=MAX_EPISODE_STEPS, kwargs=kwargs)


_register()
