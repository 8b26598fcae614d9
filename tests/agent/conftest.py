"""Small `mini` training configurations (the `mini` grid cache is tests/conftest.py's, one
for the whole suite)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def small_config():
    from wayfinder_jax.agent.train_config import TrainConfig

    return TrainConfig(map="mini", max_level=6, train_paths_per_level=8, val_paths_per_level=3,
                       num_envs=4, chunk_iterations=8, total_timesteps=4 * 8 * 4 * 3,
                       buffer_size=256, learning_starts=20, target_update_interval=64,
                       burn_in_episodes=4, episodes_per_level=4, eval_interval_episodes=6,
                       batch_size=8)


@pytest.fixture(scope="session")
def small_run(small_config, mini_grid):
    from wayfinder_jax.experiments.runner import TrainingRun

    return TrainingRun(small_config, grid=mini_grid)
