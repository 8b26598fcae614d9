"""Policy-free difficulty figures of a map (and of a path set on it).

    stats = map_stats("neighborhood")            # its committed test set for the path figures
    stats = map_stats("mine.npz", paths=records)   # a user map: path figures only with paths

Cell figures, over the map's free cells (the map bound blocks: the cells just outside the
map count as blocked):

- `free_fraction`: the share of cells that do not block flight;
- `dead_end_share`: the share of free cells closed in at least 3 of the 4 axis directions,
  a direction being closed when a blocking cell (or the bound) lies within
  `DEAD_END_REACH_M` cells along it, i.e. fewer than that many free cells lie straight ahead;
- `clearance_m` p10 / p50 / p90: the exact Euclidean distance from each free cell centre to
  the nearest blocking cell centre (`clearance`);
- `free_run_m` p50: over every free (cell, heading) state, the free cells straight ahead
  before a blocking cell or the bound, uncapped (`axis_runs`).

Path figures (None without a path set):

- `route_over_manhattan` p50 / p99: per path, the shortest 4-connected route in cells from
  the start cell to the goal cell over the free cells of the set's region, divided by their
  Manhattan distance (paths with Manhattan distance 0, or no route, are left out);
- `greedy`: the success rate, overall and per bucket, of `GreedyPolicy` flying the paths
  with the evaluation's step limit (8 x optimal) on the map's transition table alone: no
  depth cache is built or read.
"""

from __future__ import annotations

import json
import time
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from wayfinder_jax.intervals import format_rate
from wayfinder_jax.world.grid import Region, transition_grid
from wayfinder_jax.world.maps import MANIFEST, REFERENCE_DIR, Map, load_map, reference_names

if TYPE_CHECKING:
    from wayfinder_jax.paths.records import PathRecords

DEAD_END_REACH_M = 20
"""A direction is closed when a blocking cell lies within this many cells along it."""
DEAD_END_MIN_CLOSED = 3
"""A cell is a dead end when at least this many of its 4 directions are closed."""
WORD_BITS = 32
"""Paths per bit-packed BFS word."""


def _runs_forward(blocked: np.ndarray) -> np.ndarray:
    """int32 `(NX, NY)`: free cells after each cell along +axis 0 before a blocked cell or
    the end of the axis (the cell itself not counted)."""
    nx = blocked.shape[0]
    idx = np.arange(nx)[:, None]
    at = np.where(blocked, idx, nx)  # the index of each blocked cell, nx elsewhere
    next_at = np.minimum.accumulate(at[::-1], axis=0)[::-1]  # the first blocked at or after
    after = np.concatenate([next_at[1:], np.full((1, blocked.shape[1]), nx)], axis=0)
    return (after - idx - 1).astype(np.int32)


def axis_runs(blocked: np.ndarray) -> np.ndarray:
    """int32 `(4, NX, NY)`: free cells straight ahead of each cell along each heading (0 +x,
    1 +y, 2 -x, 3 -y, `grid.DIRECTIONS`) before a blocked cell or the map bound, uncapped.
    Values at blocked cells are the same count and carry no meaning."""
    blocked = np.asarray(blocked, bool)
    return np.stack([_runs_forward(blocked), _runs_forward(blocked.T).T,
                     _runs_forward(blocked[::-1])[::-1],
                     _runs_forward(blocked.T[::-1])[::-1].T])


def dead_end_cells(blocked: np.ndarray, reach: int = DEAD_END_REACH_M,
                   min_closed: int = DEAD_END_MIN_CLOSED) -> np.ndarray:
    """bool `(NX, NY)`: free cells with a blocking cell or the bound within `reach` cells in
    at least `min_closed` of the 4 axis directions."""
    closed = (axis_runs(blocked) < reach).sum(axis=0)
    return ~np.asarray(blocked, bool) & (closed >= min_closed)


def _column_distance(blocked: np.ndarray) -> np.ndarray:
    """int32 `(NX, NY)`: distance in cells along axis 1 to the nearest blocked cell of the
    same column (0 on blocked cells); every column must hold a blocked cell."""
    ny = blocked.shape[1]
    j = np.arange(ny)[None, :]
    prev = np.maximum.accumulate(np.where(blocked, j, -2 * ny), axis=1)
    nxt = np.minimum.accumulate(np.where(blocked, j, 3 * ny)[:, ::-1], axis=1)[:, ::-1]
    return np.minimum(j - prev, nxt - j).astype(np.int32)


def clearance(blocked: np.ndarray) -> np.ndarray:
    """float32 `(NX, NY)`: exact Euclidean distance (metres, centre to centre) from each cell
    to the nearest blocked cell, the cells just outside the map counting as blocked (0 on
    blocked cells).

    Separable exact transform: `g` = the 1-D distance within each column, then
    `D^2(x, y) = min_x' (x - x')^2 + g(x', y)^2`, taken over offsets `k = |x - x'|` in rising
    order and stopped once `k^2` reaches every cell's current minimum (no farther column
    can be nearer), so the work is (largest clearance) passes over the map.
    """
    padded = np.pad(np.asarray(blocked, bool), 1, constant_values=True)
    g2 = _column_distance(padded).astype(np.int64) ** 2
    best = g2.copy()
    k = 1
    while k * k < best.max():
        best[k:] = np.minimum(best[k:], g2[:-k] + k * k)
        best[:-k] = np.minimum(best[:-k], g2[k:] + k * k)
        k += 1
    return np.sqrt(best[1:-1, 1:-1]).astype(np.float32)


