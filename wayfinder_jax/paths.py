"""Optimal-path dataset: exact fewest-action counts, region splits, and the episode sampler.

Difficulty of a (start state, goal) pair = the fewest actions (each costing 1) under the
cache's `next_state` that bring the drone within 4 m of the goal. One backward relaxation
from a goal labels every start at once (`optimal_counts`), so a goal yields paths of every
difficulty. Splits follow the released code: validation paths lie wholly inside the
north-west quadrant (x < 0, y >= 0 about the map centre), training paths wholly outside,
test paths cross its border (start and goal on opposite sides); `all` is a whole-map set.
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
from wayfinder_jax.progress import Progress
from wayfinder_jax.world.grid import Grid, Region, region_tables
from wayfinder_jax.world.maps import REFERENCE_DIR, Map, load_map

PATHS_FORMAT_VERSION = 1
SPLITS = ("train", "val", "test", "all")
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
    limit = jnp.ceil(multiplier * paths.optimal[i]).astype(jnp.int32)
    return paths.start[i], paths.goal[i], limit


def sample_path_at_level(key, paths: PathSet, level, multiplier: float):
    """Draw uniformly among paths of optimal count `level` (an empty level falls back to all)."""
    level = jnp.clip(level, 0, paths.level_offsets.shape[0] - 2)
    lo, hi = paths.level_offsets[level], paths.level_offsets[level + 1]
    i_level = lo + jax.random.randint(key, (), 0, jnp.maximum(hi - lo, 1))
    i_any = jax.random.randint(key, (), 0, paths.start.shape[0])
    i = jnp.where(hi > lo, i_level, i_any)
    limit = jnp.ceil(multiplier * paths.optimal[i]).astype(jnp.int32)
    return paths.start[i], paths.goal[i], limit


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

    def to_pathset(self, grid: Grid) -> PathSet:
        """State indices in `grid`; raises ValueError when a path is not on the grid."""
        order = np.argsort(self.optimal, kind="stable")
        start = grid.states_of(self.start_x[order], self.start_y[order],
                               self.start_heading[order])
        optimal = self.optimal[order].astype(np.int32)
        offsets = np.searchsorted(optimal, np.arange(optimal.max() + 2)).astype(np.int32)
        goal = np.stack([self.goal_x[order], self.goal_y[order]], 1).astype(np.float32)
        return PathSet(jnp.asarray(start), jnp.asarray(goal), jnp.asarray(optimal),
                       jnp.asarray(offsets))

    def save(self, path: str | Path) -> None:
        np.savez_compressed(path, start_x=self.start_x, start_y=self.start_y,
                            start_heading=self.start_heading, goal_x=self.goal_x,
                            goal_y=self.goal_y, optimal=self.optimal,
                            meta=np.asarray(json.dumps(self.meta, sort_keys=True)))

    @classmethod
    def load(cls, path: str | Path) -> PathRecords:
        try:
            with np.load(path, allow_pickle=False) as z:
                cols = {k: z[k].astype(np.int32) for k in (
                    "start_x", "start_y", "start_heading", "goal_x", "goal_y", "optimal")}
                meta = json.loads(str(z["meta"]))
        except (OSError, KeyError, ValueError) as err:
            raise ValueError(f"{path}: not a readable path set ({err})") from err
        return cls(meta=meta, **cols)

    def bucket_counts(self) -> dict[str, int]:
        return {name: int(((self.optimal >= lo) & (self.optimal <= hi)).sum())
                for name, lo, hi in BUCKETS}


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


def make_paths(world: Map | str, split: str, per_level: int, *, levels=LEVELS, seed: int = 0,
               region: Region | None = None, goals_per_batch: int = GOALS_PER_WORD,
               per_goal_level: int = 4, max_goals: int = 4096,
               show_progress: bool = True) -> PathRecords:
    """Label `per_level` optimal paths at each difficulty in `levels` for a split.

    Goals are drawn by `seed`; each goal contributes at most `per_goal_level` starts per
    level, so the set spreads over many goals. Deterministic for a given seed.
    """
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose one of {SPLITS}")
    world = load_map(world) if isinstance(world, str) else world
    region = (region or Region.whole(world)).validate(world)
    _, cell_index, cells, nxt = region_tables(world, region)
    xy = (cells + np.asarray(world.origin)).astype(np.float32)
    inside = _quadrant(world, xy)  # per cell
    state_inside = np.repeat(inside, NUM_HEADINGS)
    goal_pool = {"val": np.flatnonzero(inside), "train": np.flatnonzero(~inside)}.get(
        split, np.arange(len(cells)))
    if len(goal_pool) == 0:
        raise ValueError(f"map {world.name!r} has no free cells for split {split!r}")
    rng = np.random.default_rng([seed, SPLITS.index(split)])
    max_level = max(levels)
    quota = {lv: per_level for lv in levels}
    chosen: list[tuple[int, int, int]] = []  # (start_state, goal_cell, level)
    nxt_dev = jnp.asarray(nxt)
    goals_used = 0
    with Progress(per_level * len(levels), f"paths {world.name}/{split}", unit="paths",
                  enabled=show_progress) as bar:
        while any(quota.values()) and goals_used < max_goals:
            goal_cells = rng.choice(goal_pool, goals_per_batch)
            goals_used += goals_per_batch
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
            elif split == "test":
                goal_in = inside[goal_cells][:, None]
                eligible = state_inside[None, :] != goal_in
            else:
                eligible = np.ones_like(goal_states)
            for g, goal_cell in enumerate(goal_cells):
                pool = np.flatnonzero(eligible[g] & (dist[g] <= max_level))
                pool_level = dist[g][pool]
                for lv in levels:
                    if not quota[lv]:
                        continue
                    candidates = pool[pool_level == lv]
                    if len(candidates) == 0:
                        continue
                    take = min(quota[lv], per_goal_level, len(candidates))
                    for s in rng.choice(candidates, take, replace=False):
                        chosen.append((int(s), int(goal_cell), lv))
                    quota[lv] -= take
                    bar.update(take)
    if any(quota.values()):
        short = {lv: q for lv, q in quota.items() if q}
        raise ValueError(f"could not find enough {split} paths on {world.name!r} after "
                         f"{goals_used} goals; missing per level: {short}")
    start = np.array([c[0] for c in chosen], np.int64)
    goal = np.array([c[1] for c in chosen], np.int64)
    meta = {"map": world.name, "map_sha256": world.sha256(), "split": split, "seed": seed,
            "per_level": per_level, "levels": list(levels), "format": PATHS_FORMAT_VERSION,
            "region": [region.x0, region.y0, region.x1, region.y1]}
    sx, sy = xy[start // NUM_HEADINGS].T.astype(np.int32)
    gx, gy = xy[goal].T.astype(np.int32)
    return PathRecords(sx, sy, (start % NUM_HEADINGS * 90).astype(np.int32), gx, gy,
                       np.array([c[2] for c in chosen], np.int32), meta)


COMMITTED_SETS = {  # (map, file split): (make_paths split, paths per level), seed 0
    ("neighborhood", "test"): ("test", 74),
    ("neighborhood", "val"): ("val", 30),
    ("blocks", "test"): ("all", 74),
    ("city", "test"): ("all", 74),
    ("coastline", "test"): ("all", 74),
}


def write_committed_sets(show_progress: bool = True) -> list[Path]:
    """Regenerate `reference_maps/paths/*.npz` (levels 2-16, seed 0)."""
    PATHS_DIR.mkdir(parents=True, exist_ok=True)
    written = []
    for (name, file_split), (split, per_level) in COMMITTED_SETS.items():
        records = make_paths(name, split, per_level, seed=0, show_progress=show_progress)
        records.save(committed_path_file(name, file_split))
        written.append(committed_path_file(name, file_split))
    return written


def committed_path_file(map_name: str, split: str) -> Path:
    return PATHS_DIR / f"{map_name}-{split}.npz"


def load_paths(map_name: str, split: str) -> PathRecords:
    """A committed validation/test set (see `wayfinder paths`)."""
    file = committed_path_file(map_name, split)
    if not file.exists():
        raise ValueError(f"no committed {split!r} path set for map {map_name!r} at {file}")
    return PathRecords.load(file)


def step_limit(optimal, multiplier: float) -> int:
    return int(math.ceil(multiplier * optimal))
