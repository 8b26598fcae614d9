"""The classical planner: exact shortest paths, waypoint rules, determinism, speed."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from bfs_reference import bfs_reference

from wayfinder_jax.highlevel.llm import LLMUnsupported, QueryContext
from wayfinder_jax.highlevel.planner import PlannerClient

ANSWER = re.compile(r"^\[STRATEGY\]: .+ \[WAYPOINT\]: \((-?\d+), (-?\d+)\)$")


def random_map(rng, nx=64, ny=64, p_free=0.5, p_occ=0.25):
    g = np.full((nx, ny), -1, np.int8)
    g[rng.random((nx, ny)) < p_free] = 0
    g[rng.random((nx, ny)) < p_occ] = 1
    return g


def waypoint_of(text: str) -> tuple[int, int]:
    m = ANSWER.match(text)
    assert m, text
    return int(m.group(1)), int(m.group(2))


@pytest.mark.parametrize("seed", range(6))
def test_matches_python_bfs_and_rules(seed):
    rng = np.random.default_rng(seed)
    g = random_map(rng)
    origin = (-20, 7)
    free = np.argwhere(g != 1)
    r, goal = free[rng.choice(len(free), 2, replace=False)]
    attempted = tuple((float(x + origin[0]), float(y + origin[1]))
                      for x, y in free[rng.choice(len(free), 3, replace=False)])
    ctx = QueryContext(global_map=g, origin=origin, pose=(r[0] + origin[0], r[1] + origin[1], 90.0),
                       goal=(goal[0] + origin[0], goal[1] + origin[1]), attempted=attempted)
    planner = PlannerClient()
    plan = planner.plan(ctx)
    trav = g != 1
    ref = bfs_reference(trav, tuple(goal))
    if ref[r[0], r[1]] < 0:
        assert plan.path_length is None and plan.method in ("nearest", "goal")
        return
    assert plan.path_length == ref[r[0], r[1]]
    cells = plan.route - np.asarray(origin)
    assert tuple(cells[0]) == tuple(r)
    steps = np.abs(np.diff(cells, axis=0)).sum(axis=1)
    assert np.all(steps == 1)
    assert np.all(np.diff(ref[cells[:, 0], cells[:, 1]]) == -1)
    wx, wy = plan.waypoint
    ix, iy = wx - origin[0], wy - origin[1]
    assert g[ix, iy] == 0
    assert np.hypot(ix - r[0], iy - r[1]) <= 32
    assert all(np.hypot(wx - ax, wy - ay) > 4 for ax, ay in attempted)
    if plan.method == "path":
        k = next(i for i, c in enumerate(cells) if tuple(c) == (ix, iy))
        for c in cells[k + 1:]:
            w = (c[0] + origin[0], c[1] + origin[1])
            good = g[c[0], c[1]] == 0 and all(np.hypot(w[0] - ax, w[1] - ay) > 4
                                              for ax, ay in attempted)
            assert not good, "a farther valid point on the path was skipped"
    text = planner.query("ignored", None, context=ctx).text
    assert waypoint_of(text) == plan.waypoint


def corridor_map():
    """40 x 30 free map with a wall at x = 20 open only at y in [25, 27]."""
    g = np.zeros((40, 30), np.int8)
    g[20, :25] = 1
    g[20, 28:] = 1
    return g


def test_goes_through_the_gap():
    ctx = QueryContext(global_map=corridor_map(), origin=(0, 0), pose=(10.0, 5.0, 0.0),
                       goal=(35.0, 5.0))
    plan = PlannerClient().plan(ctx)
    assert plan.method == "path" and plan.path_length == 25 + 20 + 20
    wx, wy = plan.waypoint
    assert np.hypot(wx - 10, wy - 5) <= 32
    assert any(tuple(p) in {(20, 25), (20, 26), (20, 27)} for p in plan.route)
    assert wx >= 20  # through the gap, not at the wall


def test_attempted_waypoints_are_avoided():
    planner = PlannerClient()
    base = dict(global_map=corridor_map(), origin=(0, 0), pose=(10.0, 5.0, 0.0), goal=(35.0, 5.0))
    first = planner.plan(QueryContext(**base)).waypoint
    second = planner.plan(QueryContext(**base, attempted=(first,))).waypoint
    assert np.hypot(second[0] - first[0], second[1] - first[1]) > 4
    third = planner.plan(QueryContext(**base, attempted=(first, second))).waypoint
    assert all(np.hypot(third[0] - a, third[1] - b) > 4 for a, b in (first, second))


def test_unknown_is_traversable_but_waypoint_is_known_free():
    g = np.full((60, 20), -1, np.int8)
    g[:5] = 0  # known free strip around the robot
    g[25:28] = 0  # a known-free island inside the unknown
    ctx = QueryContext(global_map=g, origin=(0, 0), pose=(2.0, 10.0, 0.0), goal=(55.0, 10.0))
    plan = PlannerClient().plan(ctx)
    assert plan.method == "path" and plan.path_length == 53
    assert plan.waypoint[0] in (25, 26, 27) and g[plan.waypoint] == 0


def test_goal_within_reach_is_the_waypoint():
    g = np.zeros((30, 30), np.int8)
    ctx = QueryContext(global_map=g, origin=(100, -50), pose=(105.0, -45.0, 0.0),
                       goal=(120.0, -30.0))
    plan = PlannerClient().plan(ctx)
    assert plan.waypoint == (120, -30) and plan.method == "path"


def test_unreachable_goal_falls_back_to_nearest_known_free():
    g = np.zeros((40, 40), np.int8)
    g[5:16, 5] = g[5:16, 15] = g[5, 5:16] = g[15, 5:16] = 1  # a closed box
    ctx = QueryContext(global_map=g, origin=(0, 0), pose=(10.0, 10.0, 0.0), goal=(35.0, 10.0))
    plan = PlannerClient().plan(ctx)
    assert plan.path_length is None and plan.method == "nearest"
    assert np.hypot(plan.waypoint[0] - 10, plan.waypoint[1] - 10) <= 32
    assert g[plan.waypoint] == 0


def test_waypoint_respects_bounds():
    g = np.zeros((60, 10), np.int8)
    ctx = QueryContext(global_map=g, origin=(0, 0), pose=(5.0, 5.0, 0.0), goal=(55.0, 5.0),
                       bounds=(0, 0, 20, 9))
    assert PlannerClient().plan(ctx).waypoint[0] <= 20


def test_deterministic_and_text_format():
    rng = np.random.default_rng(11)
    g = random_map(rng, p_occ=0.1)
    ctx = QueryContext(global_map=g, origin=(0, 0), pose=(3.0, 3.0, 0.0), goal=(60.0, 61.0),
                       attempted=((20.0, 20.0),))
    a = PlannerClient().query("x", None, context=ctx)
    b = PlannerClient().query("y", b"not used", context=ctx)
    assert a.text == b.text and ANSWER.match(a.text)
    assert a.finish_reason == "stop" and a.model == "classical-planner"


def test_needs_context():
    with pytest.raises(LLMUnsupported):
        PlannerClient().query("x", None)


def test_full_size_map_is_fast():
    rng = np.random.default_rng(0)
    g = random_map(rng, 481, 481, p_occ=0.15)
    ctx = QueryContext(global_map=g, origin=(-240, -240), pose=(-235.0, -238.0, 0.0),
                       goal=(235.0, 238.0))
    planner = PlannerClient()
    planner.plan(ctx)  # compile
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        plan = planner.plan(ctx)
        times.append(time.perf_counter() - t0)
    assert plan.method == "path" and plan.path_length is not None
    assert min(times) < 0.2  # target 50 ms (bench/planner.py); loose for a shared CPU
