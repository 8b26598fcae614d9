"""How cost grows with the work: four curves, each with its fitted log-log slope.

    PYTHONPATH=. python bench/scaling.py [--quick] [--out docs/perf]

- env: steps/s of `WayFinderEnv.step` with observations (uint8), random actions, against the
  number of envs (1 to 16,384), on the whole `neighborhood` cache (the demo's crop when it is
  not built), on one device; and (`env_devices`, the device axis, issue 39) the same envs
  split over every device with `shard_map` (`--devices N`, default one CPU device per core;
  with several configured the one-device figures are those of a CPU split in as many
  devices, BENCHMARKS.md);
- eval: wall seconds of a compiled `evaluate_records` (the shipped policy) against the number
  of paths (100 to 10,000: the `neighborhood` test set repeated);
- cache: seconds of a `cpu` depth-cache build against the side of a square crop of
  `neighborhood` (121 to 481 m), into a scratch cache directory;
- loop: wall seconds of a compiled `run_wayfinder` with the planner against the queries it
  asked (100 to 1,000 `neighborhood` test paths).
A slope of 1 is linear; below 1, the batch absorbs the growth. Writes one PNG per curve
(`<out>/scaling_<curve>.png`, log-log) and prints a table. `--quick`: smaller points (the
demo's crop, under 60 s, no PNGs unless --out). Ends with one JSON line: env steps/s at 1,024
envs; baseline: the same at one env, same run; ratio = value / baseline.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
from PIL import Image, ImageDraw  # noqa: E402

from bench.env_step import best_rate, make_rollouts  # noqa: E402
from wayfinder_jax import WayFinderEnv, load_grid  # noqa: E402
from wayfinder_jax.base.config import get_preset  # noqa: E402
from wayfinder_jax.base.devices import use_cpu_devices  # noqa: E402
from wayfinder_jax.experiments.demo import DEMO_REGION  # noqa: E402
from wayfinder_jax.world.grid import Region, build_grid, grid_path  # noqa: E402
from wayfinder_jax.world.maps import load_map  # noqa: E402


def slope(xs, ys) -> float:
    """The least-squares slope of log10(y) on log10(x)."""
    return float(np.polyfit(np.log10(xs), np.log10(ys), 1)[0])


def env_curve(grid, records, sizes, every_device: bool = False) -> list[tuple[int, float]]:
    """(envs, steps/s) on one device, or with the envs split over every device (then only
    the sizes the device count divides)."""
    env = WayFinderEnv()
    params = WayFinderEnv.make_params(grid, records.to_pathset(grid))
    devices = jax.device_count() if every_device else 1
    points = []
    for n in (n for n in sizes if n % devices == 0):
        steps = max(8, (1 << 17) // n)
        one, every, _ = make_rollouts(env, params, n, steps)
        points.append((n, best_rate(every if every_device else one, jax.random.key(0),
                                    n * steps, 2)))
    return points


def eval_curve(grid, records, counts) -> list[tuple[int, float]]:
    from wayfinder_jax.agent.policy import load_policy
    from wayfinder_jax.closedloop.evaluate import evaluate_records

    policy = load_policy()
    points = []
    for n in counts:
        subset = records.take(np.resize(np.arange(len(records)), n))
        params = WayFinderEnv.make_params(grid, subset.to_pathset(grid))
        evaluate_records(policy, params, grid, subset, map_name="neighborhood", split="test")
        t0 = time.perf_counter()  # compiled: the second call
        evaluate_records(policy, params, grid, subset, map_name="neighborhood", split="test")
        points.append((n, time.perf_counter() - t0))
    return points


def cache_curve(world, sides) -> list[tuple[int, float]]:
    points, before = [], os.environ.get("WAYFINDER_CACHE")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["WAYFINDER_CACHE"] = tmp  # a scratch cache: every build from nothing
        try:
            preset = get_preset("cpu")
            for side in sides:
                half = side // 2
                region = Region(-half, -half, side - half - 1, side - half - 1)
                t0 = time.perf_counter()
                build_grid(world, preset, region, grid_path(world, preset, region),
                           show_progress=False)
                points.append((side, time.perf_counter() - t0))
        finally:
            if before is None:
                del os.environ["WAYFINDER_CACHE"]
            else:
                os.environ["WAYFINDER_CACHE"] = before
    return points


def loop_curve(world, grid, records, counts) -> list[tuple[int, float]]:
    from wayfinder_jax.agent.policy import load_policy
    from wayfinder_jax.closedloop.driver import Flight, run_wayfinder
    from wayfinder_jax.highlevel.planner import PlannerClient

    policy = load_policy()
    points = []
    for n in counts:
        subset = records.take(np.arange(min(n, len(records))))
        params = WayFinderEnv.make_params(grid, subset.to_pathset(grid))
        run_wayfinder(policy, params, grid, subset, PlannerClient(),
                      flight=Flight(world=world, show_progress=False))
        t0 = time.perf_counter()  # compiled: the second call
        out = run_wayfinder(policy, params, grid, subset, PlannerClient(),
                            flight=Flight(world=world, show_progress=False))
        points.append((sum(len(r.queries) for r in out), time.perf_counter() - t0))
    return points


def plot(points, title: str, xlabel: str, ylabel: str, path: Path) -> None:
    """A log-log line chart of `points` (x, y) with its slope in the title (Pillow)."""
    w, h, m = 640, 400, 60
    xs, ys = np.log10([p[0] for p in points]), np.log10([p[1] for p in points])
    x0, x1 = xs.min() - 0.1, xs.max() + 0.1
    y0, y1 = ys.min() - 0.1, ys.max() + 0.1
    img = Image.new("RGB", (w, h), "white")
    d = ImageDraw.Draw(img)

    def px(x, y):
        return (m + (x - x0) / (x1 - x0) * (w - 2 * m),
                h - m - (y - y0) / (y1 - y0) * (h - 2 * m))

    d.rectangle([m, m, w - m, h - m], outline="black")
    for k in range(int(np.floor(x0)), int(np.ceil(x1)) + 1):
        if x0 <= k <= x1:
            u, _ = px(k, y0)
            d.line([u, h - m, u, h - m + 5], fill="black")
            d.text((u - 10, h - m + 8), f"1e{k}", fill="black")
    for k in range(int(np.floor(y0)), int(np.ceil(y1)) + 1):
        if y0 <= k <= y1:
            _, v = px(x0, k)
            d.line([m - 5, v, m, v], fill="black")
            d.text((5, v - 5), f"1e{k}", fill="black")
    pts = [px(x, y) for x, y in zip(xs, ys, strict=True)]
    d.line(pts, fill=(30, 90, 200), width=2)
    for u, v in pts:
        d.ellipse([u - 4, v - 4, u + 4, v + 4], fill=(30, 90, 200))
    d.text((m, 15), f"{title}   (slope {slope(*zip(*points, strict=True)):.2f})", fill="black")
    d.text((w // 2 - 60, h - 25), xlabel, fill="black")
    d.text((5, 35), ylabel, fill="black")
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small points (under 60 s)")
    ap.add_argument("--out", help="where the PNGs go (default docs/perf; --quick: none)")
    ap.add_argument("--devices", type=int, default=None,
                    help="CPU devices of the device axis (default: one per core)")
    args = ap.parse_args()
    use_cpu_devices(args.devices)  # before JAX's first computation
    from wayfinder_jax.paths.committed import load_paths

    world = load_map("neighborhood")
    whole = grid_path(world, get_preset("cpu"), Region.whole(world)).exists()
    if args.quick or not whole:
        from wayfinder_jax.paths.generate import make_paths

        grid = load_grid(world, "cpu", region=DEMO_REGION, show_progress=False)
        records = make_paths(world, "test", 8, levels=range(2, 17), region=Region(*DEMO_REGION),
                             show_progress=False)
    else:
        grid, records = load_grid(world, "cpu", show_progress=False), load_paths(
            "neighborhood", "test")
    quick = args.quick
    sizes = (1, 64, 1024) if quick else (1, 16, 256, 1024, 4096, 16384)
    curves = {
        "env": (env_curve(grid, records, sizes), "env steps with observations", "envs",
                "steps/s"),
        "env_devices": (env_curve(grid, records, (jax.device_count(),) + sizes[1:], True),
                        f"the same over {jax.device_count()} devices", "envs", "steps/s"),
        "eval": (eval_curve(grid, records, (100, 1000) if quick else
                            (100, 300, 1000, 3000, 10000)),
                 "low-level evaluation, compiled", "paths", "s"),
        "cache": (cache_curve(world, (41, 81) if quick else (121, 241, 361, 481)),
                  "cpu depth-cache build", "side of the map (m)", "s"),
        "loop": (loop_curve(world, grid, records, (30, 100) if quick else (100, 300, 1000)),
                 "WayFinder + planner, compiled", "queries", "s"),
    }
    out = Path(args.out) if args.out else (None if quick else Path("docs/perf"))
    print("| curve | points (x: y) | slope |\n|---|---|---|")
    for name, (points, title, xlabel, ylabel) in curves.items():
        xs, ys = zip(*points, strict=True)
        text = ", ".join(f"{x:,}: {y:,.3g}" for x, y in points)
        print(f"| {name}: {ylabel} against {xlabel} | {text} | {slope(xs, ys):.2f} |")
        if out is not None:
            plot(points, title, xlabel, ylabel, out / f"scaling_{name}.png")
    env, env_devices = dict(curves["env"][0]), dict(curves["env_devices"][0])
    print(f"at 1,024 envs: {env_devices[1024] / env[1024]:.2f}x on {jax.device_count()} "
          f"devices against one", file=sys.stderr)
    print(f"({'the demo crop' if quick or not whole else 'whole neighborhood'}; load average "
          f"{os.getloadavg()[0]:.2f})", file=sys.stderr)
    print(json.dumps({"metric": "env_steps_per_s_1024_envs", "value": round(env[1024]),
                      "unit": "steps/s", "baseline": round(env[1]),
                      "ratio": round(env[1024] / env[1], 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
