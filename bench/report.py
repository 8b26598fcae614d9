"""Build time, size on disk and first paint of `wayfinder report` (experiments/report.py).

    python bench/report.py RUN [--out DIR] [--screenshot FILE]   # an existing run directory
    python bench/report.py --quick                               # a synthetic run, see below

Measured: `write_report`'s build time (median of --builds), the report's size on disk and
that of RUN/state_maps (linked from the report, not copied), and in headless Chromium
(bench/cdp.py) over --loads page loads: the first contentful paint, the time until the
episode list is rendered (`performance.mark("wf-list-rendered")`, from navigation start)
and the time to open the run's last episode (its chunk file inserted then). The report goes
to a temporary folder (RUN is left as it is) unless --out names one.

Without RUN, a synthetic run is written first: --episodes (4,440) over the four reference
maps with --queries (20,000) spread over them; random-walk trajectories, prompts from
`build_prompt` on those walks, made-up answers, and one tiny PNG written under each
query's image name. It is synthetic: only its sizes are realistic, not its flights.

value: the list-rendered time (ms, median); baseline: the first contentful paint of a
one-paragraph static page in the same browser, same run (the browser's own floor); ratio =
value / baseline. The target (1 s to the list) is printed beside it. `--quick`: one build
and one page load.
Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench.cdp import INSTALL_HINT, Browser, find_chromium  # noqa: E402

MAPS = ("neighborhood", "blocks", "coastline", "city")
TARGET_MS = 1000.0
TINY_PNG = bytes.fromhex("89504e470d0a1a0a0000000d4948445200000001000000010806000000"
                         "1f15c4890000000d49444154789c6360606060000000050001a5f645400000"
                         "000049454e44ae426082")  # 1 x 1, transparent


def _walk(rng, start, steps, bounds):
    """`steps + 1` poses from `start`: random turns and 1-8 m moves inside `bounds`."""
    x0, y0, x1, y1 = bounds
    x, y, heading = start
    poses = [[x, y, heading]]
    for _ in range(steps):
        if rng.random() < 0.3:
            heading = int((heading + rng.choice((90, 270))) % 360)
        else:
            dx, dy = {0: (1, 0), 90: (0, 1), 180: (-1, 0), 270: (0, -1)}[heading]
            move = int(rng.integers(1, 9))
            x, y = min(max(x + dx * move, x0), x1), min(max(y + dy * move, y0), y1)
        poses.append([int(x), int(y), int(heading)])
    return poses


def synthetic_run(directory: Path, episodes: int, queries: int, seed: int = 0) -> Path:
    """A run directory of `episodes` made-up episodes and `queries` queries (module doc)."""
    import numpy as np

    from wayfinder_jax.closedloop.eval_dir import write_summary
    from wayfinder_jax.closedloop.metrics import (
        RunSummary,
        SummaryRow,
        accounting,
        summarize_run,
    )
    from wayfinder_jax.closedloop.records import DECISIONS, EpisodeRecord, QueryRecord
    from wayfinder_jax.highlevel.prompt import build_prompt
    from wayfinder_jax.world.maps import load_map

    rng = np.random.default_rng(seed)
    asked = rng.multinomial(queries, np.full(episodes, 1 / episodes))  # queries per episode
    (directory / "state_maps").mkdir(parents=True)
    records = []
    for m, name in enumerate(MAPS):
        world = load_map(name)
        bounds, sha = world.bounds, world.sha256()
        for i in range(m * episodes // len(MAPS), (m + 1) * episodes // len(MAPS)):
            optimal = int(rng.integers(2, 17))
            start = [int(rng.integers(bounds[0], bounds[2])),
                     int(rng.integers(bounds[1], bounds[3])), int(rng.choice((0, 90, 180, 270)))]
            trajectory = _walk(rng, start, int(rng.integers(optimal, 8 * optimal + 1)), bounds)
            goal = [min(start[0] + optimal, bounds[2]), start[1]]
            steps = sorted(int(s) for s in rng.integers(0, len(trajectory), asked[i]))
            qs = []
            for k, step in enumerate(steps):
                pose = trajectory[step]
                image = hashlib.sha256(f"{name}/{i}/{k}".encode()).hexdigest()
                (directory / "state_maps" / f"{image}.png").write_bytes(TINY_PNG)
                wx, wy = pose[0] + int(rng.integers(-20, 21)), pose[1] + int(rng.integers(-20, 21))
                decision = str(rng.choice(DECISIONS, p=(0.8, 0.08, 0.1, 0.02)))
                qs.append(QueryRecord(
                    step=step, pose=[float(v) for v in pose],
                    prompt=build_prompt(robot=pose, target=goal, start=start[:2],
                                        trajectory=trajectory[:step + 1]),
                    image_sha256=image, model="gemma3:27b", latency_s=float(rng.gamma(4, 2.5)),
                    answer=f"[STRATEGY]: go around the obstacle on the "
                           f"{rng.choice(('left', 'right'))} side, then head for the target. "
                           f"[WAYPOINT]: ({wx}, {wy})",
                    prompt_tokens=int(rng.integers(900, 1400)),
                    completion_tokens=int(rng.integers(20, 80)),
                    overhead_s=0.02, reask=decision != "accepted" and k > 0, decision=decision,
                    waypoint=None if decision in ("parse_error", "client_error") else [wx, wy],
                    reason=None if decision == "accepted" else "occupied",
                    server=f"http://gpu-{k % 2}:11434", retries=int(rng.random() < 0.05),
                    server_errors=([["http://gpu-1:11434", "LLMHTTPError: HTTP 503"]]
                                   if rng.random() < 0.02 else [])))
            success = bool(rng.random() < 0.8)
            records.append(EpisodeRecord(
                map=name, index=i, path=f"{start[0]},{start[1]},{start[2]}->{goal[0]},{goal[1]}",
                start=start, goal=goal, optimal=optimal, success=success,
                steps=len(trajectory) - 1, final_distance=0.0 if success else 7.0,
                trajectory=trajectory, events=[[q.step, "trigger"] for q in qs], queries=qs,
                waypoints=[q.waypoint for q in qs if q.decision == "accepted"],
                low_level_success=bool(rng.random() < 0.65), low_level_steps=len(trajectory) - 1,
                backend="ollama", model="gemma3:27b", observed="partial", ablation="I",
                multiplier=8.0, image_size=896, region=list(bounds), map_sha256=sha, split="test"))
    (directory / "config.json").write_text(json.dumps({"synthetic": True, "split": "test"}))
    with open(directory / "episodes.jsonl", "w") as f:
        f.writelines(json.dumps(r.to_json()) + "\n" for r in records)
    per_map = {name: summarize_run([r for r in records if r.map == name]) for name in MAPS}
    rows = tuple(SummaryRow("gemma3:27b", name, "partial", "I", s) for name, s in per_map.items())
    write_summary(directory, RunSummary("gemma3:27b (synthetic)", "dqn", per_map, rows, 0.0,
                                        {"synthetic": True}, accounting(records)))
    return directory


def page_timings(page, url: str, last_episode: str) -> dict:
    """One fresh load of the report: first contentful paint, list rendered, and the time
    from asking for the run's last episode to its being drawn (ms)."""
    page.navigate("about:blank")
    page.navigate(url)
    page.wait_for("performance.getEntriesByName('wf-list-rendered').length", 30, "the list")
    paint = page.wait_for("performance.getEntriesByType('paint').find(e => e.name === "
                          "'first-contentful-paint')?.startTime", 10, "a first paint")
    listed = page.evaluate("performance.getEntriesByName('wf-list-rendered')[0].startTime")
    page.evaluate(f"window.asked = performance.now(); location.hash = {json.dumps(last_episode)}")
    page.wait_for("document.querySelector('#episode').dataset.state === 'ready'", 30, "the episode")
    opened = page.evaluate("performance.getEntriesByName('wf-episode-rendered').at(-1).startTime"
                           " - window.asked")
    return {"first_paint_ms": paint, "list_ms": listed, "episode_ms": opened}


