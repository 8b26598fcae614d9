"""The generalization regime: the shipped DQN and the greedy baseline on every large map, at
the reference generator seed and a second one, with the conditions of the worlds issue.

    PYTHONPATH=. python bench/worlds.py [--quick] [--maps neighborhood blocks coastline city]
                                        [--second-seed-offset 1] [--no-second-seed]
                                        [--policy A.msgpack B.msgpack C.msgpack]

For each map and seed: the test set (the committed one at the reference seed; at the second
seed a fresh set of the same `COMMITTED_SETS` spec on the regenerated map), the `cpu` grid
cache (built into the user cache dir when missing: about 2-4 minutes per 481 x 481 map on 2
cores), then `evaluate_records` with the shipped policy and with `GreedyPolicy`. Prints one
row per (map, seed): DQN and greedy success, the share of the greedy's headroom the DQN
closes ((dqn - greedy) / (1 - greedy)), and the DQN's failures, each rate with its 95%
Wilson interval; with several `--policy` files (training seeds) each policy's row and their
mean over seeds (Student's t interval from 3 seeds, else min-max); then whether the issue's
conditions hold at each seed, per policy and for the mean (and for the unseen maps' second
seeds against the training map as trained, seed 23). `--quick` runs `mini` alone (its seed
changes nothing) on a small set. Ends with one JSON line: value = low-level failures over
the four test splits at the reference seed (mean over the policies), baseline = the issue's
1,000, ratio = value / baseline.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


import numpy as np  # noqa: E402

from wayfinder_jax.agent.greedy import GreedyPolicy  # noqa: E402
from wayfinder_jax.agent.policy import load_policy  # noqa: E402
from wayfinder_jax.base.cachedir import cache_dir  # noqa: E402
from wayfinder_jax.base.intervals import format_over_seeds, format_rate, over_seeds  # noqa: E402
from wayfinder_jax.closedloop.evaluate import evaluate_records  # noqa: E402
from wayfinder_jax.envs.env import WayFinderEnv  # noqa: E402
from wayfinder_jax.paths.committed import COMMITTED_SETS, load_paths  # noqa: E402
from wayfinder_jax.paths.generate import make_paths  # noqa: E402
from wayfinder_jax.world.generate import REFERENCE_SPECS, generate_map  # noqa: E402
from wayfinder_jax.world.grid import load_grid  # noqa: E402
from wayfinder_jax.world.maps import load_map, save_map  # noqa: E402

MAPS = ("neighborhood", "blocks", "coastline", "city")


def test_set(name: str, seed: int, world):
    """The committed test set at the reference seed, else one of the same spec on `world`."""
    if seed == REFERENCE_SPECS[name]["seed"]:
        return load_paths(name, "test")
    spec = COMMITTED_SETS[(name, "test")]
    return make_paths(world, spec.split, spec.per_level, levels=spec.levels, seed=0,
                      per_goal_level=spec.per_goal_level, max_per_goal=spec.max_per_goal,
                      land_only=spec.land_only, show_progress=False)


def measure(name: str, seed: int, policies: list, quick: bool) -> dict:
    """One (map, seed): the greedy baseline and every DQN policy on its test set, each rate
    with its Wilson interval; per policy its closed share and failures."""
    t0 = time.perf_counter()
    if seed == REFERENCE_SPECS[name]["seed"]:
        world = load_map(name)
        source = name
    else:
        world = generate_map(name, seed)
        source = cache_dir() / "maps" / f"{name}-seed{seed}.npz"
        source.parent.mkdir(parents=True, exist_ok=True)
        save_map(world, source)
    if quick:
        records = make_paths(world, "all", 6, levels=range(2, 7), seed=0, per_goal_level=1,
                             max_per_goal=3, show_progress=False)
    else:
        records = test_set(name, seed, world)
    grid = load_grid(source if isinstance(source, str) else world, "cpu")
    params = WayFinderEnv.make_params(grid, records.to_pathset(grid))
    row = {"map": name, "seed": seed, "paths": len(records),
           "goals": int(len(set(zip(records.goal_x.tolist(), records.goal_y.tolist(),
                                            strict=True))))}

    def fly(low):
        rate = evaluate_records(low, params, grid, records, map_name=name,
                                split=f"seed{seed}").summary().success
        return rate.value, list(rate.ci95)

    row["greedy"], row["greedy_ci95"] = fly(GreedyPolicy())
    flown = [fly(policy) for policy in policies]
    row["dqn"] = [rate for rate, _ in flown]
    row["dqn_ci95"] = [ci for _, ci in flown]
    row["dqn_failures"] = [int(round((1 - rate) * len(records))) for rate in row["dqn"]]
    row["closed_share"] = [closed_share(rate, row["greedy"]) for rate in row["dqn"]]
    row["wall_s"] = round(time.perf_counter() - t0, 1)
    return row


def closed_share(dqn: float, greedy: float) -> float:
    """The share of the greedy baseline's headroom the DQN closes."""
    return (dqn - greedy) / max(1 - greedy, 1e-9)


