"""Optimal-path dataset: exact fewest-action counts, region splits, and the episode sampler.

Difficulty of a (start state, goal) pair = the fewest actions (each costing 1) under the
cache's `next_state` that bring the drone within 4 m of the goal. One backward relaxation
from a goal labels every start at once (`optimal_counts`), so a goal yields paths of every
difficulty. Splits follow the released code: `val` paths lie wholly inside the north-west
quadrant (x < 0, y >= 0 about the map centre), `train` paths wholly outside, `test` paths
cross its border (start and goal on opposite sides); `val_cross` is built like `test` from
its own seed stream (the committed neighborhood validation set, kept away from the test
goals with `avoid_goals`); `all` is a whole-map set. `land_only` keeps goals and starts on
land or shore (`land_cells`).

Path sets carry the map's content sha256 and the region they were labelled in; meeting a
grid of another map or region (`PathRecords.to_pathset`, `start_states`) raises ValueError.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from wayfinder_jax.config import NUM_HEADINGS, REACH_RADIUS_M
from wayfinder_jax.npzfile import npz_headers, values
from wayfinder_jax.progress import Progress
from wayfinder_jax.world.grid import Grid, Region, region_tables
from wayfinder_jax.world.maps import (
    MANIFEST,
    REFERENCE_DIR,
    TERRAIN_WATER,
    Map,
    check_writable,
    load_map,
    path_slug,
    reference_names,
)

PATHS_FORMAT_VERSION = 1
SPLITS = ("train", "val", "test", "all", "val_cross")
SHORE_M = 6.0
"""`land_only`: water cells within this distance (centre to centre) of a non-water cell."""
LEVELS = tuple(range(2, 17))
UNREACHED = np.iinfo(np.int16).max
BUCKETS = (("<=4", 0, 4), ("5-13", 5, 13), (">=14", 14, 10**6))
PATHS_DIR = REFERENCE_DIR / "paths"


@struct.dataclass
class PathSet:
    """Episodes to sample, sorted by difficulty.

    start: int32 `(P,)` state indices; goal: float32 `(P, 2)`; optimal: int32 `(P,)`;
    level_offsets: int32 `(L + 2,)`, paths of optimal count `l` are
    `[level_offsets[l], level_offsets[l + 1])` for l in [0, L].
    """

    start: jax.Array
    goal: jax.Array
    optimal: jax.Array
    level_offsets: jax.Array

    @property
    def size(self) -> int:
        return int(self.start.shape[0])


def sample_path(key, paths: PathSet, multiplier: float):
    """Uniformly draw `(start_state, goal_xy, step_limit)`; pure and vmappable over keys."""
    i = jax.random.randint(key, (), 0, paths.start.shape[0])
    return paths.start[i], paths.goal[i], step_limit(paths.optimal[i], multiplier)


def sample_path_at_level(key, paths: PathSet, level, multiplier: float):
    """Draw uniformly among paths of optimal count `level` (an empty level falls back to all)."""
    level = jnp.clip(level, 0, paths.level_offsets.shape[0] - 2)
    lo, hi = paths.level_offsets[level], paths.level_offsets[level + 1]
    i_level = lo + jax.random.randint(key, (), 0, jnp.maximum(hi - lo, 1))
    i_any = jax.random.randint(key, (), 0, paths.start.shape[0])
    i = jnp.where(hi > lo, i_level, i_any)
    return paths.start[i], paths.goal[i], step_limit(paths.optimal[i], multiplier)


COLUMNS = ("start_x", "start_y", "start_heading", "goal_x", "goal_y", "optimal")


MAX_PATHS = 1 << 22
"""Rows a path-set file may hold (the largest generated set has 120,000)."""
MAX_OPTIMAL = 1024
"""The largest optimal action count a loaded path set may hold (labels stop at 16)."""


def check_path_set_headers(path, headers: dict) -> None:
    """A path set's members from their `.npy` headers, before anything is inflated: each
    column 1-D (or a scalar), numbers, at most `MAX_PATHS` rows; `meta` one string."""
    for key, (shape, dtype) in headers.items():
        if key == "meta":
            if shape != () or dtype.kind not in "US" or dtype.itemsize > 1 << 20:
                raise ValueError(f"{path}: 'meta' must be one JSON string of at most 256 K "
                                 f"characters, got shape {shape} of {dtype}")
        elif dtype.kind not in "iuf" or len(shape) > 1 or values(shape) > MAX_PATHS:
            raise ValueError(f"{path}: member {key!r} must be a column of at most "
                             f"{MAX_PATHS:,} numbers, got shape {shape} of {dtype}")


def exact_int32(column: np.ndarray, what: str) -> np.ndarray:
    """`column` as int32 when every value is a finite integer in int32's range; ValueError
    naming `what` otherwise (a cast would turn NaN into INT_MIN and wrap 2^32 + v to v)."""
    if column.dtype.kind == "f":
        bad = ~np.isfinite(column) | (column != np.round(column))
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise ValueError(f"{what} holds {float(column[row])} at row {row}; path-set values "
                             f"are whole numbers (cells, headings, counts)")
    info = np.iinfo(np.int32)
    if column.size and (column.min() < info.min or column.max() > info.max):
        raise ValueError(f"{what} holds values outside int32's range "
                         f"[{column.min()}, {column.max()}]")
    return column.astype(np.int32)


@dataclass(frozen=True, eq=False)
class PathRecords:
    """Host-side paths in world coordinates (what is committed), int32 arrays `(P,)`."""

    start_x: np.ndarray
    start_y: np.ndarray
    start_heading: np.ndarray  # degrees
    goal_x: np.ndarray
    goal_y: np.ndarray
    optimal: np.ndarray
    meta: dict

    def __len__(self) -> int:
        return len(self.optimal)

    @classmethod
    def on_grid(cls, grid: Grid, start_x, start_y, start_heading, goal_x, goal_y, optimal,
                **meta) -> PathRecords:
        """Hand-made records for `grid`: int32 `(P,)` columns; the meta names the grid's map,
        sha256 and region (plus `meta`), so `to_pathset(grid)` accepts them."""
        cols = (np.asarray(v, np.int32).reshape(-1) for v in (
            start_x, start_y, start_heading, goal_x, goal_y, optimal))
        return cls(*cols, meta={**grid_meta(grid), **meta})

    def take(self, idx) -> PathRecords:
        """The paths `idx` (an index array or a boolean mask), same meta."""
        return PathRecords(meta=self.meta, **{k: getattr(self, k)[idx] for k in COLUMNS})

    def check_grid(self, grid: Grid) -> None:
        """ValueError unless these paths were labelled on `grid`'s map (sha256) and region."""
        check_grid_meta(self.meta, grid, "path set")

    def start_states(self, grid: Grid, idx=None) -> np.ndarray:
        """int32 start states in `grid` of paths `idx` (default all), after `check_grid`."""
        self.check_grid(grid)
        idx = slice(None) if idx is None else idx
        return grid.states_of(self.start_x[idx], self.start_y[idx], self.start_heading[idx])

    def to_pathset(self, grid: Grid) -> PathSet:
        """State indices in `grid`; raises ValueError when the set was made for another map
        (sha256) or region, or a path is not on the grid."""
        order = np.argsort(self.optimal, kind="stable")
        start = self.start_states(grid, order)
        optimal = self.optimal[order].astype(np.int32)
        offsets = np.searchsorted(optimal, np.arange(optimal.max() + 2)).astype(np.int32)
        goal = np.stack([self.goal_x[order], self.goal_y[order]], 1).astype(np.float32)
        return PathSet(jnp.asarray(start), jnp.asarray(goal), jnp.asarray(optimal),
                       jnp.asarray(offsets))

    def save(self, path: str | Path) -> None:
        """Write the set to exactly `path` (np.savez would add `.npz` to another name)."""
        with open(path, "wb") as f:
            np.savez_compressed(f, start_x=self.start_x, start_y=self.start_y,
                                start_heading=self.start_heading, goal_x=self.goal_x,
                                goal_y=self.goal_y, optimal=self.optimal,
                                meta=np.asarray(json.dumps(self.meta, sort_keys=True)))

    @classmethod
    def load(cls, path: str | Path) -> PathRecords:
        """A path-set `.npz`; ValueError naming what is wrong (unreadable, a missing or
        ragged column, a meta that is not an object, optimal counts below 1)."""
        try:
            check_path_set_headers(path, npz_headers(path))
            with np.load(path, allow_pickle=False) as z:
                cols = {k: exact_int32(z[k].reshape(-1), f"{path}: column {k!r}")
                        for k in COLUMNS}
                meta = json.loads(str(z["meta"][()]))
        except Exception as err:  # a damaged archive raises zlib, zip, struct, EOF... errors
            if isinstance(err, ValueError) and str(path) in str(err):
                raise
            raise ValueError(f"{path}: not a readable path set ({type(err).__name__}: "
                             f"{err})") from err
        lengths = {k: len(v) for k, v in cols.items()}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"{path}: the path-set columns differ in length: {lengths}")
        if not isinstance(meta, dict):
            raise ValueError(f"{path}: its meta is a {type(meta).__name__}, not an object")
        if lengths["optimal"] and cols["optimal"].min() < 1:
            raise ValueError(f"{path}: optimal action counts must be >= 1 (a step limit of 0 "
                             f"would end every episode at once)")
        if lengths["optimal"] and cols["optimal"].max() > MAX_OPTIMAL:
            raise ValueError(f"{path}: optimal action counts must be <= {MAX_OPTIMAL} (got "
                             f"{int(cols['optimal'].max())}; the step limit is 8 x optimal "
                             f"and every episode runs to it)")
        return cls(meta=meta, **cols)

    def bucket_counts(self) -> dict[str, int]:
        return {name: int(((self.optimal >= lo) & (self.optimal <= hi)).sum())
                for name, lo, hi in BUCKETS}


