"""`world/stats.py`: hand-derived figures on tiny synthetic maps, a brute-force reference on a
random map, the greedy figures on `mini`, and `wayfinder maps --stats`."""

from __future__ import annotations

import collections
import json

import jax.numpy as jnp
import numpy as np
import pytest

from wayfinder_jax.cli import main
from wayfinder_jax.experiments.map_difficulty import map_stats
from wayfinder_jax.paths.generate import make_paths
from wayfinder_jax.paths.records import PathRecords
from wayfinder_jax.world.grid import DIRECTIONS, transition_grid
from wayfinder_jax.world.maps import Map, save_map
from wayfinder_jax.world.stats import (
    axis_runs,
    clearance,
    dead_end_cells,
    route_lengths,
)


def make_map(blocked: np.ndarray, name: str = "synthetic") -> Map:
    """A map whose blocked cells hold one [0, 5] m obstacle (it overlaps the flight band)."""
    hi = np.where(blocked, 5.0, 0.0).astype(np.float32)[..., None]
    return Map(name, np.zeros_like(hi), hi, np.zeros(blocked.shape, np.uint8), (0, 0))


def u_map() -> np.ndarray:
    """60 x 60 open, with a U open to the west: arms y = 25 and y = 35 for x 20..30, back
    wall x = 30 for y 25..35 (origin (0, 0): grid index = world x, y)."""
    b = np.zeros((60, 60), bool)
    b[20:31, 25] = b[20:31, 35] = True
    b[30, 25:36] = True
    return b


def records_on(world: Map, rows, **meta) -> PathRecords:
    cols = np.asarray(rows, np.int32).T  # start x, y, heading, goal x, y, optimal
    return PathRecords(*cols, meta={"map": world.name, "map_sha256": world.sha256(),
                                    "region": list(world.bounds), **meta})


def test_straight_corridor():
    # 50 x 3, the middle row free: clearance 1 everywhere; runs +x 49 - x, -x x, +-y 0;
    # closed (run < 20) in +-y always, in +x for x >= 30, in -x for x < 20: a dead end
    # everywhere but x 20..29.
    b = np.ones((50, 3), bool)
    b[:, 1] = False
    s = map_stats(make_map(b))
    assert s["free_fraction"] == round(50 / 150, 4)
    assert s["clearance_m"] == {"p10": 1.0, "p50": 1.0, "p90": 1.0}
    assert s["dead_end_share"] == 0.8
    x = np.arange(50)
    runs = axis_runs(b)[:, :, 1]
    np.testing.assert_array_equal(runs, np.stack([49 - x, 0 * x, x, 0 * x]))
    expected = np.percentile(np.concatenate([49 - x, x, 0 * x, 0 * x]), 50)
    assert s["free_run_m"] == {"p50": expected} and expected == 0
    assert s["paths"] is None and s["greedy"] is None and s["route_over_manhattan"] is None


def test_open_square():
    # 41 x 41, nothing blocks: one axis direction per axis is closed except on the middle
    # lines (x or y = 20), where neither is: no dead ends. Clearance (the bound blocks):
    # min(x + 1, 41 - x, y + 1, 41 - y). Each direction's runs are 0..40, 41 times each.
    s = map_stats(make_map(np.zeros((41, 41), bool)))
    assert s["free_fraction"] == 1.0 and s["dead_end_share"] == 0.0
    i = np.arange(41)
    ring = np.minimum(np.minimum(i + 1, 41 - i)[:, None], np.minimum(i + 1, 41 - i)[None, :])
    np.testing.assert_array_equal(clearance(np.zeros((41, 41), bool)), ring)
    assert s["clearance_m"] == {f"p{q}": float(np.percentile(ring, q)) for q in (10, 50, 90)}
    # 160, 152, 144, 136, 128, 120 cells at clearance 1..6 m: 840 < 1681 / 2, so p50 = 7
    assert s["clearance_m"]["p50"] == 7.0 and s["free_run_m"]["p50"] == 20.0
    # 39 x 39: the middle lines (x or y = 19) are closed both ways along their axis
    assert map_stats(make_map(np.zeros((39, 39), bool)))["dead_end_share"] == round(
        77 / 39**2, 4)


