"""The difficulty figures of a map, with a path set and the greedy low level flying it
(`wayfinder maps --stats`).

    stats = map_stats("neighborhood")            # its committed test set for the path figures
    stats = map_stats("mine.npz", paths=records)   # a user map: path figures only with paths

The cell figures are `world.stats.cell_stats`'s. Path figures (None without a path set):

- `route_over_manhattan` p50 / p99: per path, the shortest 4-connected route in cells from
  the start cell to the goal cell over the free cells of the set's region, divided by their
  Manhattan distance (paths with Manhattan distance 0, or no route, are left out;
  `world.stats.route_over_manhattan`);
- `greedy`: the success rate, overall and per bucket, of `GreedyPolicy` flying the paths
  with the evaluation's step limit (8 x optimal) on the map's transition table alone: no
  depth cache is built or read.
"""

from __future__ import annotations

import json
import time

import numpy as np

from wayfinder_jax.agent.greedy import GreedyPolicy
from wayfinder_jax.base.config import EVAL_MULTIPLIER
from wayfinder_jax.base.intervals import format_rate
from wayfinder_jax.closedloop.evaluate import evaluate_records
from wayfinder_jax.envs.env import WayFinderEnv
from wayfinder_jax.paths.committed import committed_path_file, load_paths
from wayfinder_jax.paths.records import PathRecords
from wayfinder_jax.world.grid import Region, transition_grid
from wayfinder_jax.world.maps import MANIFEST, REFERENCE_DIR, Map, load_map, reference_names
from wayfinder_jax.world.stats import cell_stats, route_over_manhattan


def _is_reference(world: Map) -> bool:
    if world.name not in reference_names():
        return False
    entry = json.loads((REFERENCE_DIR / MANIFEST).read_text())["maps"][world.name]
    return entry["sha256"] == world.sha256()


def default_paths(world: Map) -> PathRecords | None:
    """The committed test set of a reference map, or None (a user map, or no set)."""
    if _is_reference(world) and committed_path_file(world.name, "test").exists():
        return load_paths(world.name, "test")
    return None


def path_stats(world: Map, paths: PathRecords) -> dict:
    """Route-over-Manhattan and greedy figures of `paths` (PathRecords) on `world`, in the
    set's region (its meta `region`, default the whole map)."""
    region = paths.meta.get("region")
    grid = transition_grid(world, None if region is None else Region(*map(int, region)))
    pathset = paths.to_pathset(grid)  # ValueError when a path is not on the grid
    ox, oy = world.origin
    start = np.stack([paths.start_x - ox, paths.start_y - oy], 1)
    goal = np.stack([paths.goal_x - ox, paths.goal_y - oy], 1)
    route = route_over_manhattan(grid.cell_index >= 0, start, goal)
    summary = evaluate_records(GreedyPolicy(), WayFinderEnv.make_params(grid, pathset), grid,
                               paths, map_name=world.name,
                               split=str(paths.meta.get("split", "?")),
                               multiplier=EVAL_MULTIPLIER).summary()
    greedy = {**_rate_json(summary.success),
              "buckets": {name: _rate_json(rate) for name, rate in summary.buckets.items()}}
    return {"paths": len(paths), "route_over_manhattan": route, "greedy": greedy}


def _rate_json(rate) -> dict:
    """A `metrics.Rate` under the stats' names: success_rate (None without episodes), its
    goal-clustered and Wilson intervals, episodes."""
    j = rate.to_json()
    return {"success_rate": j["rate"], "success_rate_ci95": j["ci95"],
            "success_rate_ci95_wilson": j["ci95_wilson"], "episodes": j["n"]}


def map_stats(world: Map | str, paths: PathRecords | None = None) -> dict:
    """Difficulty figures of a map (see the module docstring); `paths` (PathRecords)
    defaults to a reference map's committed test set, else the path figures are None.

    Returns a JSON-ready dict: map, sha256, size, free_fraction, dead_end_share,
    clearance_m {p10, p50, p90}, free_run_m {p50}, paths (count or None),
    route_over_manhattan {p50, p99, paths} or None, greedy {success_rate,
    success_rate_ci95 (goal-clustered), success_rate_ci95_wilson, episodes, buckets} or None,
    wall_s.
    """
    t0 = time.perf_counter()
    world = load_map(world) if isinstance(world, str) else world
    out = {**cell_stats(world), "paths": None, "route_over_manhattan": None, "greedy": None}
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