def grid_meta(grid: Grid) -> dict:
    """The identity a path set records for a grid: map name, content sha256, region."""
    return {"map": grid.map_name, "map_sha256": grid.map_sha256,
            "region": list(grid.region.bounds)}


def check_grid_meta(meta: dict, grid: Grid, what: str = "path set") -> None:
    """Raise ValueError unless `meta["map_sha256"]` and `meta["region"]` are `grid`'s.

    Meta without a hash is refused too. The message names the map, both hashes (or both
    regions) and how to remake the set.
    """
    name = meta.get("map", "?")
    fix = ("regenerate it: `wayfinder paths --write-reference` for the committed sets, "
           "`wayfinder paths --map MAP --split SPLIT` (or `make_paths`) for others")
    want, have = meta.get("map_sha256"), grid.map_sha256
    if want != have:
        made = "carries no map sha256" if want is None else f"was made for sha256 {want}"
        raise ValueError(f"{what} of map {name!r} {made}, but the grid of map "
                         f"{grid.map_name!r} has sha256 {have}; {fix}")
    here = list(grid.region.bounds)
    region = meta.get("region")
    if region is None or [int(v) for v in region] != here:
        raise ValueError(f"{what} of map {name!r} was labelled in region {region} (x0, y0, "
                         f"x1, y1), but the grid covers region {here}; {fix} "
                         f"(`make_paths(..., region=grid.region)`)")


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


