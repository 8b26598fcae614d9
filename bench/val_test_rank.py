"""Does the validation split rank policies as the test split does? (Spearman over policies.)

    PYTHONPATH=. python bench/val_test_rank.py --policies a.msgpack b.msgpack ... [--map M]
    PYTHONPATH=. python bench/val_test_rank.py --run runs/ckpt-1 runs/ckpt-2 ...
    PYTHONPATH=. python bench/val_test_rank.py --quick

Each policy flies the committed `val` and `test` sets of the map greedily with the low level
alone (`evaluate_records`, step limit 8 x optimal); the script prints both success rates per
policy and the Spearman rank correlation between them (ties averaged).
value: Spearman rho(val success, test success) over the policies (at least 5);
baseline: the same rho for the original validation design (paths wholly inside the
north-west quadrant, `make_paths(map, "val", 30, seed=0)`, the set committed before the
redraw), same policies, same run; ratio = value / baseline (null when the baseline is 0 or
undefined). `--no-baseline` skips it.
`--policies`: policy files (`wayfinder train`'s policy.msgpack) or trainer checkpoints
(`state.msgpack`, scored with the parameters validation scores, `average_params`; the run's
config.json must sit beside it). `--run DIR ...`: every `state.msgpack` under each DIR (a
DIR without one gives its policy.msgpack).
`--interpolate T ...`: add policies whose parameters are (1 - T) x a random initialisation
+ T x the shipped policy: a cheap, synthetic ladder of qualities (no training), weaker
evidence than checkpoints of a real run.
`--quick` (under 60 s): on `mini`, with small test / val_cross / val sets made on the fly
(levels 2-5), and without policies given `--interpolate 0 0.25 0.5 0.75 1`: a check of the
pipeline, not a finding about the splits.
Ends with one JSON line.

Five checkpoints of one run, cheaply (training writes one `state.msgpack`, overwritten; copy
it between short resumed legs, about 3 minutes each plus a recompile):

    wayfinder train --map neighborhood --profile cpu-hour --minutes 3 --out runs/rank --quiet
    for k in 1 2 3 4 5; do
        mkdir -p runs/rank-ckpt/$k && cp runs/rank/{state.msgpack,config.json} runs/rank-ckpt/$k/
        wayfinder train --resume runs/rank --minutes 3 --quiet
    done
    PYTHONPATH=. python bench/val_test_rank.py --run runs/rank-ckpt
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from bench.ranks import spearman  # noqa: E402
from wayfinder_jax.agent.network import init_network  # noqa: E402
from wayfinder_jax.agent.policy import Policy, load_policy, policy_bytes  # noqa: E402
from wayfinder_jax.base.rundir import CONFIG_FILE, POLICY_FILE, STATE_FILE  # noqa: E402
from wayfinder_jax.closedloop.evaluate import evaluate_records  # noqa: E402
from wayfinder_jax.envs.env import WayFinderEnv  # noqa: E402
from wayfinder_jax.paths.committed import load_paths  # noqa: E402
from wayfinder_jax.paths.generate import make_paths  # noqa: E402
from wayfinder_jax.paths.records import PathRecords  # noqa: E402
from wayfinder_jax.world.grid import load_grid  # noqa: E402

MIN_POLICIES = 5
QUICK_LEVELS = range(2, 6)


def load_checkpoint(path: Path) -> Policy:
    """A policy file, or a trainer `state.msgpack` (its `average_params`, config beside)."""
    if path.name != STATE_FILE:
        return load_policy(path)
    from flax import serialization

    config_file = path.parent / CONFIG_FILE
    if not config_file.exists():
        raise ValueError(f"{path}: a trainer checkpoint needs the run's {CONFIG_FILE} beside it")
    raw = serialization.msgpack_restore(path.read_bytes())
    try:
        params = raw["state"]["average_params"]
    except (KeyError, TypeError) as err:
        raise ValueError(f"{path}: not a trainer checkpoint with average_params") from err
    config = json.loads(config_file.read_text())
    with tempfile.TemporaryDirectory() as tmp:  # through load_policy: shapes are checked
        file = Path(tmp) / POLICY_FILE
        file.write_bytes(policy_bytes(params, config))
        return load_policy(file)


def checkpoints_in(run_dirs: list[str]) -> list[Path]:
    """Every `state.msgpack` under each directory, else its `policy.msgpack`."""
    found = []
    for d in map(Path, run_dirs):
        states = sorted(d.rglob(STATE_FILE))
        if not states and not (d / POLICY_FILE).exists():
            raise ValueError(f"{d}: no {STATE_FILE} or {POLICY_FILE} found")
        found += states or [d / POLICY_FILE]
    return found


def interpolated_policies(ts) -> list[tuple[str, Policy]]:
    """Policies `(1 - t) x random initialisation + t x shipped` for each t in `ts`."""
    shipped = load_policy()
    random = init_network(jax.random.key(0), shipped.net, shipped.preset)
    out = []
    for t in ts:
        params = jax.tree_util.tree_map(lambda a, b, t=t: (1 - t) * a + t * b, random,
                                        shipped.params)
        out.append((f"shipped x {t:.2f}", Policy(params=params, net=shipped.net,
                                                 config_json=shipped.config_json)))
    return out


def quick_sets() -> dict[str, PathRecords]:
    test = make_paths("mini", "test", 8, levels=QUICK_LEVELS, per_goal_level=1, max_per_goal=5,
                      show_progress=False)
    goals = np.stack([test.goal_x, test.goal_y], 1)
    val = make_paths("mini", "val_cross", 4, levels=QUICK_LEVELS, per_goal_level=1,
                     max_per_goal=1, avoid_goals=goals, show_progress=False)
    old = make_paths("mini", "val", 4, levels=QUICK_LEVELS, show_progress=False)
    return {"val": val, "test": test, "old_val": old}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--map", default="neighborhood")
    ap.add_argument("--policies", nargs="+", default=[], help="policy or state.msgpack files")
    ap.add_argument("--run", nargs="+", default=[], metavar="DIR",
                    help="run directories whose state.msgpack checkpoints are scored")
    ap.add_argument("--interpolate", nargs="+", type=float, default=[], metavar="T",
                    help="add policies interpolated from a random init (0) to the shipped (1)")
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip the original (inside-the-quadrant) validation design")
    ap.add_argument("--slots", type=int, default=256)
    args = ap.parse_args()
    os.environ.setdefault("WAYFINDER_CACHE", "/tmp/wf-bench-cache")
    t0 = time.perf_counter()

    files = [Path(p) for p in args.policies] + checkpoints_in(args.run)
    policies = [(str(f), load_checkpoint(f)) for f in files]
    if args.quick and not policies and not args.interpolate:
        args.interpolate = list(np.linspace(0.0, 1.0, MIN_POLICIES))
    policies += interpolated_policies(args.interpolate)
    if len(policies) < MIN_POLICIES:
        ap.error(f"give at least {MIN_POLICIES} policies (--policies / --run), got "
                 f"{len(policies)}; see the module docstring for cheap checkpoints")
    map_name = "mini" if args.quick else args.map
    if args.quick:
        sets = quick_sets()
    else:
        sets = {"val": load_paths(map_name, "val"), "test": load_paths(map_name, "test")}
        if not args.no_baseline:
            sets["old_val"] = make_paths(map_name, "val", 30, seed=0, show_progress=False)
    if args.no_baseline:
        sets.pop("old_val", None)

    grids, success = {}, {name: [] for name in sets}
    for label, policy in policies:
        if policy.preset not in grids:
            grid = load_grid(map_name, policy.preset, show_progress=False)
            for records in sets.values():
                records.check_grid(grid)  # map sha256 and region, before any episode
            grids[policy.preset] = (grid, WayFinderEnv.make_params(
                grid, sets["test"].to_pathset(grid)))
        grid, env_params = grids[policy.preset]
        row = []
        for name, records in sets.items():
            res = evaluate_records(policy, env_params, grid, records, map_name=map_name,
                                   split=name, slots=args.slots)
            rate = res.summary().success
            success[name].append(rate.value)
            row.append(f"{name} {100 * rate.value:6.2f}% (n={rate.n})")
        print(f"{label}: " + "  ".join(row), file=sys.stderr)

    rho = spearman(success["val"], success["test"])
    base = spearman(success["old_val"], success["test"]) if "old_val" in success else None
    ratio = (rho / base if base is not None and math.isfinite(base) and base != 0
             and math.isfinite(rho) else None)
    goals = {n: r.meta.get("goals") for n, r in sets.items()}
    print(f"{len(policies)} policies on {map_name}: Spearman(val, test) = {rho:.3f}"
          + ("" if base is None else f"; original inside-quadrant val: {base:.3f}")
          + f"  (paths {', '.join(f'{n} {len(r)}' for n, r in sets.items())}; goals {goals})"
          + f"  {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    clean = lambda v: None if v is None or not math.isfinite(v) else round(v, 4)
    print(json.dumps({"metric": "val_test_spearman", "value": clean(rho), "unit": "rho",
                      "baseline": clean(base), "ratio": clean(ratio),
                      "policies": len(policies), "map": map_name,
                      "success": {n: [round(v, 4) for v in s] for n, s in success.items()},
                      "paths": {n: len(r) for n, r in sets.items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
