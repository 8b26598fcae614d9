"""`wayfinder demo`: WayFinder end to end on a crop of `neighborhood`, no LLM server needed.

Builds (or loads) the `cpu` grid cache of a 100 x 100 m crop, labels a fixed set of test
paths in it (the test split's rule, seed 0), flies them all with the shipped low-level
policy alone and with WayFinder + `PlannerClient` (the classical stand-in for the MLLM,
answering in the MLLM's format from the ray-traced map), and prints the accuracy and
recovery table, every rate with its 95% Wilson interval. Writes `summary.json`,
`episodes.jsonl`, the trajectories with their triggers and waypoints, a state map exactly as
a model would receive it, and depth images.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from wayfinder_jax.intervals import format_rate

DEMO_REGION = (-120, -40, -21, 59)  # a 100 x 100 m crop with cul-de-sacs and fenced yards
LIVE_HINT = ("Point the same run at a live model: `ollama pull gemma3:27b`, then\n"
             "  wayfinder eval --map neighborhood --high-level ollama --model gemma3:27b "
             "--limit 100\n"
             "(or --high-level openai --url http://HOST:8000 for vLLM); see README.")


def run_demo(out: Path, region=DEMO_REGION, per_level: int = 8, seed: int = 0,
             max_level: int = 16, policy_path: Path | None = None,
             show_progress: bool = True) -> dict:
    """Run the demo and return its summary (also written to `out/summary.json`)."""
    import numpy as np

    from wayfinder_jax.agent.evaluate import evaluate_records
    from wayfinder_jax.agent.policy import DEFAULT_POLICY, load_policy
    from wayfinder_jax.closedloop.driver import WayFinderConfig, run_wayfinder
    from wayfinder_jax.closedloop.figures import query_image, trajectory_figure
    from wayfinder_jax.closedloop.metrics import summarize_run
    from wayfinder_jax.env import WayFinderEnv
    from wayfinder_jax.highlevel.planner import PlannerClient
    from wayfinder_jax.paths.generate import make_paths
    from wayfinder_jax.world.grid import Region, load_grid
    from wayfinder_jax.world.maps import load_map
    from wayfinder_jax.world.topview import depth_strip

    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    world = load_map("neighborhood")
    grid = load_grid(world, "cpu", region=region, show_progress=show_progress)
    t_cache = time.perf_counter() - t0
    records = make_paths(world, "test", per_level, levels=range(2, max_level + 1), seed=seed,
                         region=Region(*region), show_progress=False)
    policy = load_policy(policy_path or DEFAULT_POLICY)
    params = WayFinderEnv.make_params(grid, records.to_pathset(grid))
    t1 = time.perf_counter()
    low = evaluate_records(policy, params, grid, records, map_name="neighborhood",
                           split="demo")
    t_low = time.perf_counter() - t1
    t2 = time.perf_counter()
    episodes = run_wayfinder(policy, params, grid, records, PlannerClient(), WayFinderConfig(),
                             world=world, show_progress=show_progress, label="WayFinder")
    t_wf = time.perf_counter() - t2
    for rec, ll in zip(episodes, low["outcomes"], strict=True):
        rec.update(map="neighborhood", split="demo", high_level="planner",
                   low_level_success=ll["success"], low_level_steps=ll["steps"])
    with open(out / "episodes.jsonl", "w") as f:
        f.writelines(json.dumps(r, sort_keys=True) + "\n" for r in episodes)
    wf = summarize_run(episodes)
    summary = {"map": "neighborhood", "region": list(region), "states": grid.num_states,
               "episodes": len(records), "low_level": {k: low[k] for k in (
                   "success_rate", "success_rate_ci95", "buckets")}, "wayfinder_planner": wf,
               "cache_s": round(t_cache, 1), "low_level_s": round(t_low, 2),
               "wayfinder_s": round(t_wf, 2)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    trajectory_figure(world, episodes).save(out / "trajectories.png")
    queried = [r for r in episodes if r["queries"] and not r["low_level_success"]
               and r["success"]] or [r for r in episodes if r["queries"]]
    if queried:
        (out / "state_map.png").write_bytes(query_image(grid, world, queried[0], 0))
    sample = [int(s) for s in grid.states_of(records.start_x, records.start_y,
                                             records.start_heading)[::max(1, len(records)
                                                                          // 6)][:6]]
    depth_strip(np.stack([np.asarray(grid.depth[s]) for s in sample])).save(
        out / "depth_examples.png")
    return summary


def _row(name: str, low, wf) -> str:
    def rate(s):
        return format_rate(s["success_rate"], s["success_rate_ci95"])

    return f"{name:8s} {low['episodes']:8d} {rate(low):>24s} {rate(wf):>26s}"


def main(args) -> int:
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a directory")
    s = run_demo(out)
    low, wf = s["low_level"], s["wayfinder_planner"]
    print(f"\nWayFinder demo: {s['episodes']} test paths in a {s['region']} crop of "
          f"neighborhood ({s['states']} states); cache {s['cache_s']} s, low level "
          f"{s['low_level_s']} s, WayFinder {s['wayfinder_s']} s")
    print(f"{'bucket':8s} {'episodes':>8s} {'low level':>24s} {'WayFinder + planner':>26s}")
    for bucket, b in low["buckets"].items():
        print(_row(bucket, b, wf["buckets"][bucket]))
    print(_row("all", {"episodes": s["episodes"], **low}, wf))
    print(f"recovery rate {format_rate(wf['recovery_rate'], wf['recovery_rate_ci95'])} "
          f"({wf['recovered']} of {wf['low_level_failures']} low-level failures), failed "
          f"recovery rate "
          f"{format_rate(wf['failed_recovery_rate'], wf['failed_recovery_rate_ci95'])} "
          f"({wf['broken']} of {wf['low_level_successes']}"
          f" successes); {wf['queries']} queries ({wf['queries_per_episode']:.2f} per "
          f"episode), {wf['rejected']} rejected, {wf['parse_failures']} unparsable")
    print(f"wrote {out / 'summary.json'}, {out / 'episodes.jsonl'}, {out / 'trajectories.png'}"
          f", {out / 'state_map.png'}, {out / 'depth_examples.png'}")
    print(LIVE_HINT)
    return 0


def register(sub) -> None:
    p = sub.add_parser("demo", help="WayFinder end to end on a crop of neighborhood "
                                    "(low level vs WayFinder + planner)")
    p.add_argument("--out", default="runs/demo", help="where figures and summary.json go")
    p.set_defaults(run=main)
