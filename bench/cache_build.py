"""Depth-cache build throughput at the `cpu` preset (images per second).

    python bench/cache_build.py [--quick] [--map neighborhood] [--region X0 Y0 X1 Y1]

value: images/s of `build_grid` (render + write to a memory-mapped .npy, compile included,
one JAX CPU device per core as the `wayfinder` command sets up)
over a region of the map (--quick: an 80 x 80 crop; default: the whole map); baseline: the
plain NumPy per-pixel renderer of tests/world/render_reference.py on a few of the same states,
same run. ratio = value / baseline. Target >= 5,000 images/s on 2 cores.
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

from render_reference import render_reference  # noqa: E402

from wayfinder_jax import PRESETS, load_map  # noqa: E402
from wayfinder_jax.devices import use_all_cpu_cores  # noqa: E402
from wayfinder_jax.world.grid import Region, build_grid, region_tables  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--map", default="neighborhood")
    ap.add_argument("--region", nargs=4, type=int)
    args = ap.parse_args()
    cores = use_all_cpu_cores()  # as the `wayfinder` command does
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
    print(f"{args.map} region {region}, {cores} CPU devices: {images} images in {elapsed:.1f} s"
          f" = {rate:,.0f} "
          f"images/s; NumPy per-pixel reference {baseline:.2f} images/s", file=sys.stderr)
    print(json.dumps({"metric": "cache_build_images_per_s", "value": round(rate, 1),
                      "unit": "images/s", "baseline": round(baseline, 3),
                      "ratio": round(rate / baseline, 1)}))


if __name__ == "__main__":
    main()
