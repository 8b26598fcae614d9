"""WayFinder + planner evaluation wall time, and the loop's host overhead per query.

    PYTHONPATH=. python bench/closed_loop.py [--quick] [--map neighborhood] [--episodes 1000]

value: wall seconds of `wayfinder eval --map M --high-level planner --limit N --json` in a
fresh process (cache load, the low-level pass, jit compile, the closed loop, tables; no
figures), as its JSON line reports it (target <= 180 s for 1,000 neighborhood test paths).
baseline: the same closed loop run one episode at a time (one slot, answered as soon as
it triggers: the released loop's shape), timed on a subset and scaled to N episodes, same
run; ratio = baseline / value.
Overhead per query (target <= 20 ms): for up to 200 of the run's queries, the context is
rebuilt (map replayed, untimed), then the state map render + prompt (`build_query_from_
context`), the parse and the validation are timed one query at a time on one thread.
`--quick`: 100 paths in the demo's 100 x 100 m crop; `--devices N` runs the eval process on
N CPU devices (default: one per core). Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from wayfinder_jax.agent.policy import load_policy  # noqa: E402
from wayfinder_jax.closedloop.driver import Flight, decide, run_wayfinder  # noqa: E402
from wayfinder_jax.closedloop.eval_dir import load_episodes  # noqa: E402
from wayfinder_jax.closedloop.figures import query_context  # noqa: E402
from wayfinder_jax.closedloop.metrics import RATES, MapSummary  # noqa: E402
from wayfinder_jax.closedloop.settings import WayFinderConfig  # noqa: E402
from wayfinder_jax.envs.env import WayFinderEnv  # noqa: E402
from wayfinder_jax.experiments.demo import DEMO_REGION  # noqa: E402
from wayfinder_jax.highlevel.llm import LLMResponse  # noqa: E402
from wayfinder_jax.highlevel.planner import PlannerClient  # noqa: E402
from wayfinder_jax.highlevel.prompt import build_query_from_context  # noqa: E402
from wayfinder_jax.paths.generate import make_paths  # noqa: E402
from wayfinder_jax.paths.records import PathRecords  # noqa: E402
from wayfinder_jax.world.grid import Region, load_grid  # noqa: E402
from wayfinder_jax.world.maps import load_map  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def cli_run(args, tmp: Path, paths_file: Path | None) -> dict:
    cmd = [sys.executable, "-m", "wayfinder_jax.cli", "eval", "--map", args.map,
           "--high-level", "planner", "--limit", str(args.episodes), "--out",
           str(tmp / "run"), "--store", str(tmp / "outcomes.jsonl"), "--no-figures",
           "--quiet", "--json"]
    if paths_file is not None:
        cmd += ["--paths", str(paths_file), "--split", "all"]
    t0 = time.perf_counter()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    if args.devices:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={args.devices}"
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, env=env)
    wall = time.perf_counter() - t0
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    summary["process_s"] = wall
    return summary


def one_at_a_time(world, grid, records: PathRecords, n: int) -> float:
    """Seconds per episode of the closed loop with one slot (compile excluded)."""
    sub = records.take(np.arange(min(n, len(records))))
    policy = load_policy()
    params = WayFinderEnv.make_params(grid, sub.to_pathset(grid))
    config = WayFinderConfig(slots=1, query_batch=1, max_in_flight=1)
    run_wayfinder(policy, params, grid, sub.take([0]), PlannerClient(), config,
                  Flight(world=world, show_progress=False))  # compile
    t0 = time.perf_counter()
    run_wayfinder(policy, params, grid, sub, PlannerClient(), config,
                  Flight(world=world, show_progress=False))
    return (time.perf_counter() - t0) / len(sub)


def overhead_per_query(world, grid, episodes: list, limit: int = 200) -> np.ndarray:
    """Serial seconds of map render + prompt + parse + validation for sampled queries."""
    config = WayFinderConfig()
    ablation = config.prompt_ablation
    times = []
    for rec in episodes:
        for k, q in enumerate(rec.queries):
            if len(times) >= limit:
                return np.asarray(times)
            ctx = query_context(grid, world, rec, k)  # map replay: not loop overhead
            answer = LLMResponse(text=q.answer, model="planner", latency_s=0.0)
            t0 = time.perf_counter()
            build_query_from_context(ctx, ablation, size=config.image_size)
            decide(answer, ctx, config.allow_unknown)
            times.append(time.perf_counter() - t0)
    return np.asarray(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--map", default="neighborhood")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--baseline-episodes", type=int, default=20)
    ap.add_argument("--devices", type=int, default=0,
                    help="CPU devices for the eval process (default: one per core, as the "
                         "wayfinder command does)")
    args = ap.parse_args()
    world = load_map(args.map)
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        paths_file = None
        if args.quick:
            args.episodes = 100
            args.baseline_episodes = 5
            grid = load_grid(world, "cpu", region=DEMO_REGION, show_progress=False)
            records = make_paths(world, "test", math.ceil(args.episodes / 15),
                                 levels=range(2, 17), region=Region(*DEMO_REGION),
                                 show_progress=False)
            paths_file = tmp / "paths.npz"
            records.save(paths_file)
        else:
            from wayfinder_jax.paths.committed import load_paths

            grid = load_grid(world, "cpu", show_progress=False)
            records = load_paths(args.map, "test")
        summary = cli_run(args, tmp, paths_file)
        episodes = load_episodes(tmp / "run" / "episodes.jsonl")
        per_episode = one_at_a_time(world, grid, records, args.baseline_episodes)
        overhead = overhead_per_query(world, grid, episodes)
    n = summary["episodes"]
    value = summary["wall_s"]
    baseline = per_episode * n
    s = MapSummary.from_json(summary["maps"][args.map], f"maps.{args.map}.")
    rates = {f"{name}_rate": getattr(s, name).value for name in RATES}
    print(f"{args.map}: {n} episodes, WayFinder + planner success {s.success.value:.3f} "
          f"(low level {s.low_level_success.value:.3f}), recovery {s.recovery.value}, "
          f"failed recovery {s.failed_recovery.value}, {s.queries} queries")
    print(f"eval wall {value:.1f} s (process {summary['process_s']:.1f} s); one episode at a "
          f"time {per_episode:.3f} s/episode -> {baseline:.1f} s for {n}")
    print(f"overhead per query over {len(overhead)} queries: mean "
          f"{1000 * overhead.mean():.2f} ms, p50 {1000 * np.median(overhead):.2f} ms, p95 "
          f"{1000 * np.percentile(overhead, 95):.2f} ms")
    print(json.dumps({"metric": "eval_planner_wall_s", "value": round(value, 3), "unit": "s",
                      "baseline": round(baseline, 3), "ratio": round(baseline / value, 3),
                      "episodes": n, "map": args.map, "quick": args.quick,
                      "devices": args.devices or "one per core",
                      **rates, "queries": s.queries,
                      "overhead_ms_mean": round(1000 * float(overhead.mean()), 3),
                      "overhead_ms_p95": round(1000 * float(np.percentile(overhead, 95)), 3)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