@jax.jit
def _route_words(free, start, goal):
    """int32 `(W, 32)` shortest 4-connected route lengths (cells) over `free` bool
    `(NX, NY)` between `start` and `goal` int32 `(W, 32, 2)` grid indices; -1 where there is
    no route or the entry is padding (an index < 0 or a blocked end).

    Bit-parallel BFS from the goals: bit b of `reached[x, y]` says cell (x, y) lies within
    k steps of goal b; one round ORs each free cell's 4 neighbours. A word's loop ends when
    each of its starts is reached or nothing changes.
    """
    nx, ny = free.shape
    bit = jnp.left_shift(jnp.uint32(1), jnp.arange(WORD_BITS, dtype=jnp.uint32))

    def is_free(ij):
        inside = (ij >= 0).all(-1) & (ij[:, 0] < nx) & (ij[:, 1] < ny)
        return inside & free[jnp.clip(ij[:, 0], 0, nx - 1), jnp.clip(ij[:, 1], 0, ny - 1)]

    def one(args):
        s, g = args
        valid = is_free(s) & is_free(g)
        s, g = jnp.clip(s, 0), jnp.clip(g, 0)
        reached = jnp.zeros((nx, ny), jnp.uint32).at[g[:, 0], g[:, 1]].add(
            jnp.where(valid, bit, jnp.uint32(0)))  # distinct bits: add is OR

        def hit(r):
            return ((r[s[:, 0], s[:, 1]] & bit) != 0) & valid

        def expand(r):
            grown = (r | jnp.pad(r[1:], ((0, 1), (0, 0))) | jnp.pad(r[:-1], ((1, 0), (0, 0)))
                     | jnp.pad(r[:, 1:], ((0, 0), (0, 1))) | jnp.pad(r[:, :-1], ((0, 0), (1, 0))))
            return jnp.where(free, grown, jnp.uint32(0))

        def cond(c):
            _, dist, _, changed = c
            return changed & (valid & (dist < 0)).any()

        def body(c):
            r, dist, k, _ = c
            new = expand(r)
            dist = jnp.where(hit(new) & (dist < 0), k + 1, dist)
            return new, dist, k + 1, (new != r).any()

        dist0 = jnp.where(hit(reached), 0, -1).astype(jnp.int32)
        return jax.lax.while_loop(cond, body, (reached, dist0, jnp.int32(0), jnp.bool_(True)))[1]

    return jax.lax.map(one, (start, goal))


