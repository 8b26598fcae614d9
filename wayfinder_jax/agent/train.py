"""Fused DQN training (PureJaxRL style) with the vmapped curriculum.

    config = TrainConfig(map="mini", total_timesteps=20_000)
    train = make_train(config)
    result = train(jax.random.key(0), run_dir="runs/mini")     # or train(key) in memory

Inside one jitted `chunk` (a `lax.scan` of `chunk_iterations` iterations) every iteration
steps all `num_envs` envs `train_freq` times (epsilon-greedy, curriculum resets, index
transitions into the replay buffer, the hard target copy on SB3's schedule), then makes
`gradient_steps` DQN updates on batches gathered from the cache. The host loop only logs
JSONL metrics, evaluates on the validation paths, checkpoints and draws a progress bar.
Defaults are the released Stable-Baselines3 2.3.2 run; see docs/policy.md (and the reasons
in docs/fidelity.md) for the configuration recommended for a one-hour CPU run.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import serialization, struct

from wayfinder_jax.agent.curriculum import (
    BestKeeper,
    Curriculum,
    advance_on_validation,
    sample_episodes,
    schedule_level,
)
from wayfinder_jax.agent.dqn import (
    linear_epsilon,
    make_optimizer,
    update_step,
)
from wayfinder_jax.agent.evaluate import EVAL_MULTIPLIER, run_episodes
from wayfinder_jax.agent.network import QNetwork, init_network
from wayfinder_jax.agent.policy import Policy, network_from_config, save_policy
from wayfinder_jax.agent.replay import (
    ReplayBuffer,
    Transition,
    replay_add,
    replay_init,
    sample_batch,
)
from wayfinder_jax.config import NUM_ACTIONS
from wayfinder_jax.env import EnvParams, EnvState, WayFinderEnv, observe, reset_to, tree_where
from wayfinder_jax.paths import (
    PathRecords,
    PathSet,
    step_limit,
    subset_per_level,
    training_paths,
)
from wayfinder_jax.progress import Progress

CHECKPOINT_FORMAT = 4
"""3: the checkpoint holds the config it was trained with, which a resume must match; 4:
`TrainState.average_params` removed with the `average_decay` option (earlier run directories
cannot be resumed)."""
RESUMABLE_FORMATS = (4,)

CPU_HOUR = {
    "num_envs": 8, "batch_size": 32, "train_freq": 1, "gradient_steps": 1,
    "learning_rate": 5e-4, "final_learning_rate": 5e-5, "gamma": 0.95,
    "reward_scale": 0.01, "target_update_interval": 2_000, "n_step": 3,
    "train_paths_per_level": 8_000, "goal_frame": "body", "mirror_prob": 0.5,
    "learning_starts": 1_000, "total_timesteps": 3_200_000, "exploration_fraction": 0.1,
    "curriculum_mode": "both", "burn_in_episodes": 20_000, "episodes_per_level": 8_000,
    "advance_threshold": 0.8, "eval_interval_episodes": 5_000, "val_paths_per_level": 30,
    "chunk_iterations": 500,
}
"""`--profile cpu-hour`: the configuration recommended for a 60-minute run on 2 CPU cores
(see docs/policy.md and docs/fidelity.md for the measured reasons)."""


REMOVED_FIELDS = {"average_decay": 0.0, "distance_weight": 1.0, "progress_weight": 0.0,
                  "double_dqn": False, "target_actions": 1, "shift_pixels": 0}
"""TrainConfig fields of experiments measured not to help and not shipped (docs/policy.md):
a config that holds one at its old default still loads (older run directories, policies)."""


@dataclass(frozen=True)
class TrainConfig:
    """Every knob of a training run; defaults = the released SB3 2.3.2 DQN run."""

    map: str = "neighborhood"
    """Reference map name (or .npz path) to train on."""
    preset: str = "cpu"
    """Sensor preset: `cpu` (36 x 64) or `paper` (144 x 256)."""
    region: tuple[int, int, int, int] | None = None
    """Optional inclusive world box (x0, y0, x1, y1) to train in (a smaller cache)."""
    total_timesteps: int = 2_000_000
    """Env steps (all envs together) of the whole run; the epsilon schedule spans it."""
    num_envs: int = 1
    """Parallel envs stepped together (SB3: one DummyVecEnv env)."""
    learning_rate: float = 1e-4
    """Adam step size."""
    final_learning_rate: float | None = None
    """If set, the step size falls linearly to this value over the run's updates
    (`total_timesteps`); None keeps it constant (SB3)."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions (30 bytes each)."""
    learning_starts: int = 100
    """Env steps of uniformly random actions before the first update."""
    batch_size: int = 32
    """Transitions per gradient step."""
    gamma: float = 0.99
    """Discount; the bootstrap uses gamma * (1 - terminated)."""
    train_freq: int = 4
    """Vectorized env steps (each steps all envs) between update phases."""
    gradient_steps: int = 1
    """Gradient steps per update phase."""
    target_update_interval: int = 10_000
    """Env steps between hard target-network copies (SB3: every interval // num_envs calls)."""
    exploration_fraction: float = 0.1
    """Share of total_timesteps over which epsilon decays linearly."""
    exploration_initial_eps: float = 1.0
    """Epsilon at the start."""
    exploration_final_eps: float = 0.05
    """Epsilon after the decay."""
    max_grad_norm: float = 10.0
    """Global gradient-norm clip."""
    reward_scale: float = 1.0
    """Factor on every reward before it is stored (1 = released; any positive factor leaves
    the optimal policy unchanged)."""
    n_step: int = 1
    """Steps of reward summed before bootstrapping (1 = SB3 DQN; n > 1 stops early at an
    episode's end)."""
    mirror_prob: float = 0.0
    """Probability that a sampled transition is mirrored across the heading axis (depth
    columns reversed, bearing reflected, left <-> right actions; 0 = SB3, no augmentation)."""
    feature_dim: int = 256
    """Released model's Linear + ReLU after the conv flatten; 0 = the paper's network."""
    hidden: tuple[int, ...] = (128, 128, 128)
    """MLP widths after the concatenation with the vector features."""
    goal_frame: str = "world"
    """Vector features as released (`world`: world bearing and heading) or in the drone's
    frame (`body`: sin/cos of the bearing relative to the heading; `env.body_frame_vector`)."""
    step_multiplier: float = 4.0
    """Training step limit = ceil(multiplier x optimal actions)."""
    min_level: int = 2
    """First curriculum level (optimal action count)."""
    max_level: int = 16
    """Last curriculum level; after it episodes come from all levels."""
    lower_level_prob: float = 0.3
    """Probability of an episode from a strictly lower level."""
    curriculum_mode: str = "schedule"
    """`schedule` (fixed episode counts), `validation` (advance on validation accuracy) or
    `both` (validation may advance early; the schedule is a deadline)."""
    burn_in_episodes: int = 50_000
    """Schedule mode: episodes at the first level before advancing."""
    episodes_per_level: int = 10_000
    """Schedule mode: episodes per level after the burn-in."""
    advance_threshold: float = 0.8
    """Validation mode: success at the current level needed to advance."""
    eval_interval_episodes: int = 10_000
    """Finished training episodes between validation evaluations (and checkpoints)."""
    val_paths_per_level: int = 20
    """Validation paths per level used at each evaluation (0 = no validation)."""
    train_paths_per_level: int = 200
    """Training paths per level to generate when no committed training set exists."""
    patience: int = 0
    """Evaluations without a new best validation accuracy before stopping (0 = never)."""
    chunk_iterations: int = 250
    """Iterations per jitted scan chunk (host work happens between chunks)."""
    paths_seed: int = 0
    """Seed of generated training/validation path sets."""

    def __post_init__(self):
        if self.num_envs < 1 or self.batch_size < 1 or self.train_freq < 1:
            raise ValueError("num_envs, batch_size and train_freq must be >= 1")
        if self.n_step < 1:
            raise ValueError(f"n_step must be >= 1, got {self.n_step}")
        if not 0.0 <= self.mirror_prob <= 1.0:
            raise ValueError(f"mirror_prob must be in [0, 1], got {self.mirror_prob}")
        if self.goal_frame not in ("world", "body"):
            raise ValueError(f"goal_frame must be 'world' or 'body', got {self.goal_frame!r}")
        if self.num_envs > self.buffer_size:
            raise ValueError("buffer_size must hold at least one step of every env")
        Curriculum(**self.curriculum_kwargs())  # validates

    def curriculum_kwargs(self) -> dict:
        return dict(min_level=self.min_level, max_level=self.max_level,
                    lower_prob=self.lower_level_prob, mode=self.curriculum_mode,
                    burn_in_episodes=self.burn_in_episodes,
                    episodes_per_level=self.episodes_per_level,
                    advance_threshold=self.advance_threshold)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: dict, source: str = "TrainConfig") -> TrainConfig:
        """A config from its JSON object; ValueError naming the first unknown field or
        value of the wrong type (an int field takes an integer, a float field a finite
        number, `region` four integers, `hidden` positive integers)."""
        if not isinstance(data, dict):
            raise ValueError(f"{source}: a TrainConfig is a JSON object, got "
                             f"{type(data).__name__}")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        data = dict(data)
        for name, default in REMOVED_FIELDS.items():
            if name in data:
                if data[name] != default:
                    raise ValueError(f"{source}: field {name!r} = {data[name]!r} was removed "
                                     f"(measured not to help; docs/policy.md keeps the "
                                     f"results, git the code); only its default {default!r} "
                                     f"is accepted")
                del data[name]
        unknown = sorted(set(data) - set(fields))
        if unknown:
            raise ValueError(f"{source}: unknown TrainConfig fields {unknown}")
        for name, value in data.items():
            data[name] = _checked_field(name, fields[name].default, value, source)
        return cls(**data)

    @property
    def env_steps_per_iteration(self) -> int:
        return self.num_envs * self.train_freq


