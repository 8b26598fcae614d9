"""Labelled optimal paths per second (the path-dataset generator).

    python bench/paths.py [--quick] [--map neighborhood] [--split test]

value: paths/s of `make_paths` for a split spread evenly over levels 2-16 (transition
table and compile included); baseline: a plain Python breadth-first search labelling
paths one start-goal pair at a time over the same `next_state`, same run.
ratio = value / baseline. Target >= 200 paths/s on neighborhood.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wayfinder_jax import load_map, make_paths  # noqa: E402
from wayfinder_jax.world.grid import Region, region_tables  # noqa: E402


def bfs_label(nxt, near, start: int) -> int:
    seen, queue = {start: 0}, deque([start])
    while queue:
        s = queue.popleft()
        if near[s]:
            return seen[s]
        for t in nxt[s]:
            t = int(t)
            if t not in seen:
                seen[t] = seen[s] + 1
                queue.append(t)
    return -1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--map", default="neighborhood")
    ap.add_argument("--split", default="test")
    args = ap.parse_args()
    per_level = 10 if args.quick else 74
    start = time.perf_counter()
    records = make_paths(args.map, args.split, per_level, seed=1)
    elapsed = time.perf_counter() - start
    rate = len(records) / elapsed

    world = load_map(args.map)
    _, cell_index, cells, nxt = region_tables(world, Region.whole(world))
    xy = np.repeat(cells + np.asarray(world.origin), 4, axis=0)
    n = 3 if args.quick else 10
    start = time.perf_counter()
    for i in range(n):
        near = np.hypot(*(xy - [records.goal_x[i], records.goal_y[i]]).T) <= 4.0
        ix, iy = records.start_x[i] - world.origin[0], records.start_y[i] - world.origin[1]
        s = int(cell_index[ix, iy]) * 4 + int(records.start_heading[i]) // 90
        assert bfs_label(nxt, near, s) == records.optimal[i]
    baseline = n / (time.perf_counter() - start)
    print(f"{len(records)} {args.split} paths on {args.map} in {elapsed:.1f} s = {rate:.0f} "
          f"paths/s; plain BFS {baseline:.2f} paths/s", file=sys.stderr)
    print(json.dumps({"metric": "paths_per_s", "value": round(rate, 1), "unit": "paths/s",
                      "baseline": round(baseline, 2), "ratio": round(rate / baseline, 1)}))


if __name__ == "__main__":
    main()
