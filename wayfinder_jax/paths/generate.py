"""Labelling optimal paths: exact fewest-action counts, the region splits, land and goal masks.

Difficulty of a (start state, goal) pair = the fewest actions (each costing 1) under the
cache's `next_state` that bring the drone within 4 m of the goal. One backward relaxation
from a goal labels every start at once (`optimal_counts`), so a goal yields paths of every
difficulty. Splits follow the released code: `val` paths lie wholly inside the north-west
quadrant (x < 0, y >= 0 about the map centre), `train` paths wholly outside, `test` paths
cross its border (start and goal on opposite sides); `val_cross` is built like `test` from
its own seed stream (the committed neighborhood validation set, kept away from the test
goals with `avoid_goals`); `all` is a whole-map set. `land_only` keeps goals and starts on
land or shore (`land_cells`).
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from wayfinder_jax.base.config import NUM_HEADINGS, REACH_RADIUS_M
from wayfinder_jax.base.progress import Progress
from wayfinder_jax.paths.records import MAX_OPTIMAL, PATHS_FORMAT_VERSION, PathRecords
from wayfinder_jax.world.grid import Region, region_tables
from wayfinder_jax.world.maps import TERRAIN_WATER, Map, load_map

SPLITS = ("train", "val", "test", "all", "val_cross")
SHORE_M = 6.0
"""`land_only`: water cells within this distance (centre to centre) of a non-water cell."""
LEVELS = tuple(range(2, 17))
UNREACHED = np.iinfo(np.int16).max
GOALS_PER_WORD = 32


@partial(jax.jit, static_argnames=("max_level",))
def optimal_counts(next_state, goal_states, allowed, max_level: int):
    """int16 `(G, N)`: fewest actions from each state to any goal state, UNREACHED beyond
    `max_level`. goal_states, allowed: bool `(G, N)` with G <= 32; paths may only visit
    allowed states.

    Bit-parallel backward relaxation: bit g of `reached[s]` says state s reaches goal g's
    set within d actions; one round ORs each state's 20 successors, so 32 goals cost one
    gather per (state, action) instead of 32.
    """
    g, _ = goal_states.shape
    if g > GOALS_PER_WORD:
        raise ValueError(f"at most {GOALS_PER_WORD} goals per call, got {g}")
    shift = jnp.arange(g, dtype=jnp.uint32)[:, None]  # (G, 1)
    bit = jnp.left_shift(jnp.uint32(1), shift)
    pack = lambda mask: jax.lax.reduce(jnp.where(mask, bit, jnp.uint32(0)), jnp.uint32(0),
                                       jax.lax.bitwise_or, (0,))
    allowed_bits = pack(allowed)
    reached0 = pack(goal_states & allowed)

    def relax(reached, _):
        successors = reached[next_state]  # (N, 20)
        new = jax.lax.reduce(successors, jnp.uint32(0), jax.lax.bitwise_or, (1,))
        reached = (reached | new) & allowed_bits
        return reached, reached

    _, rounds = jax.lax.scan(relax, reached0, None, length=max_level)
    reached = jnp.concatenate([reached0[None], rounds])  # (L + 1, N), monotone in d
    unreached = ((reached[:, None, :] >> shift[None]) & 1) == 0  # (L + 1, G, N)
    dist = unreached.sum(0, dtype=jnp.int16)
    return jnp.where(dist > max_level, jnp.int16(UNREACHED), dist)


def _quadrant(world: Map, xy: np.ndarray) -> np.ndarray:
    """bool: inside the north-west quadrant about the map centre."""
    x0, y0, x1, y1 = world.bounds
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return (xy[..., 0] < cx) & (xy[..., 1] >= cy)


def within_distance(mask: np.ndarray, radius: float) -> np.ndarray:
    """bool `(NX, NY)`: cells whose centre lies within `radius` m of a True cell of `mask`."""
    r = int(math.floor(radius))
    nx, ny = mask.shape
    padded = np.pad(np.asarray(mask, bool), r)
    out = np.zeros((nx, ny), bool)
    for dx in range(-r, r + 1):
        for dy in range(-r, r + 1):
            if dx * dx + dy * dy <= radius * radius:
                out |= padded[r + dx:r + dx + nx, r + dy:r + dy + ny]
    return out


def land_cells(world: Map, shore_m: float = SHORE_M) -> np.ndarray:
    """bool `(NX, NY)`: terrain other than water, or water within `shore_m` of it (shore)."""
    dry = world.terrain != TERRAIN_WATER
    return dry | within_distance(dry, shore_m)


def _goal_mask(world: Map, goals_xy) -> np.ndarray:
    """bool `(NX, NY)`: the cells of world points `(K, 2)` (rounded to the nearest cell)."""
    goals_xy = np.asarray(goals_xy, np.float64).reshape(-1, 2)
    ij = np.floor(goals_xy + 0.5).astype(np.int64) - np.asarray(world.origin)
    off = (ij < 0).any(1) | (ij >= np.asarray(world.shape)).any(1)
    if off.any():
        x, y = goals_xy[np.flatnonzero(off)[0]]
        raise ValueError(f"avoid_goals point ({x:g}, {y:g}) is off the map {world.name!r} "
                         f"(bounds {world.bounds})")
    mask = np.zeros(world.shape, bool)
    mask[ij[:, 0], ij[:, 1]] = True
    return mask


def _checked_request(split: str, per_level: int, levels, goals_per_batch: int,
                     max_goals: int, per_goal_level: int, max_per_goal: int | None) -> tuple:
    """`levels` as a tuple of ints; ValueError for a request `make_paths` cannot serve."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose one of {SPLITS}")
    levels = tuple(int(lv) for lv in levels)
    if not levels or min(levels) < 1:
        raise ValueError(f"levels must be one or more optimal counts >= 1, got {list(levels)}")
    if per_level < 1:
        raise ValueError(f"per_level must be >= 1, got {per_level}")
    if max(levels) > MAX_OPTIMAL:
        raise ValueError(f"levels must be at most {MAX_OPTIMAL} actions, got {max(levels)}")
    if goals_per_batch < 1 or max_goals < 1:
        raise ValueError(f"goals_per_batch and max_goals must be >= 1 (zero draws no goal "
                         f"and never ends), got {goals_per_batch} and {max_goals}")
    if per_goal_level < 1 or (max_per_goal is not None and max_per_goal < 1):
        raise ValueError(f"per_goal_level and max_per_goal must be >= 1, got "
                         f"{per_goal_level} and {max_per_goal}")
    return levels