def _checked_field(name: str, default, value, source: str):
    """`value` for the TrainConfig field `name` (default `default`), tuples for lists."""
    def bad(what: str):
        return ValueError(f"{source}: field {name!r} must be {what}, got {value!r}")

    def is_int(v):
        return isinstance(v, int) and not isinstance(v, bool)

    if name == "region":
        if value is None:
            return None
        if not isinstance(value, list | tuple) or len(value) != 4 or not all(map(is_int, value)):
            raise bad("null or four integers (x0, y0, x1, y1)")
        return tuple(value)
    if name == "hidden":
        if not isinstance(value, list | tuple) or not value or not all(
                is_int(h) and h > 0 for h in value):
            raise bad("a list of positive integers")
        return tuple(value)
    if name == "final_learning_rate":
        default = 0.0 if value is not None else None
    if default is None:
        return value
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise bad("true or false")
    elif isinstance(default, int):
        if not is_int(value):
            raise bad("an integer")
    elif isinstance(default, float):
        if not (is_int(value) or isinstance(value, float)) or not math.isfinite(value):
            raise bad("a finite number")
        return float(value)
    elif isinstance(default, str) and not isinstance(value, str):
        raise bad("a string")
    return value


@struct.dataclass
class TrainState:
    """Everything a run needs to continue bit-identically (checkpointed as msgpack)."""

    params: dict
    target_params: dict
    opt_state: optax.OptState
    buffer: ReplayBuffer
    env_state: EnvState  # leading axis (num_envs,)
    episode_optimal: jax.Array  # int32 (num_envs,)
    key: jax.Array  # raw uint32 key data (2,)
    env_steps: jax.Array
    updates: jax.Array
    episodes: jax.Array
    level: jax.Array


