"""The training configuration: `TrainConfig` (every knob, documented), the `cpu-hour`
profile, and the fields of removed experiments that old configs may still hold.

    config = TrainConfig(map="mini", total_timesteps=20_000)
    config = TrainConfig.from_json({**CPU_HOUR, "map": "mini"})    # checked field by field
    for name, default, doc in field_docs(): ...                     # `wayfinder train --help`

Defaults are the released Stable-Baselines3 2.3.2 run; docs/policy.md (and the reasons in
docs/fidelity.md) give the configuration recommended for a one-hour CPU run.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass


def _field(default, doc: str):
    """A TrainConfig field with its one-line documentation (`field_docs`, `--help`)."""
    return dataclasses.field(default=default, metadata={"doc": doc})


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


REMOVED_FIELDS = {"distance_weight": 1.0, "progress_weight": 0.0,
                  "double_dqn": False, "target_actions": 1}
"""TrainConfig fields of experiments measured not to help and not shipped (docs/policy.md):
a config that holds one at its old default still loads (older run directories, policies)."""


AT_LEAST_ONE = ("total_timesteps", "num_envs", "buffer_size", "batch_size", "data_devices",
                "train_freq", "gradient_steps", "target_update_interval",
                "eval_interval_episodes", "train_paths_per_level", "chunk_iterations",
                "min_level")
"""TrainConfig fields that set a loop, an interval or a size: zero would hang or be empty."""
MAX_WIDTH = 1 << 16
"""The widest layer a config may ask for (a width of 10^8 asks for terabytes)."""
AT_LEAST_ZERO = ("learning_starts", "burn_in_episodes", "episodes_per_level",
                 "val_paths_per_level", "patience", "paths_seed", "feature_dim")


@dataclass(frozen=True)
class TrainConfig:
    """Every knob of a training run; defaults = the released SB3 2.3.2 DQN run."""

    map: str = _field("neighborhood", "Reference map name (or .npz path) to train on.")
    preset: str = _field("cpu", "Sensor preset: `cpu` (36 x 64) or `paper` (144 x 256).")
    region: tuple[int, int, int, int] | None = _field(None,
        "Optional inclusive world box (x0, y0, x1, y1) to train in (a smaller cache).")
    layouts: tuple[str, ...] = _field((),
        "Other layouts (map names or .npz paths) trained on beside `map`, each on its whole "
        "map: every level's episodes are drawn from all of them (`--layouts K` takes the "
        "manifest's training layouts of `map`; docs/protocol.md).")
    val_layouts: tuple[str, ...] = _field((),
        "Held-out layouts whose validation paths join `map`'s at every validation (their "
        "committed `val` set, else one generated over the whole map); never trained on.")
    total_timesteps: int = _field(2_000_000,
        "Env steps (all envs together) of the whole run; the epsilon schedule spans it.")
    num_envs: int = _field(1, "Parallel envs stepped together (SB3: one DummyVecEnv env).")
    learning_rate: float = _field(1e-4, "Adam step size.")
    final_learning_rate: float | None = _field(None,
        "If set, the step size falls linearly to this value over the run's updates "
        "(`total_timesteps`); None keeps it constant (SB3).")
    buffer_size: int = _field(1_000_000, "Replay capacity in transitions (30 bytes each).")
    learning_starts: int = _field(100,
        "Env steps of uniformly random actions before the first update.")
    batch_size: int = _field(32, "Transitions per gradient step.")
    data_devices: int = _field(1,
        "Devices one seed's envs, replay buffer and gradient batch are split over (their "
        "gradients averaged); num_envs, batch_size and buffer_size must divide by it. A run "
        "is deterministic for a given count, and resumes on as many devices.")
    gamma: float = _field(0.99, "Discount; the bootstrap uses gamma * (1 - terminated).")
    train_freq: int = _field(4,
        "Vectorized env steps (each steps all envs) between update phases.")
    gradient_steps: int = _field(1, "Gradient steps per update phase.")
    target_update_interval: int = _field(10_000,
        "Env steps between hard target-network copies (SB3: every interval // num_envs calls).")
    exploration_fraction: float = _field(0.1,
        "Share of total_timesteps over which epsilon decays linearly.")
    exploration_initial_eps: float = _field(1.0, "Epsilon at the start.")
    exploration_final_eps: float = _field(0.05, "Epsilon after the decay.")
    max_grad_norm: float = _field(10.0, "Global gradient-norm clip.")
    reward_scale: float = _field(1.0,
        "Factor on every reward before it is stored (1 = released; any positive factor leaves the "
        "optimal policy unchanged).")
    n_step: int = _field(1,
        "Steps of reward summed before bootstrapping (1 = SB3 DQN; n > 1 stops early at an "
        "episode's end).")
    mirror_prob: float = _field(0.0,
        "Probability that a sampled transition is mirrored across the heading axis (depth columns "
        "reversed, bearing reflected, left <-> right actions; 0 = SB3, no augmentation).")
    shift_pixels: int = _field(0,
        "DrQ random shift: each sampled observation's depth frames moved by up to this many "
        "pixels, edges replicated (0 = the paper, no shift; issue 38's C3 tries 2).")
    average_decay: float = _field(0.0,
        "Polyak average of the online parameters, updated after every gradient step with this "
        "decay (0.9998: a half-life of about 3,500 updates); validation scores and the policy "
        "keeps the average (0 = the paper: the online parameters; issue 38's C4).")
    feature_dim: int = _field(256,
        "Released model's Linear + ReLU after the conv flatten; 0 = the paper's network.")
    hidden: tuple[int, ...] = _field((128, 128, 128),
        "MLP widths after the concatenation with the vector features.")
    goal_frame: str = _field("world",
        "Vector features as released (`world`: world bearing and heading) or in the drone's frame "
        "(`body`: sin/cos of the bearing relative to the heading); `env.observe_history` emits "
        "them.")
    step_multiplier: float = _field(4.0,
        "Training step limit = ceil(multiplier x optimal actions).")
    min_level: int = _field(2, "First curriculum level (optimal action count).")
    max_level: int = _field(16, "Last curriculum level; after it episodes come from all levels.")
    lower_level_prob: float = _field(0.3, "Probability of an episode from a strictly lower level.")
    curriculum_mode: str = _field("schedule",
        "`schedule` (fixed episode counts), `validation` (advance on validation accuracy) or "
        "`both` (validation may advance early; the schedule is a deadline).")
    burn_in_episodes: int = _field(50_000,
        "Schedule mode: episodes at the first level before advancing.")
    episodes_per_level: int = _field(10_000,
        "Schedule mode: episodes per level after the burn-in.")
    advance_threshold: float = _field(0.8,
        "Validation mode: success at the current level needed to advance.")
    eval_interval_episodes: int = _field(10_000,
        "Finished training episodes between validation evaluations (and checkpoints).")
    val_paths_per_level: int = _field(20,
        "Validation paths per level used at each evaluation (0 = no validation).")
    selection_split: str = _field("val",
        "The map's committed set the kept checkpoint is chosen on: `val` (also the set the "
        "curriculum advances on) or another one, such as `val-far` (issue 38: a set no "
        "test goal lies within 20 m of, flown whole; the curriculum keeps `val`).")
    train_paths_per_level: int = _field(200,
        "Training paths per level to generate when no committed training set exists.")
    patience: int = _field(0,
        "Evaluations without a new best validation accuracy before stopping (0 = never).")
    chunk_iterations: int = _field(250,
        "Iterations per jitted scan chunk (host work happens between chunks).")
    paths_seed: int = _field(0, "Seed of generated training/validation path sets.")

    def __post_init__(self):
        for name in AT_LEAST_ONE:
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1 (a zero or negative value would loop "
                                 f"or size nothing), got {getattr(self, name)!r}")
        for name in AT_LEAST_ZERO:
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.paths_seed >= 2 ** 32:
            raise ValueError(f"paths_seed must be below 2^32, got {self.paths_seed}")
        if self.feature_dim > MAX_WIDTH or any(h > MAX_WIDTH for h in self.hidden):
            raise ValueError(f"feature_dim and hidden widths must be at most {MAX_WIDTH:,}, "
                             f"got {self.feature_dim} and {list(self.hidden)}")
        if not 0 < self.step_multiplier <= 1000:
            raise ValueError(f"step_multiplier must be in (0, 1000], got "
                             f"{self.step_multiplier!r}")
        if self.n_step < 1:
            raise ValueError(f"n_step must be >= 1, got {self.n_step}")
        if not 0.0 <= self.mirror_prob <= 1.0:
            raise ValueError(f"mirror_prob must be in [0, 1], got {self.mirror_prob}")
        if self.shift_pixels < 0:
            raise ValueError(f"shift_pixels must be >= 0, got {self.shift_pixels}")
        if not 0.0 <= self.average_decay < 1.0:
            raise ValueError(f"average_decay must be in [0, 1), got {self.average_decay}")
        from wayfinder_jax.envs.env import GOAL_FRAMES

        if self.goal_frame not in GOAL_FRAMES:
            raise ValueError(f"goal_frame must be one of {GOAL_FRAMES}, got "
                             f"{self.goal_frame!r}")
        layouts = (self.map, *self.layouts, *self.val_layouts)
        if len(set(layouts)) != len(layouts):
            raise ValueError(f"map, layouts and val_layouts must name distinct maps, got "
                             f"{self.map!r}, {list(self.layouts)} and {list(self.val_layouts)}")
        if self.region is not None and len(layouts) > 1:
            raise ValueError("layouts and val_layouts are whole maps: they cannot be combined "
                             "with a region")
        if self.num_envs > self.buffer_size:
            raise ValueError("buffer_size must hold at least one step of every env")
        split = [f"{name} {getattr(self, name)}" for name in ("num_envs", "batch_size",
                                                               "buffer_size")
                 if getattr(self, name) % self.data_devices]
        if split:
            raise ValueError(f"data_devices {self.data_devices} must divide num_envs, "
                             f"batch_size and buffer_size (each device gets an equal "
                             f"share); {', '.join(split)} do not")
        from wayfinder_jax.agent.curriculum import Curriculum  # (jax: not on `--help`)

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
    if name in ("layouts", "val_layouts"):
        if not isinstance(value, list | tuple) or not all(isinstance(v, str) and v
                                                           for v in value):
            raise bad("a list of map names or .npz paths")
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


def field_docs() -> list[tuple[str, object, str]]:
    """(name, default, documentation) of every TrainConfig field, in declaration order."""
    return [(f.name, f.default, f.metadata["doc"]) for f in dataclasses.fields(TrainConfig)]
