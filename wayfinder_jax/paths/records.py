"""Host-side path sets in world coordinates (what is committed): `PathRecords`, its `.npz`
file format and the checks a loaded file passes.

Path sets carry the map's content sha256 and the region they were labelled in; meeting a
grid of another map or region (`PathRecords.to_pathset`, `start_states`) raises ValueError.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from wayfinder_jax.base.npzfile import npz_headers, values
from wayfinder_jax.paths.pathset import PathSet, level_offsets
from wayfinder_jax.world.grid import Grid

PATHS_FORMAT_VERSION = 1
BUCKETS = (("<=4", 0, 4), ("5-13", 5, 13), (">=14", 14, 10**6))
COLUMNS = ("start_x", "start_y", "start_heading", "goal_x", "goal_y", "optimal")
PATH_COLUMNS = COLUMNS[:5]
"""What a path is (its start pose and goal; `closedloop.evaluate.path_key`): a set holds
each once."""

MAX_PATHS = 1 << 22
"""Rows a path-set file may hold (the largest generated set has 120,000)."""
MAX_OPTIMAL = 1024
"""The largest optimal action count a loaded path set may hold (labels stop at 16)."""


def check_path_set_headers(file, headers: dict) -> None:
    """A path set's members from their `.npy` headers, before anything is inflated: each
    column 1-D (or a scalar), numbers, at most `MAX_PATHS` rows; `meta` one string."""
    for key, (shape, dtype) in headers.items():
        if key == "meta":
            if shape != () or dtype.kind not in "US" or dtype.itemsize > 1 << 20:
                raise ValueError(f"{file}: 'meta' must be one JSON string of at most 256 K "
                                 f"characters, got shape {shape} of {dtype}")
        elif dtype.kind not in "iuf" or len(shape) > 1 or values(shape) > MAX_PATHS:
            raise ValueError(f"{file}: member {key!r} must be a column of at most "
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



def goal_of_key(key: str) -> str:
    """The goal cell of a path key (`closedloop.evaluate.path_key`: `"x,y,h->gx,gy"` -> `"gx,gy"`),
    the cluster its episode belongs to; ValueError for a key that names none."""
    _, arrow, goal = key.partition("->")
    if not arrow:
        raise ValueError(f"path key {key!r} names no goal (expected 'x,y,heading->gx,gy')")
    return goal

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
        offsets = level_offsets(optimal)
        goal = np.stack([self.goal_x[order], self.goal_y[order]], 1).astype(np.float32)
        return PathSet(jnp.asarray(start), jnp.asarray(goal), jnp.asarray(optimal),
                       jnp.asarray(offsets))

    def save(self, file: str | Path) -> None:
        """Write the set to exactly `file` (np.savez would add `.npz` to another name)."""
        with open(file, "wb") as f:
            np.savez_compressed(f, start_x=self.start_x, start_y=self.start_y,
                                start_heading=self.start_heading, goal_x=self.goal_x,
                                goal_y=self.goal_y, optimal=self.optimal,
                                meta=np.asarray(json.dumps(self.meta, sort_keys=True)))

    @classmethod
    def load(cls, file: str | Path) -> PathRecords:
        """A path-set `.npz`; ValueError naming what is wrong (unreadable, a missing or
        ragged column, a meta that is not an object, optimal counts below 1, a path held
        twice)."""
        try:
            check_path_set_headers(file, npz_headers(file))
            with np.load(file, allow_pickle=False) as z:
                cols = {k: exact_int32(z[k].reshape(-1), f"{file}: column {k!r}")
                        for k in COLUMNS}
                meta = json.loads(str(z["meta"][()]))
        except Exception as err:  # a damaged archive raises zlib, zip, struct, EOF... errors
            if isinstance(err, ValueError) and str(file) in str(err):
                raise
            raise ValueError(f"{file}: not a readable path set ({type(err).__name__}: "
                             f"{err})") from err
        lengths = {k: len(v) for k, v in cols.items()}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"{file}: the path-set columns differ in length: {lengths}")
        if not isinstance(meta, dict):
            raise ValueError(f"{file}: its meta is a {type(meta).__name__}, not an object")
        if lengths["optimal"] and cols["optimal"].min() < 1:
            raise ValueError(f"{file}: optimal action counts must be >= 1 (a step limit of 0 "
                             f"would end every episode at once)")
        if lengths["optimal"] and cols["optimal"].max() > MAX_OPTIMAL:
            raise ValueError(f"{file}: optimal action counts must be <= {MAX_OPTIMAL} (got "
                             f"{int(cols['optimal'].max())}; the step limit is 8 x optimal "
                             f"and every episode runs to it)")
        check_each_path_once(file, cols)
        return cls(meta=meta, **cols)

    def content_sha256(self) -> str:
        """sha256 of the paths themselves (the `COLUMNS`' int32 little-endian bytes, in
        order; not the meta or the file's bytes): what a run directory pins of its path set
        and what pins the committed sets (tests, `benchmark.SPLITS`)."""
        h = hashlib.sha256()
        for k in COLUMNS:
            h.update(np.ascontiguousarray(getattr(self, k), "<i4").tobytes())
        return h.hexdigest()

    def bucket_counts(self) -> dict[str, int]:
        return {name: int(((self.optimal >= lo) & (self.optimal <= hi)).sum())
                for name, lo, hi in BUCKETS}


def check_each_path_once(file, cols: dict[str, np.ndarray]) -> None:
    """ValueError naming the first two rows of `cols` that are one path (`PATH_COLUMNS`):
    a path flown twice would count twice in one run, then once on resume."""
    keys = np.stack([cols[k] for k in PATH_COLUMNS], 1)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    if len(first) == len(keys):
        return
    again = int(np.flatnonzero(first[inverse.reshape(-1)] != np.arange(len(keys)))[0])
    x, y, heading, gx, gy = (int(v) for v in keys[again])
    raise ValueError(f"{file}: rows {int(first[inverse.reshape(-1)[again]])} and {again} are "
                     f"the same path ({x},{y},{heading}->{gx},{gy}); a path set holds each "
                     f"path once: remove the repeats")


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


def subset_per_level(records: PathRecords, per_level: int) -> PathRecords:
    """The first `per_level` paths of every level of `records`."""
    keep = np.concatenate([np.flatnonzero(records.optimal == lv)[:per_level]
                           for lv in np.unique(records.optimal)])
    return records.take(keep)
