"""The committed path sets (`reference_maps/paths/`): how each is made, writing them, loading
them with their map-version check, and the sets a trainer uses.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wayfinder_jax.base.config import REACH_RADIUS_M
from wayfinder_jax.paths.generate import LEVELS, make_paths
from wayfinder_jax.paths.records import PathRecords
from wayfinder_jax.world.grid import Grid
from wayfinder_jax.world.maps import (
    MANIFEST,
    REFERENCE_DIR,
    check_writable,
    path_slug,
    reference_names,
)

PATHS_DIR = REFERENCE_DIR / "paths"


@dataclass(frozen=True)
class SetSpec:
    """How a committed set is made (seed 0): `make_paths(map, split, per_level, levels=...,
    per_goal_level=..., max_per_goal=..., land_only=...)`; `avoid` names a file split of the
    same map whose goals this set keeps more than `avoid_radius_m` away from."""

    split: str
    per_level: int
    levels: tuple[int, ...] = LEVELS
    per_goal_level: int = 1
    max_per_goal: int | None = 5
    land_only: bool = False
    avoid: str | None = None
    avoid_radius_m: float = REACH_RADIUS_M
    seed: int = 0


COMMITTED_SETS = {  # (map, file split): spec
    ("neighborhood", "test"): SetSpec("test", 74),
    ("neighborhood", "val"): SetSpec("val_cross", 30, max_per_goal=1, avoid="test"),
    ("neighborhood", "val-far"): SetSpec("val_cross", 60, max_per_goal=1, avoid="test",
                                         avoid_radius_m=20.0, seed=1),
    ("blocks", "test"): SetSpec("all", 74),
    ("city", "test"): SetSpec("all", 74),
    ("coastline", "test"): SetSpec("all", 74, land_only=True),
    ("neighborhood-s24", "test"): SetSpec("all", 74),
    ("neighborhood-s104", "val"): SetSpec("all", 30, max_per_goal=1),
}
"""Test sets: one start per goal and level, at most 5 paths per goal (>= 222 goals). The
neighborhood validation set is built like its test set (crossing the quadrant border), one
path per goal (450 goals), from its own seed stream and away from the test goals. The
reporting layout `neighborhood-s24` (the training world's generator at seed 24, never trained
on) is tested on its whole map, like the unseen worlds. The validation layout
`neighborhood-s104` (held out from `wayfinder train --layouts K`) is validated on its whole
map, one path per goal (450 goals), like neighborhood's own validation set. `val-far`
(issue 38's selection set, docs/protocol.md) is built like `val` from another seed, 900 paths,
one per goal, every goal at least 20 m from every test goal."""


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
    return make_paths(name, spec.split, spec.per_level, levels=spec.levels, seed=spec.seed,
                      per_goal_level=spec.per_goal_level, max_per_goal=spec.max_per_goal,
                      land_only=spec.land_only, avoid_goals=avoid_goals,
                      avoid_radius_m=spec.avoid_radius_m, show_progress=show_progress)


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
                   levels: tuple[int, int], seed: int, whole_map: bool,
                   show_progress: bool = False) -> PathRecords:
    """A trainer's `train` / `val` paths: the committed set of a reference map (whole map
    only), else a generated one, cached in the user cache dir under the map's slug and hash.

    On neighborhood the committed `val` set is built like the test split (`val_cross`: paths
    cross the quadrant border, one per goal, away from the test goals), so validation ranks
    policies as the test set does; elsewhere `val` is generated inside the quadrant. Small
    maps or regions without the longest levels get the levels they have (`levels` is the
    inclusive (min, max) wanted). `show_progress`: a bar while a set is generated.
    """
    from wayfinder_jax.base.cachedir import cache_dir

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
                                 show_progress=show_progress)
            break
        except ValueError:
            if hi <= lo:
                raise
            hi -= 1
    file.parent.mkdir(parents=True, exist_ok=True)
    records.save(file)
    return records