def test_u_shaped_dead_end():
    b = u_map()
    dead = dead_end_cells(b)
    # inside: back wall and both arms within 20 cells, the opening 21+ cells away
    assert dead[29, 30] and dead[25, 30] and dead[21, 30]
    # outside: at x 19 the arms are behind; at (10, 30) y is open both ways
    assert not dead[19, 30] and not dead[10, 30] and not dead[45, 45]
    world = make_map(b, "u")
    # (25, 30) -> (36, 30) behind the back wall: west 6 to x 19, north 6 round the arm,
    # then 17 east and 6 south: 35 cells for a Manhattan distance of 11. An open path: 10 / 10.
    np.testing.assert_array_equal(
        route_lengths(~b, [[25, 30], [5, 5], [30, 30], [5, 5]],
                      [[36, 30], [5, 15], [5, 5], [5, 5]]), [35, 10, -1, 0])
    paths = records_on(world, [[25, 30, 0, 36, 30, 6], [5, 5, 90, 5, 15, 1]], split="test")
    s = map_stats(world, paths)
    ratios = np.array([35 / 11, 1.0])
    assert s["route_over_manhattan"] == {"p50": round(float(np.percentile(ratios, 50)), 4),
                                         "p99": round(float(np.percentile(ratios, 99)), 4),
                                         "paths": 2}
    # greedy: forward 4 to (29, 30), 7 m from the goal behind the wall, and stuck; the open
    # path flies forward 8 north, to 2 m from its goal (optimal counts: 6 and 1)
    assert s["greedy"]["success_rate"] == 0.5 and s["greedy"]["episodes"] == 2
    # Goal-clustered, two paths on two goals: Wilson at n (G - 1) / G = 1 episode, by hand:
    # centre (0.5 + z^2/2) / (1 + z^2) = 0.5, half-width z sqrt(0.25 + z^2/4) / (1 + z^2)
    # = 1.96 x 1.100174 / 4.841459 = 0.445379; Wilson of 1 of 2 beside it: 0.5 -+ 0.405469.
    # A bucket of one path (one goal) keeps Wilson's: of 1 of 1, lo 0.603275 - 0.396725.
    assert s["greedy"]["success_rate_ci95"] == pytest.approx([0.054621, 0.945379], abs=1e-6)
    assert s["greedy"]["success_rate_ci95_wilson"] == pytest.approx([0.094531, 0.905469],
                                                                    abs=1e-6)
    buckets = s["greedy"]["buckets"]
    one = pytest.approx([0.206549, 1.0], abs=1e-6)
    assert buckets["<=4"] == {"episodes": 1, "success_rate": 1.0, "success_rate_ci95": one,
                              "success_rate_ci95_wilson": one}
    none = pytest.approx([0.0, 0.793451], abs=1e-6)
    assert buckets["5-13"] == {"episodes": 1, "success_rate": 0.0, "success_rate_ci95": none,
                               "success_rate_ci95_wilson": none}
    assert buckets[">=14"] == {"episodes": 0, "success_rate": None, "success_rate_ci95": None,
                               "success_rate_ci95_wilson": None}


def walk_runs(blocked):
    """Plain loops: free cells ahead of every cell along every heading."""
    nx, ny = blocked.shape
    runs = np.zeros((4, nx, ny), int)
    for h, (dx, dy) in enumerate(DIRECTIONS):
        for x in range(nx):
            for y in range(ny):
                k = 0
                while (0 <= x + (k + 1) * dx < nx and 0 <= y + (k + 1) * dy < ny
                       and not blocked[x + (k + 1) * dx, y + (k + 1) * dy]):
                    k += 1
                runs[h, x, y] = k
    return runs


def brute_clearance(blocked):
    """Min distance from each cell to every blocked cell and every cell of the outer ring."""
    nx, ny = blocked.shape
    padded = np.pad(blocked, 1, constant_values=True)
    obstacles = np.argwhere(padded) - 1
    cells = np.argwhere(np.ones((nx, ny), bool))
    d = np.sqrt(((cells[:, None, :] - obstacles[None, :, :]) ** 2).sum(-1)).min(1)
    return d.reshape(nx, ny)


def bfs(free, start, goal):
    if not (free[tuple(start)] and free[tuple(goal)]):
        return -1
    dist = {tuple(start): 0}
    queue = collections.deque([tuple(start)])
    while queue:
        x, y = queue.popleft()
        if (x, y) == tuple(goal):
            return dist[(x, y)]
        for dx, dy in DIRECTIONS:
            n = (x + dx, y + dy)
            if 0 <= n[0] < free.shape[0] and 0 <= n[1] < free.shape[1] and free[n] \
                    and n not in dist:
                dist[n] = dist[(x, y)] + 1
                queue.append(n)
    return -1


