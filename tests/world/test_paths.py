"""Optimal paths: labels against an independent breadth-first search, splits, sampling,
per-goal caps, land-only pools, map identity checks, committed sets, rank correlation."""

from __future__ import annotations

import dataclasses
import json
from collections import deque

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wayfinder_jax import make_paths
from wayfinder_jax.base.config import REACH_RADIUS_M
from wayfinder_jax.paths.committed import (
    COMMITTED_SETS,
    SetSpec,
    load_paths,
    make_committed_set,
    write_committed_sets,
)
from wayfinder_jax.paths.generate import land_cells, optimal_counts, within_distance
from wayfinder_jax.paths.pathset import sample_path, sample_path_at_level
from wayfinder_jax.paths.records import BUCKETS, COLUMNS, PathRecords
from wayfinder_jax.world.grid import Region
from wayfinder_jax.world.maps import TERRAIN_GRASS, TERRAIN_WATER, Map

inside = lambda x, y: (x < 0) & (y >= 0)  # the north-west quadrant of the reference maps


def goals_of(records) -> np.ndarray:
    return np.stack([records.goal_x, records.goal_y], 1)


def min_goal_distance(a, b) -> float:
    """Smallest distance between a goal of set `a` and a goal of set `b`."""
    d = goals_of(a)[:, None, :] - goals_of(b)[None, :, :]
    return float(np.hypot(d[..., 0], d[..., 1]).min())


def per_goal_counts(records) -> np.ndarray:
    return np.unique(goals_of(records), axis=0, return_counts=True)[1]


def one_start_per_goal_and_level(records) -> bool:
    keyed = np.stack([records.goal_x, records.goal_y, records.optimal], 1)
    return len(np.unique(keyed, axis=0)) == len(records)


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
    assert inside(val.start_x, val.start_y).all() and inside(val.goal_x, val.goal_y).all()
    assert (~inside(train.start_x, train.start_y)).all()
    assert (~inside(train.goal_x, train.goal_y)).all()
    assert (inside(test.start_x, test.start_y) != inside(test.goal_x, test.goal_y)).all()


@pytest.mark.slow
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


def _rewrite(src, dst, **changes):
    """A copy of the path set `src` with some members replaced or added."""
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    np.savez(dst, **{**arrays, **changes})
    return dst


def test_a_path_set_column_is_never_cast_silently(tmp_path, mini_all):
    src = tmp_path / "p.npz"
    mini_all.save(src)
    goal = np.asarray(mini_all.goal_x, np.float64)
    goal[3] = np.nan  # a NaN goal became INT_MIN, a silent failure
    with pytest.raises(ValueError, match=r"column 'goal_x' holds nan at row 3"):
        PathRecords.load(_rewrite(src, tmp_path / "nan.npz", goal_x=goal))
    wrapped = np.asarray(mini_all.start_x, np.int64) + 2 ** 32  # aliased to another path
    with pytest.raises(ValueError, match="'start_x' holds values outside int32"):
        PathRecords.load(_rewrite(src, tmp_path / "wrap.npz", start_x=wrapped))
    half = np.asarray(mini_all.goal_y, np.float32) + 0.5
    with pytest.raises(ValueError, match="whole numbers"):
        PathRecords.load(_rewrite(src, tmp_path / "half.npz", goal_y=half))
    exact = np.asarray(mini_all.goal_y, np.float64)  # whole floats are fine
    np.testing.assert_array_equal(
        PathRecords.load(_rewrite(src, tmp_path / "f.npz", goal_y=exact)).goal_y,
        mini_all.goal_y)


def test_a_path_set_is_checked_before_it_is_inflated(tmp_path, mini_all):
    src = tmp_path / "p.npz"
    mini_all.save(src)
    huge = np.ones((1 << 22) + 1, np.uint8)  # 4 MB on disk, one row too many
    with pytest.raises(ValueError, match=r"'optimal' must be a column of at most 4,194,304"):
        PathRecords.load(_rewrite(src, tmp_path / "huge.npz", optimal=huge))
    grid_member = np.zeros((3, 3), np.int32)
    with pytest.raises(ValueError, match=r"member 'extra' must be a column"):
        PathRecords.load(_rewrite(src, tmp_path / "2d.npz", extra=grid_member))
    optimal = np.asarray(mini_all.optimal).copy()
    optimal[0] = 10 ** 6  # an episode of 8 million steps
    with pytest.raises(ValueError, match="optimal action counts must be <= 1024"):
        PathRecords.load(_rewrite(src, tmp_path / "long.npz", optimal=optimal))