def one_policy(by_map: dict, i: int | None) -> dict:
    """map -> {dqn, greedy, closed_share, dqn_failures} of policy `i` (None: the mean over
    the policies), the shape `conditions` reads."""
    out = {}
    for m, r in by_map.items():
        pick = (lambda v: float(np.mean(v))) if i is None else (lambda v: v[i])
        dqn = pick(r["dqn"])
        out[m] = {"dqn": dqn, "greedy": r["greedy"], "closed_share": closed_share(dqn, r["greedy"]),
                  "dqn_failures": pick(r["dqn_failures"])}
    return out


def conditions(rows: dict) -> dict:
    """The worlds issue's four conditions at one seed (rows: map -> row)."""
    nh, bl, co, ci = (rows[m] for m in MAPS)
    unseen = (bl, co, ci)
    return {
        "blocks <= neighborhood + 5": bl["dqn"] <= nh["dqn"] + 0.05,
        "coastline <= neighborhood - 10": co["dqn"] <= nh["dqn"] - 0.10,
        "city < coastline": ci["dqn"] < co["dqn"],
        "smaller closed share on every unseen map": all(
            r["closed_share"] < nh["closed_share"] for r in unseen),
        ">= 1000 failures in all": sum(r["dqn_failures"] for r in rows.values()) >= 1000,
        ">= 100 failures on each unseen map": all(r["dqn_failures"] >= 100 for r in unseen),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="mini alone, a small set (< 60 s)")
    ap.add_argument("--maps", nargs="+", default=list(MAPS))
    ap.add_argument("--second-seed-offset", type=int, default=1)
    ap.add_argument("--no-second-seed", action="store_true")
    ap.add_argument("--policy", nargs="+", default=[None],
                    help="DQN policy files, e.g. one per training seed (default: the shipped "
                         "one); several are also summarised as their mean over seeds")
    args = ap.parse_args()
    policies = [load_policy(p) for p in args.policy]
    maps = ["mini"] if args.quick else args.maps
    seeds = {m: [REFERENCE_SPECS[m]["seed"]] for m in maps}
    if not (args.quick or args.no_second_seed):
        for m in maps:
            seeds[m].append(REFERENCE_SPECS[m]["seed"] + args.second_seed_offset)
    rows: dict[int, dict] = {}
    for i, file in enumerate(args.policy):
        print(f"policy {i}: {file or 'the shipped policy'}")
    for m in maps:
        for k, seed in enumerate(seeds[m]):
            r = measure(m, seed, policies, args.quick)
            rows.setdefault(k, {})[m] = r
            print(f"{m} seed {seed}: {r['paths']} paths, {r['goals']} goals, greedy "
                  f"{format_rate(r['greedy'], r['greedy_ci95'])} ({r['wall_s']:.1f} s)")
            for i, (rate, ci) in enumerate(zip(r["dqn"], r["dqn_ci95"], strict=True)):
                print(f"  policy {i}: dqn {format_rate(rate, ci)}, closed "
                      f"{r['closed_share'][i]:.3f}, {r['dqn_failures'][i]} failures")
            if len(policies) > 1:
                print(f"  mean over seeds: dqn {format_over_seeds(over_seeds(r['dqn']))}, "
                      f"closed {np.mean(r['closed_share']):.3f}", flush=True)
    checks = []
    for k, by_map in rows.items():
        if set(MAPS) <= set(by_map):
            checks.append(("reference seeds" if k == 0 else
                           f"seeds + {args.second_seed_offset}", by_map))
    if len(checks) == 2:  # the unseen maps' second seeds against the training map itself
        checks.append((f"unseen maps at seeds + {args.second_seed_offset}, neighborhood as "
                       "trained", {**checks[1][1], "neighborhood": rows[0]["neighborhood"]}))
    which_policies = list(range(len(policies))) + ([None] if len(policies) > 1 else [])
    for which, by_map in checks:
        for i in which_policies:
            label = "mean over seeds" if i is None else f"policy {i}"
            for cond, ok in conditions(one_policy(by_map, i)).items():
                print(f"{which}, {label}: {cond}: {'met' if ok else 'MISSED'}")
    print(json.dumps({"rows": [r for by_map in rows.values() for r in by_map.values()]}))
    failures = float(np.mean([sum(r["dqn_failures"][i] for r in rows[0].values())
                              for i in range(len(policies))]))
    print(json.dumps({"metric": "low-level failures over the test splits (reference seeds, "
                                "mean over policies)",
                      "value": failures, "unit": "episodes", "baseline": 1000,
                      "ratio": round(failures / 1000, 3)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