def _split_starts(split: str, nxt_dev, goal_states, dist, goal_inside, state_inside,
                  max_level: int) -> np.ndarray:
    """bool `(G, N)`: the start states `split` allows for each goal of a batch.

    `val` / `train`: starts inside / outside the quadrant whose optimal path stays on that
    side (the count restricted to the side equals the free count `dist`); `test` /
    `val_cross`: starts on the other side from the goal; `all`: every state.
    """
    if split in ("val", "train"):
        allowed = np.broadcast_to(state_inside if split == "val" else ~state_inside,
                                  goal_states.shape)
        restricted = np.asarray(optimal_counts(nxt_dev, jnp.asarray(goal_states),
                                               jnp.asarray(allowed), max_level))
        return (restricted == dist) & allowed
    if split in ("test", "val_cross"):
        return state_inside[None, :] != goal_inside[:, None]
    return np.ones_like(goal_states)


def make_paths(world: Map | str, split: str, per_level: int, *, levels=LEVELS, seed: int = 0,
               region: Region | None = None, goals_per_batch: int = GOALS_PER_WORD,
               per_goal_level: int = 4, max_per_goal: int | None = None,
               land_only: bool = False, avoid_goals=None,
               avoid_radius_m: float = REACH_RADIUS_M, max_goals: int = 4096,
               show_progress: bool = True) -> PathRecords:
    """Label `per_level` optimal paths at each difficulty in `levels` for a split.

    Goals are drawn by `seed` (each split its own stream); a goal contributes at most
    `per_goal_level` starts per level. Without `max_per_goal` goals are drawn with
    replacement and fill levels in ascending order (the original layout). With it, goals
    are drawn without replacement, each contributes at most `max_per_goal` paths in all,
    and the levels it fills are drawn at random among those it can still fill, so every
    level gets many goals. `land_only` keeps goals and starts on `land_cells`;
    `avoid_goals` (world `(K, 2)`) drops goals within `avoid_radius_m` of those points
    (default `REACH_RADIUS_M`: no goal the avoided set's episodes would count as reached).
    Deterministic for a given seed; `meta["goals"]` counts the distinct goal cells.
    """
    levels = _checked_request(split, per_level, levels, goals_per_batch, max_goals,
                              per_goal_level, max_per_goal)
    world = load_map(world) if isinstance(world, str) else world
    region = (region or Region.whole(world)).validate(world)
    _, cell_index, cells, nxt = region_tables(world, region)
    xy = (cells + np.asarray(world.origin)).astype(np.float32)
    inside = _quadrant(world, xy)  # per cell
    goal_pool, start_ok = _goal_pool(world, split, cells, inside, land_only, avoid_goals,
                                     avoid_radius_m)
    rng = np.random.default_rng([seed, SPLITS.index(split)])
    picker = _StartPicker(rng, levels, per_level, per_goal_level, max_per_goal)
    labeller = _GoalLabeller(split, jnp.asarray(nxt), xy, inside, start_ok, max(levels))
    goals_used = 0
    with Progress(per_level * len(levels), f"paths {world.name}/{split}", unit="paths",
                  enabled=show_progress) as bar:
        for goal_cells in _goal_batches(rng, goal_pool, goals_per_batch, max_goals,
                                        without_replacement=max_per_goal is not None):
            if not picker.wanting():
                break
            goals_used += len(goal_cells)
            for goal_cell, (pool, pool_level) in zip(goal_cells, labeller(goal_cells), strict=True):
                bar.update(picker.take(int(goal_cell), pool, pool_level))
    picker.check_filled(split, world.name, goals_used)
    meta = _paths_meta(world, region, split, seed, per_level, levels, picker.chosen,
                       per_goal_level, max_per_goal, land_only, avoid_goals, avoid_radius_m)
    return _path_records(picker.chosen, xy, meta)