def route_lengths(free: np.ndarray, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """int32 `(P,)`: shortest 4-connected route length in cells over `free` bool `(NX, NY)`
    from each `start` to its `goal`, int `(P, 2)` grid indices; -1 where there is none (an
    end off the map or blocked, or another component)."""
    start, goal = np.asarray(start, np.int32).reshape(-1, 2), np.asarray(goal, np.int32)
    goal = goal.reshape(-1, 2)
    p = len(start)
    if p == 0:
        return np.zeros(0, np.int32)
    order = np.argsort(np.abs(start - goal).sum(1), kind="stable")  # similar lengths per word
    pad = (-p) % WORD_BITS
    words = lambda a: np.concatenate([a[order], np.full((pad, 2), -1, np.int32)]).reshape(
        -1, WORD_BITS, 2)
    dist = np.asarray(_route_words(jnp.asarray(free, bool), jnp.asarray(words(start)),
                                   jnp.asarray(words(goal)))).reshape(-1)[:p]
    out = np.empty(p, np.int32)
    out[order] = dist
    return out


def _percentiles(values: np.ndarray, qs) -> dict | None:
    if values.size == 0:
        return None
    return {f"p{q}": round(float(np.percentile(values, q)), 4) for q in qs}


def _is_reference(world: Map) -> bool:
    if world.name not in reference_names():
        return False
    entry = json.loads((REFERENCE_DIR / MANIFEST).read_text())["maps"][world.name]
    return entry["sha256"] == world.sha256()


def default_paths(world: Map) -> PathRecords | None:
    """The committed test set of a reference map, or None (a user map, or no set)."""
    from wayfinder_jax.paths.committed import committed_path_file, load_paths

    if _is_reference(world) and committed_path_file(world.name, "test").exists():
        return load_paths(world.name, "test")
    return None


def path_stats(world: Map, paths: PathRecords) -> dict:
    """Route-over-Manhattan and greedy figures of `paths` (PathRecords) on `world`, in the
    set's region (its meta `region`, default the whole map)."""
    from wayfinder_jax.agent.evaluate import EVAL_MULTIPLIER, evaluate_records
    from wayfinder_jax.agent.greedy import GreedyPolicy
    from wayfinder_jax.env import WayFinderEnv

    region = paths.meta.get("region")
    grid = transition_grid(world, None if region is None else Region(*map(int, region)))
    pathset = paths.to_pathset(grid)  # ValueError when a path is not on the grid
    ox, oy = world.origin
    start = np.stack([paths.start_x - ox, paths.start_y - oy], 1)
    goal = np.stack([paths.goal_x - ox, paths.goal_y - oy], 1)
    free = grid.cell_index >= 0
    routes = route_lengths(free, start, goal)
    manhattan = np.abs(start - goal).sum(1)
    used = (manhattan > 0) & (routes >= 0)
    ratio = routes[used] / manhattan[used]
    res = evaluate_records(GreedyPolicy(), WayFinderEnv.make_params(grid, pathset), grid, paths,
                           map_name=world.name, split=str(paths.meta.get("split", "?")),
                           multiplier=EVAL_MULTIPLIER)
    route = _percentiles(ratio, (50, 99))
    if route is not None:
        route["paths"] = int(used.sum())
    return {"paths": len(paths), "route_over_manhattan": route,
            "greedy": {"success_rate": res["success_rate"],
                       "success_rate_ci95": res["success_rate_ci95"],
                       "episodes": res["episodes"], "buckets": res["buckets"]}}


def map_stats(world: Map | str, paths: PathRecords | None = None) -> dict:
    """Difficulty figures of a map (see the module docstring); `paths` (PathRecords)
    defaults to a reference map's committed test set, else the path figures are None.

    Returns a JSON-ready dict: map, sha256, size, free_fraction, dead_end_share,
    clearance_m {p10, p50, p90}, free_run_m {p50}, paths (count or None),
    route_over_manhattan {p50, p99, paths} or None, greedy {success_rate, episodes,
    buckets} or None, wall_s.
    """
    t0 = time.perf_counter()
    world = load_map(world) if isinstance(world, str) else world
    blocked = world.blocked()
    free = ~blocked
    runs = axis_runs(blocked)
    out = {"map": world.name, "sha256": world.sha256(), "size": list(world.shape),
           "free_fraction": round(float(free.mean()), 4),
           "dead_end_share": round(float(dead_end_cells(blocked)[free].mean()), 4)
           if free.any() else None,
           "clearance_m": _percentiles(clearance(blocked)[free], (10, 50, 90)),
           "free_run_m": _percentiles(runs[:, free], (50,)),
           "paths": None, "route_over_manhattan": None, "greedy": None}
    paths = default_paths(world) if paths is None else paths
    if paths is not None and len(paths):
        out.update(path_stats(world, paths))
    out["wall_s"] = round(time.perf_counter() - t0, 3)
    return out


def _cell(value, fmt: str) -> str:
    return "-" if value is None else fmt.format(value)


STATS_COLUMNS = (
    # header, getter, format
    ("map", lambda s: s["map"], "{}"),
    ("free", lambda s: s["free_fraction"], "{:.3f}"),
    ("dead-end", lambda s: s["dead_end_share"], "{:.3f}"),
    ("clear p10 m", lambda s: (s["clearance_m"] or {}).get("p10"), "{:.1f}"),
    ("clear p50 m", lambda s: (s["clearance_m"] or {}).get("p50"), "{:.1f}"),
    ("clear p90 m", lambda s: (s["clearance_m"] or {}).get("p90"), "{:.1f}"),
    ("run p50 m", lambda s: (s["free_run_m"] or {}).get("p50"), "{:.0f}"),
    ("paths", lambda s: s["paths"], "{}"),
    ("route/manh p50", lambda s: (s["route_over_manhattan"] or {}).get("p50"), "{:.2f}"),
    ("route/manh p99", lambda s: (s["route_over_manhattan"] or {}).get("p99"), "{:.2f}"),
    ("greedy [95% CI]", lambda s: _greedy_rate(s["greedy"]), "{}"),
    ("greedy <=4", lambda s: _greedy_rate(_bucket(s, "<=4")), "{}"),
    ("greedy 5-13", lambda s: _greedy_rate(_bucket(s, "5-13")), "{}"),
    ("greedy >=14", lambda s: _greedy_rate(_bucket(s, ">=14")), "{}"),
    ("time s", lambda s: s["wall_s"], "{:.1f}"),
)


def _bucket(stats: dict, name: str) -> dict | None:
    greedy = stats["greedy"]
    return None if greedy is None else greedy["buckets"][name]


def _greedy_rate(result: dict | None) -> str | None:
    """'44.86% [41.96, 47.80]' of a greedy result (overall or a bucket), None without one."""
    if result is None or result["success_rate"] is None:
        return None
    return format_rate(result["success_rate"], result["success_rate_ci95"])


def stats_table(rows: list[dict]) -> str:
    """A Markdown table of `map_stats` dicts, one row per map."""
    header = [h for h, _, _ in STATS_COLUMNS]
    body = [[_cell(get(s), fmt) for _, get, fmt in STATS_COLUMNS] for s in rows]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(cells) + " |" for cells in body])