def _distinct_buffers(tree):
    """A copy whose leaves are separate device buffers (the chunk donates its state)."""
    return jax.tree_util.tree_map(lambda x: jnp.array(x, copy=True), tree)


def make_optimizer_of(config: TrainConfig):
    """The clipped Adam of a run, its step-size decay spanning the run's updates."""
    iterations = max(config.total_timesteps - config.learning_starts, 0) // (
        config.env_steps_per_iteration)
    return make_optimizer(config.learning_rate, config.max_grad_norm,
                          config.final_learning_rate, iterations * config.gradient_steps)


def make_network(config: TrainConfig) -> QNetwork:
    """The run's Q-network, built as a policy file's config builds it."""
    return network_from_config(config.to_json(), "TrainConfig")


@functools.lru_cache(maxsize=8)
def build_chunk(config: TrainConfig):
    """The jitted `chunk(env_params, paths, state) -> (state, metrics)` (one per config, so
    trainers of an equal config share compiled code)."""
    net = make_network(config)
    optimizer = make_optimizer_of(config)
    curriculum = Curriculum(**config.curriculum_kwargs())
    n_envs = config.num_envs
    levels = config.max_level + 2
    step = jax.vmap(WayFinderEnv.transition, in_axes=(0, 0, None))
    obs_fn = jax.vmap(observe, in_axes=(None, 0, 0))
    target_every = max(config.target_update_interval // n_envs, 1)

    def env_step(carry, _):
        ts, env_params, paths, m = carry
        key, k_act, k_eps, k_reset = jax.random.split(jax.random.wrap_key_data(ts.key), 4)
        es = ts.env_state
        obs = obs_fn(env_params, es.history, es.target)
        greedy = jnp.argmax(net.apply(ts.params, obs.depth, obs.vector), -1)
        eps = linear_epsilon(ts.env_steps, config.total_timesteps, config.exploration_fraction,
                             config.exploration_initial_eps, config.exploration_final_eps)
        eps = jnp.where(ts.env_steps < config.learning_starts, 1.0, eps)
        explore = jax.random.uniform(k_eps, (n_envs,)) < eps
        action = jnp.where(explore, jax.random.randint(k_act, (n_envs,), 0, NUM_ACTIONS),
                           greedy).astype(jnp.int32)
        nxt, reward, terminated, truncated, _ = step(es, action, env_params)
        trans = Transition(states=jnp.concatenate([nxt.state[:, None], es.history], 1),
                           target=es.target, action=action,
                           reward=reward * config.reward_scale,
                           terminated=terminated)
        buffer = replay_add(ts.buffer, trans)
        done = terminated | truncated
        episodes = ts.episodes + done.sum(dtype=jnp.int32)
        level = {"schedule": schedule_level(episodes, curriculum), "validation": ts.level,
                 "both": jnp.maximum(ts.level, schedule_level(episodes, curriculum))
                 }[curriculum.mode]
        start, goal, limit, optimal = sample_episodes(jax.random.split(k_reset, n_envs), paths,
                                                      level, curriculum,
                                                      config.step_multiplier)
        fresh = jax.vmap(reset_to, in_axes=(None, 0, 0, 0))(env_params, start, goal, limit)[1]
        lvl = jnp.clip(ts.episode_optimal, 0, levels - 1)
        m = {**m,
             "level_episodes": m["level_episodes"].at[lvl].add(done),
             "level_successes": m["level_successes"].at[lvl].add(terminated),
             "reward": m["reward"] + reward.sum(), "epsilon": eps}
        env_steps = ts.env_steps + n_envs
        calls = env_steps // n_envs
        target = jax.lax.cond(calls % target_every == 0, lambda: ts.params,
                              lambda: ts.target_params)
        ts = ts.replace(env_state=tree_where(done, fresh, nxt), buffer=buffer,
                        episode_optimal=jnp.where(done, optimal, ts.episode_optimal),
                        key=jax.random.key_data(key), env_steps=env_steps, episodes=episodes,
                        level=level, target_params=target)
        return (ts, env_params, paths, m), None

    def grad_step(carry, _):
        learner, buffer, target_params, env_params = carry[0], carry[1], carry[2], carry[3]
        params, opt_state, key_data, updates, m = learner
        key, k_sample, k_augment = jax.random.split(jax.random.wrap_key_data(key_data), 3)
        batch = sample_batch(k_sample, k_augment, buffer, env_params, config.batch_size,
                             n_step=config.n_step, stride=n_envs, gamma=config.gamma,
                             mirror_prob=config.mirror_prob)
        params, opt_state, loss, td, q = update_step(params, target_params, opt_state,
                                                     optimizer, net, batch)
        m = {**m, "loss": m["loss"] + loss, "td": m["td"] + td, "q": m["q"] + q,
             "n_updates": m["n_updates"] + 1}
        learner = (params, opt_state, jax.random.key_data(key), updates + 1, m)
        return (learner, buffer, target_params, env_params), None

    def iteration(carry, _):
        ts, env_params, paths, m = carry
        (ts, _, _, m), _ = jax.lax.scan(env_step, (ts, env_params, paths, m), None,
                                        length=config.train_freq)

        def learn(learner):  # the buffer is read, never passed through the cond
            (learner, *_), _ = jax.lax.scan(
                grad_step, (learner, ts.buffer, ts.target_params, env_params), None,
                length=config.gradient_steps)
            return learner

        learner = (ts.params, ts.opt_state, ts.key, ts.updates, m)
        learner = jax.lax.cond(ts.env_steps > config.learning_starts, learn, lambda a: a,
                               learner)
        params, opt_state, key_data, updates, m = learner
        ts = ts.replace(params=params, opt_state=opt_state,
                        key=key_data, updates=updates)
        return (ts, env_params, paths, m), None

    def chunk(env_params: EnvParams, paths: PathSet, ts: TrainState):
        m = {"level_episodes": jnp.zeros(levels, jnp.int32),
             "level_successes": jnp.zeros(levels, jnp.int32),
             "reward": jnp.float32(0), "epsilon": jnp.float32(0), "loss": jnp.float32(0),
             "td": jnp.float32(0), "q": jnp.float32(0), "n_updates": jnp.int32(0)}
        (ts, _, _, m), _ = jax.lax.scan(iteration, (ts, env_params, paths, m), None,
                                        length=config.chunk_iterations)
        return ts, m

    return jax.jit(chunk, donate_argnums=(2,))


class Trainer:
    """`make_train(config)`'s result: `train(key, run_dir=None, resume=None, minutes=None)`.

    Also exposes `init(key) -> TrainState` and `chunk(state) -> (state, metrics)` for tests
    and benchmarks.
    """

    def __init__(self, config: TrainConfig, grid=None):
        from wayfinder_jax.world.grid import load_grid

        self.config = config
        self.grid = grid if grid is not None else load_grid(config.map, config.preset,
                                                             region=config.region,
                                                             show_progress=False)
        train_records = self._paths("train", config.train_paths_per_level)
        self.paths = train_records.to_pathset(self.grid)
        self.val_records = None
        if config.val_paths_per_level > 0:
            try:
                val = self._paths("val", config.val_paths_per_level)
                self.val_records = subset_per_level(val, config.val_paths_per_level)
            except ValueError:
                self.val_records = None  # a region without validation paths
        self.env_params = WayFinderEnv.make_params(self.grid, self.paths,
                                                   step_multiplier=config.step_multiplier)
        self.net = make_network(config)
        self.optimizer = make_optimizer_of(config)
        self._chunk = build_chunk(config)
        self.curriculum = Curriculum(**config.curriculum_kwargs())
        if self.val_records is not None:
            v = self.val_records
            self._val = (jnp.asarray(v.to_pathset(self.grid).start),
                         jnp.asarray(v.to_pathset(self.grid).goal),
                         jnp.asarray(step_limit(np.sort(v.optimal, kind="stable"),
                                                EVAL_MULTIPLIER)),
                         np.sort(v.optimal, kind="stable"))

    def _paths(self, split: str, per_level: int) -> PathRecords:
        c = self.config
        return training_paths(c.map, split, per_level, self.grid, levels=(c.min_level,
                              c.max_level), seed=c.paths_seed, whole_map=c.region is None)

    # -- pure pieces --------------------------------------------------------------------
    def init(self, key) -> TrainState:
        c = self.config
        k_net, k_reset, k_run = jax.random.split(key, 3)
        params = init_network(k_net, self.net, c.preset)
        start, goal, limit, optimal = sample_episodes(
            jax.random.split(k_reset, c.num_envs), self.paths, c.min_level, self.curriculum,
            c.step_multiplier)
        env_state = jax.vmap(reset_to, in_axes=(None, 0, 0, 0))(self.env_params, start, goal,
                                                               limit)[1]
        return _distinct_buffers(TrainState(params=params, target_params=params,
                          opt_state=self.optimizer.init(params),
                          buffer=replay_init(c.buffer_size), env_state=env_state,
                          episode_optimal=optimal, key=jax.random.key_data(k_run),
                          env_steps=jnp.int32(0), updates=jnp.int32(0),
                          episodes=jnp.int32(0), level=jnp.int32(c.min_level)))

    def chunk(self, state: TrainState):
        return self._chunk(self.env_params, self.paths, state)

    def validate(self, params) -> dict | None:
        """Greedy success on the validation subset, overall and per level."""
        if self.val_records is None:
            return None
        start, goal, limit, optimal = self._val
        out = run_episodes(Policy(params=params, net=self.net), self.env_params, start, goal,
                           limit, slots=min(256, len(optimal)))
        success = np.asarray(out["success"])
        per_level = {int(lv): float(success[optimal == lv].mean()) for lv in np.unique(optimal)}
        return {"accuracy": float(success.mean()), "per_level": per_level}

    # -- checkpoints ----------------------------------------------------------------------
    def save(self, run_dir: Path, state: TrainState, host: dict, best: BestKeeper) -> None:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.json").write_text(json.dumps(self.config.to_json(), indent=2))
        blob = serialization.msgpack_serialize({
            "format": CHECKPOINT_FORMAT, "config": json.dumps(self.config.to_json()),
            "state": serialization.to_state_dict(jax.device_get(state))})
        tmp = run_dir / "state.msgpack.tmp"
        tmp.write_bytes(blob)
        tmp.replace(run_dir / "state.msgpack")
        host = {**host, "best_accuracy": best.best if math.isfinite(best.best) else None,
                "since_best": best.since_best}
        (run_dir / "progress.json").write_text(json.dumps(host, indent=2))
        if best.params is not None:
            save_policy(run_dir / "policy.msgpack", best.params, self.config.to_json())

    def load(self, run_dir: Path, key) -> tuple[TrainState, dict, BestKeeper]:
        """The checkpoint of `run_dir`; ValueError when it is unreadable or was trained with
        another config than this trainer's (`check_resume`)."""
        raw = read_checkpoint(run_dir)
        check_resume(run_dir, self.config, raw)
        template = jax.eval_shape(self.init, key)
        try:
            state = serialization.from_state_dict(template, raw["state"])
            host = json.loads((run_dir / "progress.json").read_text())
        except (ValueError, KeyError, TypeError, OSError) as err:
            raise ValueError(f"{run_dir}: the checkpoint does not fit this config's training "
                             f"state or progress.json is unreadable ({err}); start a new "
                             f"run") from err
        state = _distinct_buffers(state)
        best = BestKeeper(self.config.patience,
                          host.get("best_accuracy") if host.get("best_accuracy") is not None
                          else -np.inf, host.get("since_best", 0))
        if (run_dir / "policy.msgpack").exists():
            from wayfinder_jax.agent.policy import load_policy

            best.params = load_policy(run_dir / "policy.msgpack").params
        return state, host, best

    # -- the host loop --------------------------------------------------------------------
    def __call__(self, key, *, run_dir: str | Path | None = None,
                 resume: str | Path | None = None, minutes: float | None = None,
                 max_chunks: int | None = None, show_progress: bool = True) -> dict:
        c = self.config
        if resume is not None:
            run_dir = Path(resume)
            state, host, best = self.load(run_dir, key)
        else:
            state = self.init(key)
            host = {"chunks": 0, "wall_s": 0.0, "next_eval": c.eval_interval_episodes}
            best = BestKeeper(c.patience)
        run_dir = Path(run_dir) if run_dir is not None else None
        if run_dir is not None and resume is None:
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / "metrics.jsonl").write_text("")
        if minutes is not None and not (math.isfinite(minutes) and minutes > 0):
            raise ValueError(f"minutes must be a positive number (None: no limit), got "
                             f"{minutes!r}")
        deadline = time.perf_counter() + 60 * minutes if minutes is not None else math.inf
        history: list[dict] = []
        per_chunk = c.chunk_iterations * c.env_steps_per_iteration
        total_chunks = math.ceil(c.total_timesteps / per_chunk)
        done_chunks = 0
        stopped = "total_timesteps"
        with Progress(total_chunks * per_chunk, "train", unit="steps",
                      enabled=show_progress) as bar:
            bar.update(host["chunks"] * per_chunk)
            while host["chunks"] < total_chunks:
                if max_chunks is not None and done_chunks >= max_chunks:
                    stopped = "max_chunks"
                    break
                if time.perf_counter() >= deadline:
                    stopped = "minutes"
                    break
                t0 = time.perf_counter()
                state, m = self.chunk(state)
                m = jax.device_get(m)
                host["chunks"] += 1
                done_chunks += 1
                host["wall_s"] += time.perf_counter() - t0
                record = self._record(state, m, host)
                episodes = int(state.episodes)
                if self.val_records is not None and (episodes >= host["next_eval"]
                                                     or host["chunks"] == total_chunks):
                    while host["next_eval"] <= episodes:
                        host["next_eval"] += c.eval_interval_episodes
                    val = self.validate(state.params)
                    record["val_accuracy"] = val["accuracy"]
                    record["val_per_level"] = val["per_level"]
                    record["val_best"] = best.update(val["accuracy"], state.params)
                    if c.curriculum_mode in ("validation", "both"):
                        lvl = int(state.level)
                        acc = val["per_level"].get(lvl, val["accuracy"])
                        state = state.replace(level=jnp.int32(advance_on_validation(
                            lvl, acc, self.curriculum)))
                    if run_dir is not None:
                        self.save(run_dir, state, host, best)
                history.append(record)
                if run_dir is not None:
                    with open(run_dir / "metrics.jsonl", "a") as f:
                        f.write(json.dumps(record) + "\n")
                bar.update(per_chunk)
                if best.should_stop:
                    stopped = "patience"
                    break
        if best.params is None:
            best.params = jax.device_get(state.params)
        if run_dir is not None:
            self.save(run_dir, state, host, best)
            try:
                from wayfinder_jax.agent.learning_curve import plot_curve

                plot_curve(run_dir / "metrics.jsonl", run_dir / "learning_curve.png")
            except ValueError:
                pass
        return {"state": state, "best_params": best.params, "best_accuracy": best.best,
                "metrics": history, "stopped": stopped, "run_dir": run_dir}

    def _record(self, state: TrainState, m: dict, host: dict) -> dict:
        n = max(int(m["n_updates"]), 1)
        eps_lv, succ_lv = np.asarray(m["level_episodes"]), np.asarray(m["level_successes"])
        finished = int(eps_lv.sum())
        return {"chunk": host["chunks"], "env_steps": int(state.env_steps),
                "updates": int(state.updates), "episodes": int(state.episodes),
                "level": int(state.level), "epsilon": float(m["epsilon"]),
                "loss": float(m["loss"]) / n if m["n_updates"] else None,
                "mean_abs_td": float(m["td"]) / n if m["n_updates"] else None,
                "mean_q": float(m["q"]) / n if m["n_updates"] else None,
                "chunk_episodes": finished,
                "success_rate": float(succ_lv.sum()) / finished if finished else None,
                "success_per_level": {int(lv): float(succ_lv[lv] / eps_lv[lv])
                                      for lv in np.flatnonzero(eps_lv)},
                "reward_per_step": float(m["reward"]) / (self.config.chunk_iterations
                                                         * self.config.env_steps_per_iteration),
                "wall_s": round(host["wall_s"], 3)}


