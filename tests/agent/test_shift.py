"""The DrQ random shift (`agent/shift.py`): a hand case, a plain NumPy reference, the offsets'
range and seeding, and the sampler applying it to depth only."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wayfinder_jax.agent.shift import random_shift, shift_frames, shift_offsets


def numpy_shift(depth: np.ndarray, dy, dx) -> np.ndarray:
    """out[b, t, i, j] = depth[b, t, clip(i + dy_b), clip(j + dx_b)], one pixel at a time."""
    batch, tau, height, width = depth.shape
    out = np.empty_like(depth)
    for b in range(batch):
        for t in range(tau):
            for i in range(height):
                for j in range(width):
                    out[b, t, i, j] = depth[b, t, min(max(i + dy[b], 0), height - 1),
                                            min(max(j + dx[b], 0), width - 1)]
    return out


def test_a_shift_by_hand():
    frame = jnp.arange(9, dtype=jnp.uint8).reshape(1, 1, 3, 3)  # rows 0 1 2 / 3 4 5 / 6 7 8
    # one row down the image (dy = +1: row i shows row i + 1), one column left (dx = -1)
    out = shift_frames(frame, jnp.array([1]), jnp.array([-1]), pad=2)
    np.testing.assert_array_equal(out[0, 0], [[3, 3, 4], [6, 6, 7], [6, 6, 7]])
    out = shift_frames(frame, jnp.array([-2]), jnp.array([2]), pad=2)
    np.testing.assert_array_equal(out[0, 0], [[2, 2, 2], [2, 2, 2], [2, 2, 2]])


def test_random_shift_matches_numpy_and_moves_every_frame_of_a_sample_alike():
    depth = np.asarray(jax.random.randint(jax.random.PRNGKey(3), (16, 3, 6, 9), 0, 256),
                       np.uint8)
    key = jax.random.PRNGKey(11)
    dy, dx = np.asarray(shift_offsets(key, 16, 2))
    np.testing.assert_array_equal(random_shift(key, jnp.asarray(depth), 2),
                                  numpy_shift(depth, dy, dx))
    assert random_shift(key, jnp.asarray(depth), 2).dtype == jnp.uint8


def test_offsets_span_the_range_and_follow_the_key():
    offsets = np.asarray(shift_offsets(jax.random.PRNGKey(0), 4000, 2))
    assert offsets.min() == -2 and offsets.max() == 2
    assert set(np.unique(offsets)) == {-2, -1, 0, 1, 2}
    np.testing.assert_array_equal(offsets, shift_offsets(jax.random.PRNGKey(0), 4000, 2))
    assert not np.array_equal(offsets, shift_offsets(jax.random.PRNGKey(1), 4000, 2))


def test_pad_zero_is_the_identity():
    depth = jnp.ones((2, 3, 4, 5), jnp.uint8)
    assert random_shift(jax.random.PRNGKey(0), depth, 0) is depth


def test_the_config_refuses_a_negative_shift():
    from wayfinder_jax.agent.train_config import TrainConfig

    with pytest.raises(ValueError, match="shift_pixels"):
        TrainConfig(map="mini", shift_pixels=-1)


@pytest.mark.slow  # compiles the replay sampler on mini; the shift itself stays quick above
def test_the_sampler_shifts_depth_only_each_observation_by_its_own_key(mini_grid):
    from wayfinder_jax import WayFinderEnv, make_paths
    from wayfinder_jax.agent.replay import Transition, replay_add, replay_init, sample_batch

    paths = make_paths("mini", "all", 4, levels=range(2, 4), show_progress=False)
    params = WayFinderEnv.make_params(mini_grid, paths.to_pathset(mini_grid))
    states = jnp.arange(40, 80, dtype=jnp.int32) * 7 % mini_grid.next_state.shape[0]
    steps = Transition(states=jnp.stack([states, states - 1, states - 2, states - 3], 1),
                       target=jnp.zeros((40, 2)), action=states % 20,
                       reward=states.astype(jnp.float32), terminated=states % 3 == 0)
    buffer = replay_add(replay_init(64), steps)
    key, augment = jax.random.PRNGKey(5), jax.random.PRNGKey(6)
    sample = lambda pixels: sample_batch(key, augment, buffer, params, 32, n_step=1,  # noqa: E731
                                         stride=1, gamma=0.95, mirror_prob=0.0,
                                         goal_frame="body", shift_pixels=pixels)
    plain, shifted = sample(0), sample(2)
    for field in ("action", "reward", "discount"):
        np.testing.assert_array_equal(getattr(plain, field), getattr(shifted, field))
    for i, name in enumerate(("obs_tm1", "obs_t")):
        a, b = getattr(plain, name), getattr(shifted, name)
        np.testing.assert_array_equal(a.vector, b.vector)
        dy, dx = shift_offsets(jax.random.fold_in(augment, 2 + i), 32, 2)
        np.testing.assert_array_equal(b.depth, shift_frames(a.depth, dy, dx, 2))
        assert not np.array_equal(a.depth, b.depth)