def _goal_pool(world: Map, split: str, cells, inside, land_only: bool, avoid_goals,
               avoid_radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The cells goals may be drawn from (the split's side, land, away from `avoid_goals`)
    and per state whether it may start a path `(S,)`; ValueError when no goal cell is left."""
    goal_ok = np.ones(len(cells), bool)
    if land_only:
        goal_ok &= land_cells(world)[cells[:, 0], cells[:, 1]]
    start_ok = np.repeat(goal_ok, NUM_HEADINGS)  # starts: land (or all) cells
    if avoid_goals is not None and len(avoid_goals):
        near_avoided = within_distance(_goal_mask(world, avoid_goals), avoid_radius_m)
        goal_ok &= ~near_avoided[cells[:, 0], cells[:, 1]]
    side = {"val": inside, "train": ~inside}.get(split, np.ones(len(cells), bool))
    goal_pool = np.flatnonzero(side & goal_ok)
    if len(goal_pool) == 0:
        raise ValueError(f"map {world.name!r} has no free cells for split {split!r}"
                         + (" on land" if land_only else "")
                         + (" away from avoid_goals" if avoid_goals is not None else ""))
    return goal_pool, start_ok


def _goal_batches(rng, goal_pool, batch: int, max_goals: int, without_replacement: bool):
    """Batches of goal cells, at most `max_goals` in all: drawn with replacement, or (one
    permutation drawn first) each goal once until the pool or `max_goals` runs out."""
    order = rng.permutation(goal_pool)[:max_goals] if without_replacement else None
    used = 0
    while used < max_goals:
        goal_cells = order[used:used + batch] if without_replacement else rng.choice(
            goal_pool, batch)
        if len(goal_cells) == 0:
            return
        used += len(goal_cells)
        yield goal_cells


class _GoalLabeller:
    """Per goal of a batch, the states that may start its paths and their optimal step
    counts: `(pool (P,), level (P,))`, one `optimal_counts` relaxation per batch."""

    def __init__(self, split: str, nxt_dev, xy, inside, start_ok, max_level: int):
        self.split, self.nxt, self.xy, self.inside = split, nxt_dev, xy, inside
        self.state_inside = np.repeat(inside, NUM_HEADINGS)
        self.start_ok, self.max_level = start_ok, max_level

    def __call__(self, goal_cells):
        near = np.linalg.norm(self.xy[None, :, :] - self.xy[goal_cells][:, None, :], axis=-1)
        goal_states = np.repeat(near <= REACH_RADIUS_M, NUM_HEADINGS, axis=1)
        dist = np.asarray(optimal_counts(self.nxt, jnp.asarray(goal_states),
                                         jnp.ones(goal_states.shape, bool), self.max_level))
        eligible = _split_starts(self.split, self.nxt, goal_states, dist,
                                 self.inside[goal_cells], self.state_inside, self.max_level)
        eligible = eligible & self.start_ok[None, :]
        for g in range(len(goal_cells)):
            pool = np.flatnonzero(eligible[g] & (dist[g] <= self.max_level))
            yield pool, dist[g][pool]


class _StartPicker:
    """The per-level quotas and the paths chosen so far: `chosen` `[(start state, goal
    cell, level)]`, never the same (start, goal) twice."""

    def __init__(self, rng, levels, per_level: int, per_goal_level: int,
                 max_per_goal: int | None):
        self.rng, self.levels, self.per_goal_level = rng, levels, per_goal_level
        self.max_per_goal = max_per_goal
        self.quota = {lv: per_level for lv in levels}
        self.chosen: list[tuple[int, int, int]] = []
        self.taken: dict[int, set[int]] = {}  # goal cell -> starts chosen (a goal drawn twice)

    def wanting(self) -> bool:
        return any(self.quota.values())

    def _level_order(self, pool_level):
        """Ascending levels and no budget; with `max_per_goal`, a random order of the levels
        this goal can still fill, and that budget."""
        if self.max_per_goal is None:
            return self.levels, math.inf
        have = np.bincount(pool_level, minlength=max(self.levels) + 1)
        return (self.rng.permutation([lv for lv in self.levels if self.quota[lv] and have[lv]]),
                self.max_per_goal)

    def take(self, goal_cell: int, pool, pool_level) -> int:
        """Choose this goal's starts from `pool` (levels `pool_level`); the count taken."""
        order, budget = self._level_order(pool_level)
        taken = 0
        for lv in order:
            if budget <= 0:
                break
            if not self.quota[lv]:
                continue
            candidates = pool[pool_level == lv]
            if goal_cell in self.taken:
                candidates = candidates[~np.isin(candidates, list(self.taken[goal_cell]))]
            if len(candidates) == 0:
                continue
            take = int(min(self.quota[lv], self.per_goal_level, len(candidates), budget))
            for s in self.rng.choice(candidates, take, replace=False):
                self.chosen.append((int(s), goal_cell, int(lv)))
                self.taken.setdefault(goal_cell, set()).add(int(s))
            self.quota[lv] -= take
            budget -= take
            taken += take
        return taken

    def check_filled(self, split: str, map_name: str, goals_used: int) -> None:
        short = {lv: q for lv, q in self.quota.items() if q}
        if short:
            raise ValueError(f"could not find enough {split} paths on {map_name!r} after "
                             f"{goals_used} goals; missing per level: {short}")


def _paths_meta(world: Map, region: Region, split: str, seed: int, per_level: int, levels,
                chosen, per_goal_level: int, max_per_goal, land_only: bool, avoid_goals,
                avoid_radius_m: float) -> dict:
    """The `meta` a path set records about how it was made."""
    meta = {"map": world.name, "map_sha256": world.sha256(), "split": split, "seed": seed,
            "per_level": per_level, "levels": list(levels), "format": PATHS_FORMAT_VERSION,
            "region": list(region.bounds),
            "goals": int(len(np.unique([c[1] for c in chosen]))),
            "per_goal_level": per_goal_level, "max_per_goal": max_per_goal,
            "land_only": land_only,
            "avoided_goals": 0 if avoid_goals is None else int(len(np.unique(
                np.floor(np.asarray(avoid_goals, np.float64) + 0.5), axis=0)))}
    if avoid_radius_m != REACH_RADIUS_M:  # the sets made before the radius was a knob: as they were
        meta["avoid_radius_m"] = float(avoid_radius_m)
    return meta


def _path_records(chosen, xy, meta: dict) -> PathRecords:
    """`chosen` `[(start state, goal cell, level)]` as world-coordinate `PathRecords`."""
    start = np.array([c[0] for c in chosen], np.int64)
    goal = np.array([c[1] for c in chosen], np.int64)
    sx, sy = xy[start // NUM_HEADINGS].T.astype(np.int32)
    gx, gy = xy[goal].T.astype(np.int32)
    return PathRecords(sx, sy, (start % NUM_HEADINGS * 90).astype(np.int32), gx, gy,
                       np.array([c[2] for c in chosen], np.int32), meta)