def test_a_set_is_saved_under_the_name_given(tmp_path, mini_all):
    mini_all.save(tmp_path / "set.bin")  # `paths --out set.bin` once wrote set.bin.npz
    assert sorted(p.name for p in tmp_path.iterdir()) == ["set.bin"]
    assert len(PathRecords.load(tmp_path / "set.bin")) == len(mini_all)


def test_path_set_files_are_checked(tmp_path, mini_paths_file):
    good = PathRecords.load(mini_paths_file)
    cols = {k: getattr(good, k) for k in COLUMNS}
    np.savez(tmp_path / "ragged.npz", **{**cols, "goal_x": cols["goal_x"][:-1]},
             meta=np.asarray(json.dumps(good.meta)))
    with pytest.raises(ValueError, match="columns differ in length"):
        PathRecords.load(tmp_path / "ragged.npz")
    np.savez(tmp_path / "zero.npz", **{**cols, "optimal": np.zeros_like(cols["optimal"])},
             meta=np.asarray(json.dumps(good.meta)))
    with pytest.raises(ValueError, match="optimal action counts must be >= 1"):
        PathRecords.load(tmp_path / "zero.npz")


def test_a_path_set_holding_a_path_twice_is_refused_at_load(tmp_path, mini_all):
    rows = np.r_[np.arange(len(mini_all)), 3]  # path 3 again, as the last row
    twice = mini_all.take(rows)
    twice.save(tmp_path / "twice.npz")
    with pytest.raises(ValueError, match=rf"twice.npz: rows 3 and {len(mini_all)} are the same "
                                         rf"path \(.+->.+\); a path set holds each path once"):
        PathRecords.load(tmp_path / "twice.npz")
    cols = {k: getattr(twice, k) for k in COLUMNS}  # the same start and goal, another count
    cols["optimal"] = cols["optimal"] + (np.arange(len(rows)) == len(mini_all))
    PathRecords(meta=twice.meta, **cols).save(tmp_path / "relabelled.npz")
    with pytest.raises(ValueError, match="are the same path"):
        PathRecords.load(tmp_path / "relabelled.npz")
    mini_all.save(tmp_path / "once.npz")
    assert len(PathRecords.load(tmp_path / "once.npz")) == len(mini_all)


def test_generated_path_sets_hold_no_duplicates():
    # goals drawn with replacement: a tiny pool makes repeated goals certain
    records = make_paths("mini", "all", 30, levels=range(2, 4), seed=5, goals_per_batch=2,
                         show_progress=False)
    keys = list(zip(records.start_x, records.start_y, records.start_heading, records.goal_x,
                    records.goal_y, strict=True))
    assert len(keys) == 60 and len(set(keys)) == 60
    assert records.meta["goals"] < 60  # goals do repeat


def test_bad_split_and_missing_set():
    with pytest.raises(ValueError, match="unknown split"):
        make_paths("mini", "nope", 1)
    with pytest.raises(ValueError, match="goals_per_batch and max_goals must be >= 1"):
        make_paths("mini", "all", 1, goals_per_batch=0)  # once looped forever
    with pytest.raises(ValueError, match="levels must be at most 1024"):
        make_paths("mini", "all", 1, levels=range(2, 30000))  # once ran out of memory
    with pytest.raises(ValueError, match="no committed"):
        load_paths("mini", "nope")
    assert [b[0] for b in BUCKETS] == ["<=4", "5-13", ">=14"]


def test_original_layout_is_unchanged():
    """Without `max_per_goal` the sets are those of the original sampler (seeded caches,
    the demo's numbers): pinned from it; all six paths share one goal."""
    r = make_paths("mini", "test", 2, levels=range(2, 5), seed=3, show_progress=False)
    np.testing.assert_array_equal(r.start_x, [-2, -18, -14, -20, -20, -5])
    np.testing.assert_array_equal(r.start_y, [2, 3, 1, 8, 16, 15])
    np.testing.assert_array_equal(r.start_heading, [0, 270, 0, 0, 180, 90])
    np.testing.assert_array_equal(r.goal_x, [14] * 6)
    np.testing.assert_array_equal(r.goal_y, [-4] * 6)
    np.testing.assert_array_equal(r.optimal, [2, 2, 3, 3, 4, 4])
    assert r.meta["goals"] == 1


@pytest.fixture(scope="module")
def mini_capped():
    return make_paths("mini", "test", 6, levels=range(2, 7), seed=0, per_goal_level=1,
                      max_per_goal=2, show_progress=False)