def make_paths(world: Map | str, split: str, per_level: int, *, levels=LEVELS, seed: int = 0,
               region: Region | None = None, goals_per_batch: int = GOALS_PER_WORD,
               per_goal_level: int = 4, max_per_goal: int | None = None,
               land_only: bool = False, avoid_goals=None, max_goals: int = 4096,
               show_progress: bool = True) -> PathRecords:
    """Label `per_level` optimal paths at each difficulty in `levels` for a split.

    Goals are drawn by `seed` (each split its own stream); a goal contributes at most
    `per_goal_level` starts per level. Without `max_per_goal` goals are drawn with
    replacement and fill levels in ascending order (the original layout). With it, goals
    are drawn without replacement, each contributes at most `max_per_goal` paths in all,
    and the levels it fills are drawn at random among those it can still fill, so every
    level gets many goals. `land_only` keeps goals and starts on `land_cells`;
    `avoid_goals` (world `(K, 2)`) drops goals within `REACH_RADIUS_M` of those points.
    Deterministic for a given seed; `meta["goals"]` counts the distinct goal cells.
    """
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
    world = load_map(world) if isinstance(world, str) else world
    region = (region or Region.whole(world)).validate(world)
    _, cell_index, cells, nxt = region_tables(world, region)
    xy = (cells + np.asarray(world.origin)).astype(np.float32)
    inside = _quadrant(world, xy)  # per cell
    state_inside = np.repeat(inside, NUM_HEADINGS)
    goal_ok = np.ones(len(cells), bool)
    if land_only:
        goal_ok &= land_cells(world)[cells[:, 0], cells[:, 1]]
    state_ok = np.repeat(goal_ok, NUM_HEADINGS)  # starts: land (or all) cells
    if avoid_goals is not None and len(avoid_goals):
        near_avoided = within_distance(_goal_mask(world, avoid_goals), REACH_RADIUS_M)
        goal_ok &= ~near_avoided[cells[:, 0], cells[:, 1]]
    side = {"val": inside, "train": ~inside}.get(split, np.ones(len(cells), bool))
    goal_pool = np.flatnonzero(side & goal_ok)
    if len(goal_pool) == 0:
        raise ValueError(f"map {world.name!r} has no free cells for split {split!r}"
                         + (" on land" if land_only else "")
                         + (" away from avoid_goals" if avoid_goals is not None else ""))
    rng = np.random.default_rng([seed, SPLITS.index(split)])
    capped = max_per_goal is not None
    goal_order = rng.permutation(goal_pool)[:max_goals] if capped else None
    max_level = max(levels)
    quota = {lv: per_level for lv in levels}
    chosen: list[tuple[int, int, int]] = []  # (start_state, goal_cell, level)
    taken: dict[int, set[int]] = {}  # goal cell -> starts chosen (a goal drawn twice)
    nxt_dev = jnp.asarray(nxt)
    goals_used = 0
    with Progress(per_level * len(levels), f"paths {world.name}/{split}", unit="paths",
                  enabled=show_progress) as bar:
        while any(quota.values()) and goals_used < max_goals:
            if capped:
                goal_cells = goal_order[goals_used:goals_used + goals_per_batch]
                if len(goal_cells) == 0:
                    break
            else:
                goal_cells = rng.choice(goal_pool, goals_per_batch)
            goals_used += len(goal_cells)
            near = np.linalg.norm(xy[None, :, :] - xy[goal_cells][:, None, :], axis=-1)
            goal_states = np.repeat(near <= REACH_RADIUS_M, NUM_HEADINGS, axis=1)
            full = np.ones_like(goal_states)
            dist = np.asarray(optimal_counts(nxt_dev, jnp.asarray(goal_states),
                                             jnp.asarray(full), max_level))
            if split in ("val", "train"):
                allowed = np.broadcast_to(state_inside if split == "val" else ~state_inside,
                                          goal_states.shape)
                restricted = np.asarray(optimal_counts(nxt_dev, jnp.asarray(goal_states),
                                                       jnp.asarray(allowed), max_level))
                eligible = (restricted == dist) & allowed
            elif split in ("test", "val_cross"):
                goal_in = inside[goal_cells][:, None]
                eligible = state_inside[None, :] != goal_in
            else:
                eligible = np.ones_like(goal_states)
            if land_only:
                eligible = eligible & state_ok[None, :]
            for g, goal_cell in enumerate(goal_cells):
                pool = np.flatnonzero(eligible[g] & (dist[g] <= max_level))
                pool_level = dist[g][pool]
                order, budget = levels, math.inf
                if capped:  # a random order of the levels this goal can still fill
                    have = np.bincount(pool_level, minlength=max_level + 1)
                    order = rng.permutation([lv for lv in levels if quota[lv] and have[lv]])
                    budget = max_per_goal
                for lv in order:
                    if budget <= 0:
                        break
                    if not quota[lv]:
                        continue
                    candidates = pool[pool_level == lv]
                    if goal_cell in taken:  # never the same (start, goal) twice
                        candidates = candidates[~np.isin(candidates, list(taken[goal_cell]))]
                    if len(candidates) == 0:
                        continue
                    take = int(min(quota[lv], per_goal_level, len(candidates), budget))
                    for s in rng.choice(candidates, take, replace=False):
                        chosen.append((int(s), int(goal_cell), int(lv)))
                        taken.setdefault(int(goal_cell), set()).add(int(s))
                    quota[lv] -= take
                    budget -= take
                    bar.update(take)
    if any(quota.values()):
        short = {lv: q for lv, q in quota.items() if q}
        raise ValueError(f"could not find enough {split} paths on {world.name!r} after "
                         f"{goals_used} goals; missing per level: {short}")
    start = np.array([c[0] for c in chosen], np.int64)
    goal = np.array([c[1] for c in chosen], np.int64)
    meta = {"map": world.name, "map_sha256": world.sha256(), "split": split, "seed": seed,
            "per_level": per_level, "levels": list(levels), "format": PATHS_FORMAT_VERSION,
            "region": list(region.bounds),
            "goals": int(len(np.unique(goal))), "per_goal_level": per_goal_level,
            "max_per_goal": max_per_goal, "land_only": land_only,
            "avoided_goals": 0 if avoid_goals is None else int(len(np.unique(
                np.floor(np.asarray(avoid_goals, np.float64) + 0.5), axis=0)))}
    sx, sy = xy[start // NUM_HEADINGS].T.astype(np.int32)
    gx, gy = xy[goal].T.astype(np.int32)
    return PathRecords(sx, sy, (start % NUM_HEADINGS * 90).astype(np.int32), gx, gy,
                       np.array([c[2] for c in chosen], np.int32), meta)


@dataclass(frozen=True)
class SetSpec:
    """How a committed set is made (seed 0): `make_paths(map, split, per_level, levels=...,
    per_goal_level=..., max_per_goal=..., land_only=...)`; `avoid` names a file split of the
    same map whose goals this set keeps more than `REACH_RADIUS_M` away from."""

    split: str
    per_level: int
    levels: tuple[int, ...] = LEVELS
    per_goal_level: int = 1
    max_per_goal: int | None = 5
    land_only: bool = False
    avoid: str | None = None


COMMITTED_SETS = {  # (map, file split): spec
    ("neighborhood", "test"): SetSpec("test", 74),
    ("neighborhood", "val"): SetSpec("val_cross", 30, max_per_goal=1, avoid="test"),
    ("blocks", "test"): SetSpec("all", 74),
    ("city", "test"): SetSpec("all", 74),
    ("coastline", "test"): SetSpec("all", 74, land_only=True),
}
"""Test sets: one start per goal and level, at most 5 paths per goal (>= 222 goals). The
neighborhood validation set is built like its test set (crossing the quadrant border), one
path per goal (450 goals), from its own seed stream and away from the test goals."""


def make_committed_set(name: str, file_split: str, avoid_goals=None,
                       show_progress: bool = True) -> PathRecords:
    """The committed set `(name, file_split)` of `COMMITTED_SETS`, made afresh.

    A spec with `avoid` needs `avoid_goals` (world `(K, 2)`, the goals of that split); it
    defaults to the committed file's goals.
    """
    if (name, file_split) not in COMMITTED_SETS:
        raise ValueError(f"no committed set ({name!r}, {file_split!r}); known: "
                         f"{sorted(COMMITTED_SETS)}")
    spec = COMMITTED_SETS[(name, file_split)]
    if spec.avoid is not None and avoid_goals is None:
        other = load_paths(name, spec.avoid)
        avoid_goals = np.stack([other.goal_x, other.goal_y], 1)
    return make_paths(name, spec.split, spec.per_level, levels=spec.levels, seed=0,
                      per_goal_level=spec.per_goal_level, max_per_goal=spec.max_per_goal,
                      land_only=spec.land_only, avoid_goals=avoid_goals,
                      show_progress=show_progress)


def write_committed_sets(names=None, show_progress: bool = True) -> list[Path]:
    """Regenerate `reference_maps/paths/<map>-<split>.npz` of the maps `names` (default all
    of `COMMITTED_SETS`); a set that avoids another split's goals is made after it."""
    known = sorted({m for m, _ in COMMITTED_SETS})
    names = known if names is None else list(names)
    unknown = sorted(set(names) - set(known))
    if unknown:
        raise ValueError(f"no committed path sets for maps {unknown}; known: {known}")
    check_writable(PATHS_DIR, "wayfinder paths --write-reference")
    PATHS_DIR.mkdir(parents=True, exist_ok=True)
    todo = [k for k in COMMITTED_SETS if k[0] in names]
    todo.sort(key=lambda k: COMMITTED_SETS[k].avoid is not None)  # avoided sets first
    written, made = [], {}
    for name, file_split in todo:
        spec = COMMITTED_SETS[(name, file_split)]
        avoid = made.get((name, spec.avoid))
        avoid_goals = None if avoid is None else np.stack([avoid.goal_x, avoid.goal_y], 1)
        records = make_committed_set(name, file_split, avoid_goals, show_progress)
        made[(name, file_split)] = records
        records.save(committed_path_file(name, file_split))
        written.append(committed_path_file(name, file_split))
    return written


def committed_path_file(map_name: str, split: str) -> Path:
    return PATHS_DIR / f"{map_name}-{split}.npz"


def load_paths(map_name: str, split: str) -> PathRecords:
    """A committed validation/test set (see `wayfinder paths`); ValueError when it was made
    for another version of the reference map (its sha256 in the manifest)."""
    file = committed_path_file(map_name, split)
    if not file.exists():
        raise ValueError(f"no committed {split!r} path set for map {map_name!r} at {file}")
    records = PathRecords.load(file)
    manifest = REFERENCE_DIR / MANIFEST
    entries = json.loads(manifest.read_text())["maps"] if manifest.exists() else {}
    want, have = records.meta.get("map_sha256"), entries.get(map_name, {}).get("sha256")
    if have is not None and want != have:
        raise ValueError(f"{file.name}: made for map {map_name!r} with sha256 {want}, but the "
                         f"reference map has sha256 {have}; regenerate it with "
                         f"`wayfinder paths --write-reference` (or "
                         f"`write_committed_sets([{map_name!r}])`)")
    return records


def training_paths(map_name: str, split: str, per_level: int, grid: Grid, *,
                   levels: tuple[int, int], seed: int, whole_map: bool) -> PathRecords:
    """A trainer's `train` / `val` paths: the committed set of a reference map (whole map
    only), else a generated one, cached in the user cache dir under the map's slug and hash.

    On neighborhood the committed `val` set is built like the test split (`val_cross`: paths
    cross the quadrant border, one per goal, away from the test goals), so validation ranks
    policies as the test set does; elsewhere `val` is generated inside the quadrant. Small
    maps or regions without the longest levels get the levels they have (`levels` is the
    inclusive (min, max) wanted).
    """
    from wayfinder_jax.cachedir import cache_dir

    if whole_map and map_name in reference_names() and committed_path_file(map_name,
                                                                            split).exists():
        return load_paths(map_name, split)
    lo, hi = levels
    name = (f"{path_slug(grid.map_name)}-{grid.map_sha256[:12]}-{grid.region.key()}-{split}-"
            f"pl{per_level}-L{lo}_{hi}-seed{seed}.npz")
    file = cache_dir() / "paths" / name
    if file.exists():
        cached = PathRecords.load(file)
        if cached.meta.get("map_sha256") == grid.map_sha256:
            return cached  # else made for an earlier version of the map: made afresh below
    while True:
        try:
            records = make_paths(map_name, split, per_level, levels=range(lo, hi + 1),
                                 seed=seed, region=grid.region, max_goals=max(512, per_level),
                                 show_progress=False)
            break
        except ValueError:
            if hi <= lo:
                raise
            hi -= 1
    file.parent.mkdir(parents=True, exist_ok=True)
    records.save(file)
    return records


def subset_per_level(records: PathRecords, per_level: int) -> PathRecords:
    """The first `per_level` paths of every level of `records`."""
    keep = np.concatenate([np.flatnonzero(records.optimal == lv)[:per_level]
                           for lv in np.unique(records.optimal)])
    return records.take(keep)


def step_limit(optimal, multiplier):
    """The released step limit ceil(multiplier x optimal), int32: a JAX array for JAX input
    (traced or not), else a NumPy array, or an int for a Python number."""
    if isinstance(optimal, jax.Array) or isinstance(multiplier, jax.Array):
        return jnp.ceil(multiplier * jnp.asarray(optimal, jnp.float32)).astype(jnp.int32)
    limit = np.ceil(multiplier * np.asarray(optimal, np.float64)).astype(np.int32)
    return int(limit) if limit.ndim == 0 else limit


def average_ranks(x) -> np.ndarray:
    """float64 `(n,)`: 1-based ranks of `x` `(n,)`, tied values sharing their mean rank."""
    x = np.asarray(x, np.float64).reshape(-1)
    order = np.argsort(x, kind="stable")
    xs = x[order]
    first = np.r_[True, xs[1:] != xs[:-1]]  # first element of each run of equal values
    starts = np.flatnonzero(first)
    ends = np.r_[starts[1:], len(x)]
    ranks = np.empty(len(x))
    ranks[order] = ((starts + ends + 1) / 2)[np.cumsum(first) - 1]
    return ranks


def spearman(a, b) -> float:
    """Spearman rank correlation of `(n,)` and `(n,)`, ties averaged (Pearson of the
    `average_ranks`); NaN when either is constant. ValueError on mismatched or n < 2."""
    a, b = np.asarray(a, np.float64).reshape(-1), np.asarray(b, np.float64).reshape(-1)
    if a.shape != b.shape or len(a) < 2:
        raise ValueError(f"spearman needs two sequences of the same length >= 2, got "
                         f"{len(a)} and {len(b)}")
    ra, rb = average_ranks(a) - (len(a) + 1) / 2, average_ranks(b) - (len(b) + 1) / 2
    denom = math.sqrt(float((ra * ra).sum() * (rb * rb).sum()))
    return float((ra * rb).sum() / denom) if denom > 0 else float("nan")
