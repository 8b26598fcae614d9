"""Depth-cache build throughput at the `cpu` preset (images per second).

    python bench/cache_build.py [--quick] [--map neighborhood] [--region X0 Y0 X1 Y1]

value: images/s of `build_grid` (render + write to a memory-mapped .npy, compile included,
one JAX CPU device per core as the `wayfinder` command sets up)
over a region of the map (--quick: an 80 x 80 crop; default: the whole map); baseline: the
plain NumPy per-pixel renderer of tests/world/render_reference.py on a few of the same states,
same run. ratio = value / baseline. Target >= 5,000 images/s on 2 cores (issue 28: 10,000).
Roofline: the ray march bounds the build (every pixel's ray tested cell by cell, compare-
bound), so the same run times the banded march alone (`render.first_meeting_step` on
precomputed ray indices, a render batch per device) and prints the fraction of its rate
that the whole build (indices, march, depths, writing the cache) reaches.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests" / "world")]

import jax  # noqa: E402
from render_reference import render_reference  # noqa: E402

from wayfinder_jax import PRESETS, load_map  # noqa: E402
from wayfinder_jax.base.devices import shard_leading, use_cpu_devices  # noqa: E402
from wayfinder_jax.world.grid import RENDER_BATCH, Region, build_grid, region_tables  # noqa: E402
from wayfinder_jax.world.render import first_meeting_step, make_scene, ray_cells  # noqa: E402


def march_rate(world, camera, cells, seconds: float) -> float:
    """Images/s of the banded ray march alone (indices precomputed), on random states."""
    scene = make_scene(world, camera)
    rng = np.random.default_rng(1)
    batch = RENDER_BATCH * len(jax.local_devices())
    pick = cells[rng.choice(len(cells), batch)]
    idx = ray_cells(scene, *shard_leading(pick[:, 0], pick[:, 1], rng.integers(0, 4, batch)))
    first_meeting_step(scene, idx).block_until_ready()
    best = 0.0
    for _ in range(4):  # best of four: the floor is what the machine can do when free
        t0, n = time.perf_counter(), 0
        while time.perf_counter() - t0 < seconds / 4:
            first_meeting_step(scene, idx).block_until_ready()
            n += batch
        best = max(best, n / (time.perf_counter() - t0))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--map", default="neighborhood")
    ap.add_argument("--region", nargs=4, type=int)
    args = ap.parse_args()
    cores = use_cpu_devices()  # as the `wayfinder` command does
    world = load_map(args.map)
    preset = PRESETS["cpu"]
    region = Region(*args.region) if args.region else (
        Region(-60, -60, 19, 19) if args.quick else Region.whole(world))
    _, _, cells, nxt = region_tables(world, region)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        build_grid(world, preset, region, Path(tmp) / "grid", show_progress=True)
        elapsed = time.perf_counter() - start
    images = nxt.shape[0]
    rate = images / elapsed

    rng = np.random.default_rng(0)
    picks = rng.choice(images, 2 if args.quick else 4, replace=False)
    start = time.perf_counter()
    for s in picks:
        ix, iy = cells[s // 4]
        render_reference(world.lo, world.hi, ix, iy, s % 4, preset.camera)
    baseline = len(picks) / (time.perf_counter() - start)
    roofline = march_rate(world, preset.camera, cells, 4.0 if args.quick else 16.0)
    print(f"{args.map} region {region}, {cores} CPU devices: {images} images in {elapsed:.1f} s"
          f" = {rate:,.0f} images/s ({rate / roofline:.0%} of the march alone: "
          f"{roofline:,.0f} images/s); NumPy per-pixel reference {baseline:.2f} images/s",
          file=sys.stderr)
    print(json.dumps({"metric": "cache_build_images_per_s", "value": round(rate, 1),
                      "unit": "images/s", "baseline": round(baseline, 3),
                      "ratio": round(rate / baseline, 1),
                      "roofline_images_per_s": round(roofline, 1),
                      "roofline_fraction": round(rate / roofline, 3)}))


if __name__ == "__main__":
    main()