def test_per_goal_cap_and_distinct_goals(mini_capped):
    r = mini_capped
    assert len(r) == 30
    np.testing.assert_array_equal(np.bincount(r.optimal)[2:], [6] * 5)
    counts = per_goal_counts(r)
    assert counts.max() <= 2
    assert r.meta["goals"] == len(counts) >= 15  # 30 paths, at most 2 per goal
    assert one_start_per_goal_and_level(r)  # per_goal_level=1: each level has 6 goals
    assert r.meta["max_per_goal"] == 2 and r.meta["per_goal_level"] == 1
    assert (inside(r.start_x, r.start_y) != inside(r.goal_x, r.goal_y)).all()
    with pytest.raises(ValueError, match="max_per_goal must be >= 1"):
        make_paths("mini", "test", 1, levels=range(2, 3), max_per_goal=0)


def test_capped_levels_are_drawn_at_random(mini_capped):
    """Goals fill random levels among those they can fill, not their lowest ones: with the
    levels filled in ascending order, a 2-path goal's pair would be its two lowest."""
    r = mini_capped
    pairs = [np.sort(r.optimal[(r.goal_x == gx) & (r.goal_y == gy)])
             for gx, gy in np.unique(goals_of(r), axis=0)]
    gaps = [p[1] - p[0] for p in pairs if len(p) == 2]
    assert len(gaps) >= 5 and max(gaps) >= 2


def test_capped_determinism(mini_capped):
    again = make_paths("mini", "test", 6, levels=range(2, 7), seed=0, per_goal_level=1,
                       max_per_goal=2, show_progress=False)
    for field in ("start_x", "start_y", "start_heading", "goal_x", "goal_y", "optimal"):
        np.testing.assert_array_equal(getattr(again, field), getattr(mini_capped, field))
    other = make_paths("mini", "test", 6, levels=range(2, 7), seed=1, per_goal_level=1,
                       max_per_goal=2, show_progress=False)
    assert not np.array_equal(goals_of(other), goals_of(mini_capped))


def test_within_distance_disk():
    """Cells within 2 m of one cell: the 13 offsets with dx^2 + dy^2 <= 4."""
    mask = np.zeros((9, 9), bool)
    mask[4, 4] = True
    near = within_distance(mask, 2.0)
    assert near.sum() == 13
    assert near[4, 2] and near[5, 5] and not near[5, 6] and not near[2, 3]
    corner = np.zeros((5, 5), bool)
    corner[0, 0] = True  # clipped at the array border
    assert within_distance(corner, 1.5).sum() == 4


def coast_map() -> Map:
    """30 x 30 m, no obstacles: sea for ix < 15 with a one-cell islet at [2, 2], land after."""
    terrain = np.full((30, 30), TERRAIN_WATER, np.uint8)
    terrain[15:] = TERRAIN_GRASS
    terrain[2, 2] = TERRAIN_GRASS
    empty = np.zeros((30, 30, 1), np.float32)
    return Map("coast-test", empty, empty, terrain, (-15, -15))


def test_land_cells_and_land_only_paths():
    world = coast_map()
    ix, iy = np.meshgrid(np.arange(30), np.arange(30), indexing="ij")
    expected = (ix >= 15 - 6) | (np.hypot(ix - 2, iy - 2) <= 6)  # land, shore, islet shore
    np.testing.assert_array_equal(land_cells(world), expected)
    # 21 land/shore columns, and the islet disk clipped at ix, iy >= 0: 63 offsets with
    # dx, dy >= -2 and dx^2 + dy^2 <= 36 (per dx from -2 to 6: 8 8 9 8 8 8 7 6 1)
    assert expected.sum() == 21 * 30 + 63
    r = make_paths(world, "all", 10, levels=range(2, 5), seed=0, per_goal_level=1,
                   max_per_goal=1, land_only=True, show_progress=False)
    assert r.meta["land_only"] and r.meta["goals"] == 30
    for x, y in ((r.goal_x, r.goal_y), (r.start_x, r.start_y)):
        assert expected[x + 15, y + 15].all()
    assert (r.goal_x + 15 < 15).any()  # shore goals are drawn too, not only dry land
    free = make_paths(world, "all", 10, levels=range(2, 5), seed=0, per_goal_level=1,
                      max_per_goal=1, show_progress=False)
    assert not expected[free.goal_x + 15, free.goal_y + 15].all()  # open sea without it
    dry = Map("dry", world.lo, world.hi, np.full((30, 30), TERRAIN_WATER, np.uint8),
              (-15, -15))
    with pytest.raises(ValueError, match="no free cells for split 'all' on land"):
        make_paths(dry, "all", 1, levels=range(2, 3), land_only=True, show_progress=False)


