"""Policy-free difficulty figures of a map: its cells, and the routes between two cells.

Cell figures (`cell_stats`), over the map's free cells (the map bound blocks: the cells just
outside the map count as blocked):

- `free_fraction`: the share of cells that do not block flight;
- `dead_end_share`: the share of free cells closed in at least 3 of the 4 axis directions,
  a direction being closed when a blocking cell (or the bound) lies within
  `DEAD_END_REACH_M` cells along it, i.e. fewer than that many free cells lie straight ahead;
- `clearance_m` p10 / p50 / p90: the exact Euclidean distance from each free cell centre to
  the nearest blocking cell centre (`clearance`);
- `free_run_m` p50: over every free (cell, heading) state, the free cells straight ahead
  before a blocking cell or the bound, uncapped (`axis_runs`).

Route figure (`route_over_manhattan`): per (start, goal) pair of cells, the shortest
4-connected route in cells over the free cells (`route_lengths`), divided by their
Manhattan distance. The figures of a path set and of a policy flying it (`wayfinder maps
--stats`) are `wayfinder_jax.experiments.map_difficulty`'s.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from wayfinder_jax.world.maps import Map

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


def percentiles(values: np.ndarray, qs) -> dict | None:
    """`{"p<q>": value}` of `values` rounded to 4 places, None when `values` is empty."""
    if values.size == 0:
        return None
    return {f"p{q}": round(float(np.percentile(values, q)), 4) for q in qs}


def cell_stats(world: Map) -> dict:
    """The cell figures of `world` (see the module docstring) with its name, sha256 and size:
    a JSON-ready dict map, sha256, size, free_fraction, dead_end_share, clearance_m {p10,
    p50, p90}, free_run_m {p50}."""
    blocked = world.blocked()
    free = ~blocked
    runs = axis_runs(blocked)
    return {"map": world.name, "sha256": world.sha256(), "size": list(world.shape),
            "free_fraction": round(float(free.mean()), 4),
            "dead_end_share": round(float(dead_end_cells(blocked)[free].mean()), 4)
            if free.any() else None,
            "clearance_m": percentiles(clearance(blocked)[free], (10, 50, 90)),
            "free_run_m": percentiles(runs[:, free], (50,))}


def route_over_manhattan(free: np.ndarray, start: np.ndarray, goal: np.ndarray) -> dict | None:
    """p50 / p99 of route length over Manhattan distance from each `start` to its `goal`
    (int `(P, 2)` grid indices) over `free` bool `(NX, NY)`, and the number of pairs counted
    (`paths`): pairs with Manhattan distance 0, or no route, are left out; None when none
    is left."""
    routes = route_lengths(free, start, goal)
    manhattan = np.abs(start - goal).sum(1)
    used = (manhattan > 0) & (routes >= 0)
    route = percentiles(routes[used] / manhattan[used], (50, 99))
    if route is not None:
        route["paths"] = int(used.sum())
    return route
