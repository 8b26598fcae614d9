"""`wayfinder demo`: WayFinder end to end on a crop of `neighborhood` (`demo.run_demo`),
printed as the accuracy and recovery table."""

from __future__ import annotations

from pathlib import Path

from wayfinder_jax.base.intervals import format_rate


def _rate(rate) -> str:
    """A `metrics.Rate` with its goal-clustered interval ('-' for None)."""
    return "-" if rate is None else format_rate(rate.value, rate.ci95)


def _row(name: str, low, wf) -> str:
    """One line of the table: the low level's and WayFinder's success `Rate`s."""
    return f"{name:8s} {low.n:8d} {_rate(low):>24s} {_rate(wf):>26s}"


def main(args) -> int:
    from wayfinder_jax.experiments.demo import LIVE_HINT, run_demo

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a directory")
    result = run_demo(out)
    m = result.maps["neighborhood"]
    low, wf, grid = m.low_level_summary, m.summary, m.split.grid
    print(f"\nWayFinder demo: {low.episodes} test paths in a {list(grid.region.bounds)} "
          f"crop of neighborhood ({grid.num_states} states); cache "
          f"{m.seconds['load_s']:.1f} s, low level {m.seconds['low_level_s']:.2f} s, "
          f"WayFinder {m.seconds['wayfinder_s']:.2f} s ({m.resumed} episodes resumed)")
    print(f"{'bucket':8s} {'episodes':>8s} {'low level':>24s} {'WayFinder + planner':>26s}")
    for bucket, b in low.buckets.items():
        print(_row(bucket, b, wf.buckets[bucket]))
    print(_row("all", low.success, wf.success))
    print(f"recovery rate {_rate(wf.recovery)} ({wf.recovery.count} of {wf.recovery.n} "
          f"low-level failures), failed recovery rate {_rate(wf.failed_recovery)} "
          f"({wf.failed_recovery.count} of {wf.failed_recovery.n} successes); {wf.queries} "
          f"queries ({wf.queries_per_episode:.2f} per episode), {wf.rejected} rejected, "
          f"{wf.parse_failures} unparsable; [lo, hi]: goal-clustered 95% intervals")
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