def test_map_hash_and_region_checks(mini_grid, mini_all):
    other = dataclasses.replace(mini_grid, map_sha256="f" * 64)
    with pytest.raises(ValueError, match="paths --write-reference") as err:
        mini_all.to_pathset(other)
    assert mini_all.meta["map_sha256"] in str(err.value) and "f" * 64 in str(err.value)
    assert "'mini'" in str(err.value)
    with pytest.raises(ValueError, match="f{64}"):
        mini_all.start_states(other)
    corner = make_paths("mini", "all", 1, levels=range(2, 4), region=Region(-20, -20, 0, 0),
                        show_progress=False)
    with pytest.raises(ValueError, match=r"region \[-20, -20, 0, 0\].*\[-20, -20, 20, 20\]"):
        corner.to_pathset(mini_grid)
    bare = PathRecords(mini_all.start_x, mini_all.start_y, mini_all.start_heading,
                       mini_all.goal_x, mini_all.goal_y, mini_all.optimal, {"map": "mini"})
    with pytest.raises(ValueError, match="carries no map sha256.*" + mini_grid.map_sha256):
        bare.to_pathset(mini_grid)
    made = PathRecords.on_grid(mini_grid, 11, 4, 180, 16, 17, 5, note="hand-made")
    assert made.meta["map_sha256"] == mini_grid.map_sha256 and made.meta["note"] == "hand-made"
    assert int(made.to_pathset(mini_grid).start[0]) == mini_grid.state_of(11, 4, 180)


def test_val_cross_avoids_given_goals(mini_capped):
    val = make_paths("mini", "val_cross", 4, levels=range(2, 6), seed=0, per_goal_level=1,
                     max_per_goal=1, avoid_goals=goals_of(mini_capped), show_progress=False)
    assert min_goal_distance(val, mini_capped) > REACH_RADIUS_M
    assert (inside(val.start_x, val.start_y) != inside(val.goal_x, val.goal_y)).all()
    assert val.meta["goals"] == len(val) == 16
    assert val.meta["avoided_goals"] == mini_capped.meta["goals"]
    plain = make_paths("mini", "val_cross", 4, levels=range(2, 6), seed=0, per_goal_level=1,
                       max_per_goal=1, show_progress=False)
    assert min_goal_distance(plain, mini_capped) <= REACH_RADIUS_M  # the option matters
    with pytest.raises(ValueError, match="off the map"):
        make_paths("mini", "val_cross", 1, levels=range(2, 3), avoid_goals=[(100, 0)])


def test_write_committed_sets_by_name(tmp_path, monkeypatch):
    """Only the named maps are written; the avoiding set is made after the avoided one."""
    import wayfinder_jax.paths.committed as paths_mod

    sets = {("mini", "val"): SetSpec("val_cross", 2, levels=(2, 3, 4), max_per_goal=1,
                                     avoid="test"),
            ("mini", "test"): SetSpec("test", 3, levels=(2, 3, 4), max_per_goal=2),
            ("neighborhood", "test"): SetSpec("test", 74)}
    monkeypatch.setattr(paths_mod, "COMMITTED_SETS", sets)
    monkeypatch.setattr(paths_mod, "PATHS_DIR", tmp_path)
    written = write_committed_sets(["mini"], show_progress=False)
    assert sorted(f.name for f in written) == ["mini-test.npz", "mini-val.npz"]
    assert sorted(f.name for f in tmp_path.iterdir()) == ["mini-test.npz", "mini-val.npz"]
    test, val = load_paths("mini", "test"), load_paths("mini", "val")
    assert len(test) == 9 and len(val) == 6 and per_goal_counts(test).max() <= 2
    assert min_goal_distance(val, test) > REACH_RADIUS_M
    again = make_committed_set("mini", "val", show_progress=False)  # avoids the file's goals
    np.testing.assert_array_equal(goals_of(again), goals_of(val))
    with pytest.raises(ValueError, match="no committed path sets for maps"):
        write_committed_sets(["atlantis"])
    stale = dataclasses.replace(test, meta={**test.meta, "map_sha256": "0" * 64})
    stale.save(tmp_path / "mini-test.npz")  # as if the map had been regenerated since
    with pytest.raises(ValueError, match="sha256 0{64}, but the reference map has sha256 "
                                         + test.meta["map_sha256"]):
        load_paths("mini", "test")


