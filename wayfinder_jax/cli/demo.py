"""`wayfinder demo`: WayFinder end to end on a crop of `neighborhood` (`demo.run_demo`),
printed as the accuracy and recovery table."""

from __future__ import annotations

from pathlib import Path

from wayfinder_jax.intervals import format_rate


def _row(name: str, low, wf) -> str:
    def rate(s):
        return format_rate(s["success_rate"], s["success_rate_ci95"])

    return f"{name:8s} {low['episodes']:8d} {rate(low):>24s} {rate(wf):>26s}"


def main(args) -> int:
    from wayfinder_jax.demo import LIVE_HINT, run_demo

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a directory")
    result = run_demo(out)
    m = result.maps["neighborhood"]
    low, wf, grid = m.low_level, m.summary, m.split.grid
    print(f"\nWayFinder demo: {low['episodes']} test paths in a {list(grid.region.bounds)} "
          f"crop of neighborhood ({grid.num_states} states); cache "
          f"{m.seconds['load_s']:.1f} s, low level {m.seconds['low_level_s']:.2f} s, "
          f"WayFinder {m.seconds['wayfinder_s']:.2f} s ({m.resumed} episodes resumed)")
    print(f"{'bucket':8s} {'episodes':>8s} {'low level':>24s} {'WayFinder + planner':>26s}")
    for bucket, b in low["buckets"].items():
        print(_row(bucket, b, wf["buckets"][bucket]))
    print(_row("all", low, wf))
    print(f"recovery rate {format_rate(wf['recovery_rate'], wf['recovery_rate_ci95'])} "
          f"({wf['recovered']} of {wf['low_level_failures']} low-level failures), failed "
          f"recovery rate "
          f"{format_rate(wf['failed_recovery_rate'], wf['failed_recovery_rate_ci95'])} "
          f"({wf['broken']} of {wf['low_level_successes']}"
          f" successes); {wf['queries']} queries ({wf['queries_per_episode']:.2f} per "
          f"episode), {wf['rejected']} rejected, {wf['parse_failures']} unparsable")
    print("wrote " + ", ".join(str(p) for p in result.written)
          + f", {out / 'episodes.jsonl'}, {out / 'figures'}, {out / 'depth_examples.png'}")
    if result.report is not None:
        print(f"browse every episode and query: {result.report} (open it in a browser)")
    print(f"the same run from the command line: wayfinder eval --map neighborhood "
          f"--high-level planner --paths {out / 'paths.npz'} --out {out}")
    print(LIVE_HINT)
    return 0


def register(sub) -> None:
    p = sub.add_parser("demo", help="WayFinder end to end on a crop of neighborhood "
                                    "(low level vs WayFinder + planner)")
    p.add_argument("--out", default="runs/demo", help="where figures and summary.json go")
    p.set_defaults(run=main)