def blank_paint_ms(page, scratch: Path) -> float:
    """First contentful paint of a one-paragraph static page: the browser's own floor."""
    blank = scratch / "blank.html"
    blank.write_text("<!doctype html><title>blank</title><p>blank</p>")
    page.navigate("about:blank")
    page.navigate(blank.as_uri())
    return page.wait_for("performance.getEntriesByType('paint').find(e => e.name === "
                         "'first-contentful-paint')?.startTime", 10, "a first paint")


def screenshot(page, path: Path, episode: str) -> None:
    """The episodes section (1280 CSS pixels wide, at most 1400 tall) with `episode` (a
    hash) opened."""
    page.call("Emulation.setDeviceMetricsOverride", width=1280, height=1200,
              deviceScaleFactor=1, mobile=False)
    page.evaluate(f"location.hash = {json.dumps(episode)}")
    page.wait_for("document.querySelector('#episode').dataset.state === 'ready'")
    page.evaluate("Promise.all([...document.images].map(i => i.decode().catch(() => 0)))")
    top, height = page.evaluate("(() => { const r = document.querySelector('#maps')"
                                ".getBoundingClientRect(); "
                                "return [r.top + scrollY, r.height]; })()")
    page.screenshot(path, clip={"x": 0, "y": max(0, top - 24), "width": 1280,
                                "height": min(height + 24, 1400)})


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", nargs="?", help="a run directory (default: a synthetic run)")
    ap.add_argument("--quick", action="store_true", help="one build and one page load")
    ap.add_argument("--out", help="the report's folder (default: a temporary one)")
    ap.add_argument("--episodes", type=int, default=4440)
    ap.add_argument("--queries", type=int, default=20000)
    ap.add_argument("--builds", type=int, default=3)
    ap.add_argument("--loads", type=int, default=3)
    ap.add_argument("--screenshot", help="also save a screenshot of an opened episode here")
    args = ap.parse_args()
    chromium = find_chromium()
    if chromium is None:
        sys.exit(f"bench/report.py needs headless Chromium: {INSTALL_HINT}")
    from wayfinder_jax.experiments.report import report_size, write_report

    scratch = Path(tempfile.mkdtemp(prefix="wayfinder-bench-report-"))
    try:
        if args.run:
            run, what = Path(args.run), args.run
        else:
            t0 = time.perf_counter()
            run = synthetic_run(scratch / "run", args.episodes, args.queries)
            what = (f"synthetic run of {args.episodes:,} episodes and {args.queries:,} queries "
                    f"(written in {time.perf_counter() - t0:.1f} s)")
        out = Path(args.out) if args.out else scratch / "report"
        builds = []
        for _ in range(1 if args.quick else args.builds):
            t0 = time.perf_counter()
            index = write_report(run, out)
            builds.append(time.perf_counter() - t0)
        maps = json.loads((out / "data" / "index.js").read_text()[len("WF.index("):-3])["maps"]
        last = f"map={maps[-1]['slug']}&episode={maps[-1]['episodes'] - 1}"
        with Browser(chromium, timeout_s=60) as browser:
            page = browser.new_page()
            loads = [page_timings(page, index.as_uri(), last)
                     for _ in range(1 if args.quick else args.loads)]
            floor = statistics.median(blank_paint_ms(page, scratch)
                                      for _ in range(1 if args.quick else args.loads))
            if args.screenshot:
                asked = next((f"map={m['slug']}&episode={i}" for m in maps
                              for i, n in enumerate(m["list"]["queries"]) if n), last)
                screenshot(page, Path(args.screenshot), asked)
            errors = page.errors()
        median = {key: statistics.median(t[key] for t in loads) for key in loads[0]}
        state_maps = run / "state_maps"
        print(f"{what}: report built in {statistics.median(builds):.2f} s (median of "
              f"{len(builds)}), {report_size(out) / 1e6:.1f} MB on disk (data/index.js "
              f"{(out / 'data' / 'index.js').stat().st_size / 1e6:.2f} MB), state_maps/ "
              f"{report_size(state_maps) / 1e6 if state_maps.is_dir() else 0:.1f} MB (linked, "
              f"not copied); in Chromium (median of {len(loads)}): first contentful paint "
              f"{median['first_paint_ms']:.0f} ms, list rendered {median['list_ms']:.0f} ms, "
              f"last episode opened in {median['episode_ms']:.0f} ms (a blank page's "
              f"first paint {floor:.0f} ms; target {TARGET_MS:.0f} ms); load average "
              f"{os.getloadavg()[0]:.2f}", file=sys.stderr)
        if errors:
            print(f"console errors: {errors}", file=sys.stderr)
        print(json.dumps({"metric": "report_list_rendered_ms", "value": round(median["list_ms"], 1),
                          "unit": "ms", "baseline": round(floor, 1),
                          "ratio": round(median["list_ms"] / floor, 3)}))
        return 1 if errors else 0
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