@pytest.mark.parametrize("name", ["neighborhood", "blocks", "city", "coastline"])
def test_committed_test_sets(name):
    """At least 1,100 paths, even over levels 2-16, labels re-derived for a sample."""
    from wayfinder_jax import load_map
    from wayfinder_jax.world.grid import region_tables

    records = load_paths(name, "test")
    world = load_map(name)
    assert records.meta["map_sha256"] == world.sha256()
    assert len(records) >= 1100
    np.testing.assert_array_equal(np.bincount(records.optimal)[2:17], [74] * 15)
    if name == "neighborhood":
        assert (inside(records.start_x, records.start_y)
                != inside(records.goal_x, records.goal_y)).all()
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


@pytest.mark.parametrize("name", ["neighborhood", "blocks", "city", "coastline",
                                  "neighborhood-s24"])
def test_committed_test_set_layout(name):
    """One start per goal and level, at most 5 paths per goal (>= 222 goals); coastline's
    goals and starts on land or shore."""
    records = load_paths(name, "test")
    spec = COMMITTED_SETS[(name, "test")]
    if records.meta.get("max_per_goal") != spec.max_per_goal:
        pytest.xfail(f"{name}-test.npz predates the many-goal layout; regenerate it with "
                     f"write_committed_sets([{name!r}]) once the map is final")
    counts = per_goal_counts(records)
    assert counts.max() <= 5 and records.meta["goals"] == len(counts) >= 222
    assert one_start_per_goal_and_level(records)
    assert records.meta["land_only"] == spec.land_only
    if spec.land_only:
        from wayfinder_jax import load_map

        world = load_map(name)
        land = land_cells(world)
        ox, oy = world.origin
        assert land[records.goal_x - ox, records.goal_y - oy].all()
        assert land[records.start_x - ox, records.start_y - oy].all()


def test_committed_neighborhood_val_set():
    """Built like the test split (crossing the quadrant border), one path per goal (450
    goals), every goal more than 4 m from every test goal, from another seed stream."""
    val, test = load_paths("neighborhood", "val"), load_paths("neighborhood", "test")
    assert len(val) == 450 and val.meta["split"] == "val_cross"
    np.testing.assert_array_equal(np.bincount(val.optimal)[2:17], [30] * 15)
    assert val.meta["goals"] == len(per_goal_counts(val)) == 450
    assert test.meta["goals"] == len(per_goal_counts(test)) == 292
    assert (inside(val.start_x, val.start_y) != inside(val.goal_x, val.goal_y)).all()
    assert min_goal_distance(val, test) > REACH_RADIUS_M
    assert val.meta["map_sha256"] == test.meta["map_sha256"]


def test_committed_neighborhood_val_far_set():
    """issue 38's selection set: built like the test split, 900 paths, one per goal, every goal
    at least 20 m from every test goal (so no choice looks at a test neighbourhood), from its
    own seed (1), pinned by content."""
    far, test = load_paths("neighborhood", "val-far"), load_paths("neighborhood", "test")
    assert len(far) == 900 and far.meta["split"] == "val_cross" and far.meta["seed"] == 1
    np.testing.assert_array_equal(np.bincount(far.optimal)[2:17], [60] * 15)
    assert far.meta["goals"] == len(per_goal_counts(far)) == 900
    assert (inside(far.start_x, far.start_y) != inside(far.goal_x, far.goal_y)).all()
    assert min_goal_distance(far, test) >= 20.0 and far.meta["avoid_radius_m"] == 20.0
    assert far.content_sha256() == (
        "bcb9586dfbac2fa3cc4d45035ea7cdee78cae6a95b70bb2c0f3ab2a3e22d8c72")


def test_the_avoid_radius_widens_the_gap():
    mini_test = make_paths("mini", "all", 6, levels=range(2, 5), seed=0, max_per_goal=1,
                           per_goal_level=1, show_progress=False)
    near, wide = (make_paths("mini", "val_cross", 3, levels=range(2, 4), seed=0,
                             per_goal_level=1, max_per_goal=1, avoid_goals=goals_of(mini_test),
                             avoid_radius_m=r, show_progress=False) for r in (4.0, 8.0))
    assert min_goal_distance(near, mini_test) < 8.0 <= min_goal_distance(wide, mini_test)
    assert wide.meta["avoid_radius_m"] == 8.0 and "avoid_radius_m" not in near.meta


@pytest.mark.slow
def test_committed_neighborhood_val_set_regenerates():
    """`wayfinder paths --write-reference` reproduces the committed validation arrays (same
    seed, avoiding the committed test goals); about 20 s, the test set takes as long."""
    fresh = make_committed_set("neighborhood", "val", show_progress=False)
    committed = load_paths("neighborhood", "val")
    for field in ("start_x", "start_y", "start_heading", "goal_x", "goal_y", "optimal"):
        np.testing.assert_array_equal(getattr(fresh, field), getattr(committed, field))
    assert fresh.meta == committed.meta
