"""Optimal paths: labels against an independent breadth-first search, splits, sampling."""

from __future__ import annotations

from collections import deque

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wayfinder_jax import make_paths
from wayfinder_jax.paths import (
    BUCKETS,
    PathRecords,
    load_paths,
    optimal_counts,
    sample_path,
    sample_path_at_level,
)


def bfs_actions(grid, start: int, goal_xy) -> int:
    """Plain breadth-first search over next_state: fewest actions to within 4 m of goal."""
    xy = grid.state_xy()
    near = np.hypot(*(xy - np.asarray(goal_xy, np.float32)).T) <= 4.0
    seen, queue = {start: 0}, deque([start])
    while queue:
        s = queue.popleft()
        if near[s]:
            return seen[s]
        for t in grid.next_state[s]:
            if int(t) not in seen:
                seen[int(t)] = seen[s] + 1
                queue.append(int(t))
    return -1


@pytest.fixture(scope="module")
def mini_all():
    return make_paths("mini", "all", 5, levels=range(2, 7), seed=3, show_progress=False)


def test_labels_match_independent_bfs(mini_grid, mini_all):
    for i in range(0, len(mini_all), 3):
        start = mini_grid.state_of(mini_all.start_x[i], mini_all.start_y[i],
                                   mini_all.start_heading[i])
        goal = (mini_all.goal_x[i], mini_all.goal_y[i])
        assert bfs_actions(mini_grid, start, goal) == mini_all.optimal[i]


def test_optimal_counts_every_state(mini_grid):
    """The vectorized relaxation labels every state as the plain BFS does."""
    xy = mini_grid.state_xy()
    goal = np.array([12.0, -6.0], np.float32)
    goal_states = (np.hypot(*(xy - goal).T) <= 4.0)[None]
    dist = np.asarray(optimal_counts(jnp.asarray(mini_grid.next_state), jnp.asarray(goal_states),
                                     jnp.ones_like(jnp.asarray(goal_states)), 8))[0]
    rng = np.random.default_rng(0)
    for s in rng.choice(mini_grid.num_states, 40, replace=False):
        expected = bfs_actions(mini_grid, int(s), goal)
        assert dist[s] == (expected if 0 <= expected <= 8 else np.iinfo(np.int16).max)


def test_spread_and_determinism(mini_all):
    counts = np.bincount(mini_all.optimal, minlength=7)[2:]
    np.testing.assert_array_equal(counts, [5] * 5)
    again = make_paths("mini", "all", 5, levels=range(2, 7), seed=3, show_progress=False)
    np.testing.assert_array_equal(again.start_x, mini_all.start_x)
    np.testing.assert_array_equal(again.goal_y, mini_all.goal_y)
    other = make_paths("mini", "all", 5, levels=range(2, 7), seed=4, show_progress=False)
    assert not np.array_equal(other.start_x, mini_all.start_x)
    start = np.stack([mini_all.start_x, mini_all.start_y], 1)
    goal = np.stack([mini_all.goal_x, mini_all.goal_y], 1)
    assert (np.hypot(*(start - goal).T) > 4).all()


def test_region_splits(mini_grid):
    val = make_paths("mini", "val", 2, levels=range(2, 5), seed=0, show_progress=False)
    test = make_paths("mini", "test", 2, levels=range(2, 5), seed=0, show_progress=False)
    train = make_paths("mini", "train", 2, levels=range(2, 5), seed=0, show_progress=False)
    inside = lambda x, y: (x < 0) & (y >= 0)
    assert inside(val.start_x, val.start_y).all() and inside(val.goal_x, val.goal_y).all()
    assert (~inside(train.start_x, train.start_y)).all()
    assert (~inside(train.goal_x, train.goal_y)).all()
    assert (inside(test.start_x, test.start_y) != inside(test.goal_x, test.goal_y)).all()


def test_save_load_and_pathset(tmp_path, mini_grid, mini_all):
    file = tmp_path / "p.npz"
    mini_all.save(file)
    loaded = PathRecords.load(file)
    np.testing.assert_array_equal(loaded.optimal, mini_all.optimal)
    assert loaded.meta == mini_all.meta
    ps = loaded.to_pathset(mini_grid)
    assert (np.diff(np.asarray(ps.optimal)) >= 0).all()
    keys = jax.random.split(jax.random.PRNGKey(0), 256)
    starts, goals, limits = jax.vmap(sample_path, in_axes=(0, None, None))(keys, ps, 8.0)
    assert len(set(np.asarray(starts).tolist())) > 10
    np.testing.assert_array_equal(np.asarray(limits) % 8, 0)
    _, _, lim4 = jax.vmap(sample_path_at_level, in_axes=(0, None, None, None))(keys, ps, 4, 4.0)
    np.testing.assert_array_equal(np.asarray(lim4), 16)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable path set"):
        PathRecords.load(tmp_path / "bad.npz")


def test_bad_split_and_missing_set():
    with pytest.raises(ValueError, match="unknown split"):
        make_paths("mini", "nope", 1)
    with pytest.raises(ValueError, match="no committed"):
        load_paths("mini", "nope")
    assert [b[0] for b in BUCKETS] == ["<=4", "5-13", ">=14"]


@pytest.mark.parametrize("name", ["neighborhood", "blocks", "city", "coastline"])
def test_committed_test_sets(name):
    """At least 1,100 paths, even over levels 2-16, labels re-derived for a sample."""
    from wayfinder_jax import load_map
    from wayfinder_jax.world.grid import Region, region_tables

    records = load_paths(name, "test")
    world = load_map(name)
    assert records.meta["map_sha256"] == world.sha256()
    assert len(records) >= 1100
    np.testing.assert_array_equal(np.bincount(records.optimal)[2:17], [74] * 15)
    inside = lambda x, y: (x < 0) & (y >= 0)
    if name == "neighborhood":
        assert (inside(records.start_x, records.start_y)
                != inside(records.goal_x, records.goal_y)).all()
        val = load_paths(name, "val")
        assert inside(val.start_x, val.start_y).all() and inside(val.goal_x, val.goal_y).all()
    _, cell_index, cells, nxt = region_tables(world, Region.whole(world))
    xy = np.repeat(cells + np.asarray(world.origin), 4, axis=0).astype(np.float32)
    pick = np.random.default_rng(0).choice(len(records), 4, replace=False)
    goals = np.stack([records.goal_x[pick], records.goal_y[pick]], 1).astype(np.float32)
    near = np.hypot(xy[None, :, 0] - goals[:, None, 0], xy[None, :, 1] - goals[:, None, 1]) <= 4
    dist = np.asarray(optimal_counts(jnp.asarray(nxt), jnp.asarray(near),
                                     jnp.ones(near.shape, bool), 16))
    for g, i in enumerate(pick):
        ix, iy = records.start_x[i] - world.origin[0], records.start_y[i] - world.origin[1]
        s = cell_index[ix, iy] * 4 + records.start_heading[i] // 90
        assert dist[g, s] == records.optimal[i]


def test_committed_val_set_regenerates():
    """`wayfinder paths --write-reference` reproduces the committed arrays (same seed)."""
    from wayfinder_jax.paths import COMMITTED_SETS

    split, per_level = COMMITTED_SETS[("neighborhood", "val")]
    fresh = make_paths("neighborhood", split, per_level, seed=0, show_progress=False)
    committed = load_paths("neighborhood", "val")
    for field in ("start_x", "start_y", "start_heading", "goal_x", "goal_y", "optimal"):
        np.testing.assert_array_equal(getattr(fresh, field), getattr(committed, field))