def test_against_brute_force_on_a_random_map():
    rng = np.random.default_rng(3)
    b = rng.random((23, 31)) < 0.3
    free = ~b
    runs = walk_runs(b)
    np.testing.assert_array_equal(axis_runs(b)[:, free], runs[:, free])
    np.testing.assert_allclose(clearance(b)[free], brute_clearance(b)[free], rtol=1e-6)
    assert clearance(b)[b].max() == 0
    np.testing.assert_array_equal(dead_end_cells(b), free & ((runs < 20).sum(0) >= 3))
    s = map_stats(make_map(b))
    c = brute_clearance(b)[free]
    assert s["clearance_m"] == {f"p{q}": round(float(np.percentile(c, q)), 4)
                                for q in (10, 50, 90)}
    assert s["free_run_m"]["p50"] == float(np.percentile(runs[:, free], 50))
    assert s["dead_end_share"] == round(float(((runs < 20).sum(0) >= 3)[free].mean()), 4)
    assert s["free_fraction"] == round(float(free.mean()), 4)
    # routes: 70 pairs (3 words, padded), blocked ends and other components included
    start, goal = rng.integers(0, (23, 31), (70, 2)), rng.integers(0, (23, 31), (70, 2))
    want = [bfs(free, s_, g_) for s_, g_ in zip(start, goal, strict=True)]
    np.testing.assert_array_equal(route_lengths(free, start, goal), want)
    assert -1 in want and max(want) > 20  # the test can tell


@pytest.mark.slow
def test_greedy_figures_on_mini_without_a_depth_cache(mini_grid, tmp_path, monkeypatch):
    from wayfinder_jax.agent.greedy import GreedyPolicy
    from wayfinder_jax.base.intervals import clustered_wilson
    from wayfinder_jax.closedloop.evaluate import fly_episodes
    from wayfinder_jax.envs.env import WayFinderEnv

    records = make_paths("mini", "all", 3, levels=range(2, 7), show_progress=False)
    cache = tmp_path / "cache"
    monkeypatch.setenv("WAYFINDER_CACHE", str(cache))
    s = map_stats("mini", records)
    assert not (cache / "grids").exists()  # no depth cache built or read
    # the same paths flown on the depth grid cache
    params = WayFinderEnv.make_params(mini_grid, records.to_pathset(mini_grid))
    limit = np.ceil(8 * records.optimal).astype(np.int32)
    out = fly_episodes(GreedyPolicy(), params, jnp.asarray(mini_grid.states_of(
        records.start_x, records.start_y, records.start_heading)),
        jnp.asarray(np.stack([records.goal_x, records.goal_y], 1), jnp.float32),
        jnp.asarray(limit), slots=15)
    success = np.asarray(out.success)
    goals = [f"{x},{y}" for x, y in zip(records.goal_x, records.goal_y, strict=True)]
    assert s["greedy"]["success_rate"] == success.mean()
    assert s["greedy"]["success_rate_ci95"] == pytest.approx(clustered_wilson(success, goals))
    buckets = s["greedy"]["buckets"]
    assert buckets["<=4"]["episodes"] == 9 and buckets["5-13"]["episodes"] == 6
    short = records.optimal <= 4
    assert buckets["<=4"]["success_rate"] == success[short].mean()
    assert 0 < success.mean() < 1  # the paths tell successes from failures apart
    assert s["paths"] == 15 and s["route_over_manhattan"]["p50"] >= 1.0
    assert transition_grid("mini").depth.shape == (mini_grid.num_states, 0, 0)
    # mini has no committed test set: no path figures by default
    assert map_stats("mini")["greedy"] is None


def test_maps_stats_cli(tmp_path, capsys):
    world = make_map(u_map(), "u")
    save_map(world, tmp_path / "u.npz")
    paths = records_on(world, [[25, 30, 0, 36, 30, 6], [5, 5, 90, 5, 15, 1]], split="test")
    paths.save(tmp_path / "u-paths.npz")
    assert main(["maps", "--stats", "--map", str(tmp_path / "u.npz"), "--json"]) == 0
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert got["map"] == "u" and got["greedy"] is None  # a user map: no default path set
    assert main(["maps", "--stats", "--map", str(tmp_path / "u.npz"), "--paths",
                 str(tmp_path / "u-paths.npz")]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].startswith("| map | free | dead-end | clear p10 m |")
    assert table[2].startswith("| u | 0.991 |") and (
        "| 50.00% [5.46, 94.54] | 100.00% [20.65, 100.00] | 0.00% [0.00, 79.35] | - |"
        in table[2])
    assert main(["maps", "--stats", "--map", "mini", "--map", "u.npz", "--paths", "x"]) == 2
    assert "single --map" in capsys.readouterr().err
    assert main(["maps", "--map", "mini"]) == 2
    assert "go with --stats" in capsys.readouterr().err
