"""PlannerClient time per query on a 481 x 481 ternary map.

    PYTHONPATH=. python bench/planner.py [--quick]

value: median wall time of `PlannerClient.query` over robot/goal pairs (corner to corner
included, the wavefront's worst case), after one compiling call; baseline: a plain Python
4-connected BFS (`bfs_reference`) from the same goals on the same map, same run.
ratio = value / baseline. Target <= 50 ms. Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.highlevel.bfs_reference import bfs_reference  # noqa: E402
from wayfinder_jax.highlevel.llm import QueryContext  # noqa: E402
from wayfinder_jax.highlevel.planner import PlannerClient  # noqa: E402

N = 481
ORIGIN = (-240, -240)


def city_map(seed: int = 0) -> np.ndarray:
    """Partially observed: unknown everywhere, known free/occupied where 'seen'
    (a few wide bands), ~12% of cells in rectangular buildings."""
    rng = np.random.default_rng(seed)
    truth = np.zeros((N, N), np.int8)
    for _ in range(260):
        x, y = rng.integers(0, N - 30, 2)
        w, h = rng.integers(5, 30, 2)
        truth[x:x + w, y:y + h] = 1
    seen = np.zeros((N, N), bool)
    for _ in range(12):
        x, y = rng.integers(0, N - 120, 2)
        seen[x:x + rng.integers(40, 120), y:y + rng.integers(40, 120)] = True
    global_map = np.where(seen, truth, -1).astype(np.int8)
    return global_map


def pairs(rng, global_map: np.ndarray, k: int) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """Robot on a known-free cell (it has mapped its surroundings), goal anywhere."""
    free = np.argwhere(global_map == 0)
    trav = np.argwhere(global_map != 1)
    corner = free[np.argmin(free.sum(axis=1))]
    far = free[np.argmax(free.sum(axis=1))]
    out = [((int(corner[0]), int(corner[1])), (N - 1, N - 1)),
           ((int(far[0]), int(far[1])), (0, 0))]
    while len(out) < k:
        a = free[rng.integers(len(free))]
        b = trav[rng.integers(len(trav))]
        out.append(((int(a[0]), int(a[1])), (int(b[0]), int(b[1]))))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer queries (< 60 s)")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(1)
    global_map = city_map()
    qs = pairs(rng, global_map, 8 if args.quick else 32)
    reps = 3 if args.quick else 5
    planner = PlannerClient()

    def ctx(r, g):
        return QueryContext(global_map=global_map, origin=ORIGIN,
                            pose=(r[0] + ORIGIN[0], r[1] + ORIGIN[1], 0.0),
                            goal=(g[0] + ORIGIN[0], g[1] + ORIGIN[1]),
                            attempted=((r[0] + ORIGIN[0] + 10.0, r[1] + ORIGIN[1] + 10.0),))

    t0 = time.perf_counter()
    planner.query("", None, context=ctx(*qs[0]))
    compile_s = time.perf_counter() - t0
    per_query, methods = [], []
    for r, g in qs:
        c = ctx(r, g)
        best = np.inf
        for _ in range(reps):
            t0 = time.perf_counter()
            resp = planner.query("", None, context=c)
            best = min(best, time.perf_counter() - t0)
        per_query.append(best * 1e3)
        methods.append(resp.raw["method"])
    value = statistics.median(per_query)
    n_base = 1 if args.quick else 3
    base = []
    for r, g in qs[:n_base]:
        t0 = time.perf_counter()
        d = bfs_reference(global_map != 1, g)
        base.append((time.perf_counter() - t0) * 1e3)
        assert d[r] == planner.plan(ctx(r, g)).path_length or d[r] < 0
    baseline = statistics.median(base)
    unknown, occupied = np.mean(global_map == -1), np.mean(global_map == 1)
    print(f"map {N}x{N}, unknown {unknown:.0%}, occupied {occupied:.0%};"
          f" {len(qs)} queries, best of {reps}; first call (compile) {compile_s:.2f} s")
    print(f"PlannerClient.query median {value:.2f} ms, max {max(per_query):.2f} ms "
          f"(corner-to-corner {per_query[0]:.2f} / {per_query[1]:.2f} ms), target <= 50 ms;"
          f" methods {sorted(set(methods))}")
    print(f"plain Python BFS baseline {baseline:.1f} ms; ratio {value / baseline:.4f} "
          f"(speedup {baseline / value:.0f}x)")
    print(json.dumps({"metric": "planner_ms_per_query_481", "value": round(value, 3),
                      "unit": "ms", "baseline": round(baseline, 3),
                      "ratio": round(value / baseline, 5)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
