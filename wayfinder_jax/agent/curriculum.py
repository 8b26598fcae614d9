"""Curriculum over path difficulty (levels = optimal action counts), released-code semantics.

One global current level; every parallel env draws its own episode from it by key
(`sample_episodes`, one vmapped pure function on top of `sample_path_at_level`): with
probability `lower_prob` from a uniformly chosen strictly lower level, else from the current
one; past the last level (`level > max_level`) from all paths. The level advances either on
a fixed episode schedule (`schedule_level`, released: 50,000-episode burn-in, then one level
every 10,000 episodes) or when validation accuracy at the current level reaches a threshold
(`advance_on_validation`), or `both` (validation may run ahead of the schedule, the
schedule is a deadline). `BestKeeper` keeps the parameters of the best validation accuracy.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from wayfinder_jax.paths.pathset import PathSet, sample_path, sample_path_at_level, step_limit


@dataclass(frozen=True)
class Curriculum:
    """Static curriculum settings (see `TrainConfig` for their meaning)."""

    min_level: int = 2
    max_level: int = 16
    lower_prob: float = 0.3
    mode: str = "schedule"  # "schedule" | "validation" | "both"
    burn_in_episodes: int = 50_000
    episodes_per_level: int = 10_000
    advance_threshold: float = 0.8

    def __post_init__(self):
        if self.mode not in ("schedule", "validation", "both"):
            raise ValueError(f"curriculum mode must be 'schedule', 'validation' or 'both', "
                             f"got {self.mode!r}")
        if not 0 <= self.lower_prob <= 1:
            raise ValueError(f"lower_prob must be in [0, 1], got {self.lower_prob}")
        if self.min_level > self.max_level:
            raise ValueError(f"min_level {self.min_level} > max_level {self.max_level}")

    @property
    def all_levels(self) -> int:
        """The level value meaning 'curriculum finished: sample from all paths'."""
        return self.max_level + 1


def sample_episode(key, paths: PathSet, level, curriculum: Curriculum, multiplier: float):
    """One episode `(start_state, goal_xy, step_limit, optimal)` for the current `level`."""
    k_lower, k_level, k_path = jax.random.split(key, 3)
    level = jnp.asarray(level, jnp.int32)
    take_lower = (jax.random.uniform(k_lower) < curriculum.lower_prob) & (
        level > curriculum.min_level)
    lower = jax.random.randint(k_level, (), curriculum.min_level,
                               jnp.maximum(level, curriculum.min_level + 1))
    chosen = jnp.where(take_lower, lower, jnp.minimum(level, curriculum.max_level))
    s_lvl, g_lvl, opt_lvl = sample_path_at_level(k_path, paths, chosen, 1.0)
    s_all, g_all, opt_all = sample_path(k_path, paths, 1.0)
    finished = level > curriculum.max_level
    start = jnp.where(finished, s_all, s_lvl)
    goal = jnp.where(finished, g_all, g_lvl)
    optimal = jnp.where(finished, opt_all, opt_lvl)
    limit = step_limit(optimal, multiplier)
    return start, goal, limit, optimal


def sample_episodes(keys, paths: PathSet, level, curriculum: Curriculum, multiplier: float):
    """`sample_episode` vmapped over keys `(N, ...)`: arrays with leading axis N."""
    return jax.vmap(sample_episode, in_axes=(0, None, None, None, None))(
        keys, paths, level, curriculum, multiplier)


def schedule_level(episodes, curriculum: Curriculum):
    """The fixed-schedule level after `episodes` finished episodes (jnp or Python ints)."""
    steps = jnp.maximum(jnp.asarray(episodes) - curriculum.burn_in_episodes, 0)
    level = curriculum.min_level + steps // max(curriculum.episodes_per_level, 1)
    return jnp.minimum(level, curriculum.all_levels).astype(jnp.int32)


def advance_on_validation(level: int, accuracy: float, curriculum: Curriculum) -> int:
    """Host side: one level up when validation accuracy at the current level is high enough."""
    if accuracy >= curriculum.advance_threshold and level <= curriculum.max_level:
        return level + 1
    return level


class BestKeeper:
    """Early stopping: keeps the parameters with the best validation accuracy.

    `patience` evaluations without improvement set `should_stop` (0 = never stop).
    """

    def __init__(self, patience: int = 0, best: float = -np.inf, since_best: int = 0):
        self.patience, self.best, self.since_best = patience, best, since_best
        self.params = None

    def update(self, accuracy: float, params) -> bool:
        """Record an evaluation; True when it is a new best (params are then kept)."""
        if accuracy > self.best:
            self.best, self.since_best = float(accuracy), 0
            self.params = jax.device_get(params)
            return True
        self.since_best += 1
        return False

    @property
    def should_stop(self) -> bool:
        return self.patience > 0 and self.since_best >= self.patience
