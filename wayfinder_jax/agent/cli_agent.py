"""`wayfinder train` and `wayfinder eval` (low-level policy only: `--high-level none`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

LARGE_MAPS = ("neighborhood", "blocks", "coastline", "city")


def register(sub) -> None:
    p = sub.add_parser("train", help="train the low-level DQN policy (fused JAX loop)")
    p.add_argument("--map", default="neighborhood", help="map to train on")
    p.add_argument("--preset", default="cpu", choices=["cpu", "paper"])
    p.add_argument("--minutes", type=float, help="stop (and checkpoint) after this wall time")
    p.add_argument("--resume", metavar="DIR", help="continue the run saved in DIR")
    p.add_argument("--out", metavar="DIR", help="run directory (default runs/<map>-seed<S>)")
    p.add_argument("--region", nargs=4, type=int, metavar=("X0", "Y0", "X1", "Y1"),
                   help="train inside this world box only (a smaller cache)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--profile", choices=["released", "cpu-hour"], default="released",
                   help="released: the SB3 defaults; cpu-hour: the one-hour CPU config "
                        "(docs/policy.md and docs/fidelity.md)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a TrainConfig field (JSON value), e.g. --set num_envs=16")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_train)

    p = sub.add_parser("eval", help="evaluate a policy on a map's path split")
    p.add_argument("--map", action="append", required=True,
                   help="map name (repeatable), or 'all' for the four large maps")
    p.add_argument("--split", default="test", choices=["train", "val", "test", "all"])
    p.add_argument("--high-level", default="none", choices=["none"],
                   help="high-level planner (only 'none' here: the low-level policy alone)")
    p.add_argument("--limit", type=int, help="evaluate a fixed random subset of N paths")
    p.add_argument("--policy", help="policy file (default: the shipped one)")
    p.add_argument("--paths", help="path-set .npz to use instead of the committed split")
    p.add_argument("--store", help="episode outcome JSONL (default: in the cache dir)")
    p.add_argument("--slots", type=int, default=256, help="episodes run at once")
    p.add_argument("--json", action="store_true", help="end with one JSON summary line")
    p.set_defaults(run=_eval)


def parse_overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--set expects FIELD=VALUE, got {item!r}")
        try:
            out[name] = json.loads(value)
        except ValueError:
            out[name] = value
    return out


def _train(args) -> int:
    import jax

    from wayfinder_jax.agent.train import CPU_HOUR, TrainConfig, make_train

    if args.resume:
        run_dir = Path(args.resume)
        config = TrainConfig.from_json(json.loads((run_dir / "config.json").read_text()))
    else:
        fields = {"map": args.map, "preset": args.preset,
                  "region": tuple(args.region) if args.region else None,
                  **(CPU_HOUR if args.profile == "cpu-hour" else {}),
                  **parse_overrides(args.set)}
        config = TrainConfig.from_json(fields)
        run_dir = Path(args.out or f"runs/{Path(config.map).stem}-seed{args.seed}")
    train = make_train(config)
    result = train(jax.random.key(args.seed), run_dir=None if args.resume else run_dir,
                   resume=args.resume, minutes=args.minutes, show_progress=not args.quiet)
    last = result["metrics"][-1] if result["metrics"] else {}
    print(f"stopped ({result['stopped']}) at {last.get('env_steps', 0):,} env steps, "
          f"{last.get('updates', 0):,} updates; best validation accuracy "
          f"{result['best_accuracy']:.3f}; run directory {run_dir} (policy.msgpack, "
          f"metrics.jsonl, learning_curve.png)")
    return 0


def _select(records, limit: int | None):
    import numpy as np

    from wayfinder_jax.paths import PathRecords

    if limit is None or limit >= len(records):
        return records
    keep = np.sort(np.random.default_rng(0).permutation(len(records))[:limit])
    cols = {k: getattr(records, k)[keep] for k in (
        "start_x", "start_y", "start_heading", "goal_x", "goal_y", "optimal")}
    return PathRecords(meta=records.meta, **cols)


def _eval(args) -> int:
    import time

    from wayfinder_jax.agent.evaluate import OutcomeStore, evaluate_records, summarize
    from wayfinder_jax.agent.policy import load_policy
    from wayfinder_jax.cachedir import cache_dir
    from wayfinder_jax.env import WayFinderEnv
    from wayfinder_jax.paths import PathRecords, load_paths
    from wayfinder_jax.world.grid import load_grid

    t0 = time.perf_counter()
    maps = [m for name in args.map for m in (LARGE_MAPS if name == "all" else [name])]
    if args.paths and len(maps) > 1:
        raise ValueError("--paths names one path set; give a single --map with it")
    policy = load_policy(args.policy)
    store = OutcomeStore(Path(args.store) if args.store else
                         cache_dir() / "eval" / "outcomes.jsonl")
    per_map, everything = {}, []
    for name in maps:
        records = PathRecords.load(args.paths) if args.paths else load_paths(name, args.split)
        records = _select(records, args.limit)
        grid = load_grid(name, policy.preset, region=records.meta.get("region"))
        env_params = WayFinderEnv.make_params(grid, records.to_pathset(grid))
        res = evaluate_records(policy, env_params, grid, records, map_name=name,
                               split=args.split, high_level=args.high_level, store=store,
                               slots=args.slots)
        everything += res.pop("outcomes")
        per_map[name] = res
        buckets = ", ".join(f"{b} {_pct(v['success_rate'])} (n={v['episodes']})"
                            for b, v in res["buckets"].items())
        print(f"{name}/{args.split} high-level {args.high_level}: {res['episodes']} episodes, "
              f"success {_pct(res['success_rate'])}  [{buckets}]  {res['wall_s']:.1f} s"
              f" ({res['reused']} reused)")
    total = summarize(everything)
    wall = time.perf_counter() - t0
    if len(maps) > 1:
        print(f"overall: {total['episodes']} episodes, success {_pct(total['success_rate'])}")
    if args.json:
        print(json.dumps({"success_rate": total["success_rate"], "episodes": total["episodes"],
                          "wall_s": round(wall, 3), "buckets": total["buckets"],
                          "split": args.split, "high_level": args.high_level,
                          "maps": per_map}))
    sys.stdout.flush()
    return 0


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.2f}%"
