"""Wall time of a 1,000-episode low-level evaluation, compile included.

    PYTHONPATH=. python bench/eval.py [--quick] [--map neighborhood] [--policy FILE]
                                      [--episodes 1000] [--region X0 Y0 X1 Y1]

value: seconds for `evaluate_records` on N test paths (step limit 8 x optimal) in a fresh
process, the jit compile included (target <= 30 s on neighborhood); baseline: the same
episodes in difficulty-sorted chunks of `slots` episodes where each chunk runs until its
last episode ends (finished episodes keep costing work), same run, after compiling.
ratio = (the same refilling run again, compiled) / baseline. Without --policy a randomly
initialised policy is used (it fails nearly every episode, so every episode runs to its
step limit: the slowest case).
`--quick` uses the region (-60, -60, 19, 19) when the whole-map cache is not built.
Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from wayfinder_jax.agent.network import QNetwork, init_network  # noqa: E402
from wayfinder_jax.agent.policy import Policy, load_policy  # noqa: E402
from wayfinder_jax.base.config import EVAL_MULTIPLIER, get_preset  # noqa: E402
from wayfinder_jax.closedloop.evaluate import evaluate_records, fly_episodes  # noqa: E402
from wayfinder_jax.envs.env import WayFinderEnv  # noqa: E402
from wayfinder_jax.experiments.evaluation import fixed_subset  # noqa: E402
from wayfinder_jax.paths.committed import committed_path_file, load_paths  # noqa: E402
from wayfinder_jax.paths.generate import make_paths  # noqa: E402
from wayfinder_jax.paths.pathset import step_limit  # noqa: E402
from wayfinder_jax.world.grid import Region, grid_path, load_grid  # noqa: E402
from wayfinder_jax.world.maps import load_map  # noqa: E402

QUICK_REGION = (-60, -60, 19, 19)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--map", default="neighborhood")
    ap.add_argument("--region", nargs=4, type=int)
    ap.add_argument("--policy")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--slots", type=int, default=256)
    args = ap.parse_args()
    os.environ.setdefault("WAYFINDER_CACHE", "/tmp/wf-bench-cache")
    world = load_map(args.map)
    region = tuple(args.region) if args.region else None
    if region is None and args.quick and not grid_path(world, get_preset("cpu"),
                                                         Region.whole(world)).exists():
        region = QUICK_REGION
    if args.policy:
        policy = load_policy(args.policy)
    else:
        net = QNetwork()
        policy = Policy(params=init_network(jax.random.key(0), net, "cpu"), net=net,
                        config_json='{"preset": "cpu"}')
    grid = load_grid(world, policy.preset, region=region, show_progress=False)
    if region is None and committed_path_file(args.map, "test").exists():
        records = load_paths(args.map, "test")
    else:
        levels = range(2, 17)
        while True:
            try:
                records = make_paths(world, "test", math.ceil(args.episodes / len(levels)),
                                     levels=levels, region=grid.region, max_goals=512,
                                     show_progress=False)
                break
            except ValueError:
                levels = range(2, levels.stop - 1)
    records = fixed_subset(records, args.episodes)
    env_params = WayFinderEnv.make_params(grid, records.to_pathset(grid))

    t0 = time.perf_counter()
    res = evaluate_records(policy, env_params, grid, records, map_name=args.map,
                           split="test", slots=args.slots)
    value = time.perf_counter() - t0
    t0 = time.perf_counter()
    evaluate_records(policy, env_params, grid, records, map_name=args.map, split="test",
                     slots=args.slots)
    warm = time.perf_counter() - t0

    ps = records.to_pathset(grid)
    limit = step_limit(np.asarray(ps.optimal), EVAL_MULTIPLIER)
    n, s = len(limit), min(args.slots, len(limit))
    pad = (-n) % s
    idx = np.concatenate([np.arange(n), np.full(pad, n - 1)])
    chunks = [idx[i:i + s] for i in range(0, len(idx), s)]

    def chunked():
        outs = [fly_episodes(policy, env_params, ps.start[c], ps.goal[c],
                             jnp.asarray(limit[c]), slots=s) for c in chunks]
        return jax.block_until_ready(outs)

    chunked()  # compile
    t0 = time.perf_counter()
    outs = chunked()
    baseline = time.perf_counter() - t0
    base_success = np.concatenate([np.asarray(o.success) for o in outs])[:n].mean()
    print(f"map {args.map} region {grid.region} states {grid.num_states}: {n} episodes, "
          f"success {res.summary().success.value:.3f} (chunked baseline {base_success:.3f})")
    print(f"refilling slots: {value:.2f} s incl. compile, {warm:.2f} s compiled; sorted "
          f"chunks: {baseline:.2f} s compiled")
    print(json.dumps({"metric": "eval_wall_s", "value": round(value, 3), "unit": "s",
                      "baseline": round(baseline, 3), "ratio": round(warm / baseline, 3),
                      "compiled_s": round(warm, 3),
                      "episodes": n, "map": args.map,
                      "region": None if region is None else list(region)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