def read_checkpoint(run_dir: Path) -> dict:
    """The raw checkpoint of a run directory; ValueError when it is missing, unreadable or
    of a format this version cannot resume."""
    path = Path(run_dir) / "state.msgpack"
    try:
        raw = serialization.msgpack_restore(path.read_bytes())
    except Exception as err:  # msgpack raises several unrelated types on garbage
        raise ValueError(f"{path} is not a readable checkpoint ({type(err).__name__}: "
                         f"{err}); start a new run") from err
    fmt = raw.get("format") if isinstance(raw, dict) else None
    if fmt not in RESUMABLE_FORMATS:
        raise ValueError(f"{run_dir}: checkpoint format {fmt!r} cannot be resumed by this "
                         f"version (formats {RESUMABLE_FORMATS}); start a new run")
    return raw


def check_resume(run_dir: Path, config: TrainConfig, raw: dict | None = None) -> None:
    """ValueError naming every field (but `total_timesteps`, which may grow) in which
    `config` differs from the config the checkpoint of `run_dir` was trained with."""
    raw = read_checkpoint(run_dir) if raw is None else raw
    trained = TrainConfig.from_json(json.loads(raw["config"]), f"{run_dir}/state.msgpack")
    diff = {k: (v, getattr(config, k)) for k, v in trained.to_json().items()
            if getattr(config, k) != getattr(trained, k) and k != "total_timesteps"}
    if diff:
        raise ValueError(f"{run_dir}: this run's config differs from the one its checkpoint "
                         f"was trained with (field: (trained, now)): {diff}; undo the change "
                         f"or start a new run")


def make_train(config: TrainConfig, grid=None) -> Trainer:
    """PureJaxRL-style constructor: `train = make_train(config); result = train(key)`."""
    return Trainer(config, grid)
