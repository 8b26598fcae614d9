"""Benchmark the ray-traced map update (batched, jit + vmap) against the released-style NumPy
reference, with the lookup roofline.

    PYTHONPATH=. python bench/raytrace.py [--quick] [--preset paper] [--batch 64]

Calls per second, in the same run and in interleaved rounds (so that load from other
processes hits every side alike): `raytrace_grid_update` (the closed loop's: only the tiles
that hold a grid pose's view), `raytrace_update` (every cell of the 481 x 481 map), one
unbatched jitted call at a time, and the NumPy reference. Roofline: what bounds the update
is the per-cell lookup of its image column's obstacle depth (a gather; a variant without it
ran 3.5x faster), so the same run times one XLA gather per computed cell from a `(W,)`
table, batch for batch, and prints the calls/s that rate allows and the fraction reached.
Ends with one JSON line: value = the grid update, baseline = the NumPy reference.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from tests.highlevel.raytrace_reference import raytrace_update_reference  # noqa: E402
from wayfinder_jax.base.config import get_preset  # noqa: E402
from wayfinder_jax.highlevel.raytrace import (  # noqa: E402
    TILE_CELLS,
    raytrace_grid_update,
    raytrace_update,
    view_tiles,
)

MAP_SHAPE = (481, 481)
ORIGIN = (-240, -240)


def scenes(rng, camera, n):
    """Per-column walls at random distances (some columns open), with random holes."""
    xn = camera.normalized_columns()[None, None, :]
    yn = camera.normalized_rows()[None, :, None]
    z = rng.uniform(2.0, 300.0, (n, 1, camera.width))
    d = np.minimum(z * np.sqrt(xn**2 + yn**2 + 1.0), 255.0)
    d[rng.random(d.shape) < 0.1] = 255.0
    return d.astype(np.float32)


def poses(rng, n):
    return np.stack([rng.integers(-240, 241, n), rng.integers(-240, 241, n),
                     rng.integers(0, 4, n) * 90], axis=1).astype(np.float32)


def lookup_roofline(camera, batch: int, cells: int):
    """One batch of the update's floor: `cells` random column lookups per call from each
    call's `(W,)` obstacle table (as a float32 gather), summed so none is dropped."""
    def run(tables, cols):
        return jax.vmap(lambda t, c: t.at[c].get(mode="promise_in_bounds").sum())(tables, cols)

    rng = np.random.default_rng(1)
    tables = jnp.asarray(rng.uniform(0, 255, (batch, camera.width)), jnp.float32)
    cols = jnp.asarray(rng.integers(0, camera.width, (batch, cells)), jnp.int32)
    return jax.jit(run), tables, cols


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="short run (< 60 s)")
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--seconds", type=float, default=None, help="time per side")
    args = ap.parse_args(argv)
    seconds = args.seconds or (3.0 if args.quick else 15.0)
    camera = get_preset(args.preset).camera
    rng = np.random.default_rng(0)
    b = args.batch
    depth = jnp.asarray(scenes(rng, camera, b))
    pose = jnp.asarray(poses(rng, b))
    tiles = view_tiles(camera)
    cells = 2 * len(tiles) * TILE_CELLS ** 2 if tiles else MAP_SHAPE[0] * MAP_SHAPE[1]

    def batched(update):
        return jax.jit(jax.vmap(update, in_axes=(0, 0, 0, None, None)), static_argnums=(3, 4),
                       donate_argnums=0)

    grid_step, whole_step = batched(raytrace_grid_update), batched(raytrace_update)
    single = jax.jit(raytrace_grid_update, static_argnums=(3, 4))
    roof, tables, cols = lookup_roofline(camera, b, cells)
    maps = {name: step(jnp.full((b, *MAP_SHAPE), -1, jnp.int8), depth, pose, camera, ORIGIN)
            for name, step in (("grid", grid_step), ("whole", whole_step))}
    one = single(maps["grid"][0], depth[0], pose[0], camera, ORIGIN)
    roof(tables, cols).block_until_ready()
    gm = np.full(MAP_SHAPE, -1, np.int8)
    depth_np, pose_np = np.asarray(depth), np.asarray(pose)

    calls = dict.fromkeys(("grid", "whole", "one", "roofline", "numpy"), 0)
    spent = dict.fromkeys(calls, 0.0)
    rounds = 6
    share = {"grid": 1.0, "whole": 1.0, "one": 1 / 3, "roofline": 1 / 3, "numpy": 1.0}
    for _ in range(rounds):
        for side in calls:
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < seconds * share[side] / rounds:
                if side in ("grid", "whole"):  # the output feeds the next call
                    step = grid_step if side == "grid" else whole_step
                    maps[side] = step(maps[side], depth, pose, camera, ORIGIN)
                    calls[side] += b
                elif side == "one":
                    k = calls[side] % b
                    one = single(one, depth[k], pose[k], camera, ORIGIN)
                    calls[side] += 1
                elif side == "roofline":
                    roof(tables, cols).block_until_ready()
                    calls[side] += b
                else:
                    k = calls[side] % b
                    gm = raytrace_update_reference(gm, depth_np[k], tuple(pose_np[k]), camera,
                                                   ORIGIN)
                    calls[side] += 1
            jax.block_until_ready((maps, one))
            spent[side] += time.perf_counter() - t0
    rate = {side: calls[side] / spent[side] for side in calls}
    fraction = rate["grid"] / rate["roofline"]

    print(f"preset {args.preset} ({camera.height}x{camera.width}), map 481x481, batch {b}, "
          f"{jax.device_count()} {jax.default_backend()} device(s), {os.cpu_count()} cpu(s)")
    print(f"raytrace_grid_update: {rate['grid']:10.1f} calls/s ({cells:,} cells per call; "
          f"{fraction:.0%} of the lookup roofline: {rate['roofline']:,.0f} calls/s, i.e. "
          f"{rate['roofline'] * cells / 1e6:,.0f} M column lookups/s)")
    print(f"raytrace_update:      {rate['whole']:10.1f} calls/s (every cell of the map)")
    print(f"unbatched grid call:  {rate['one']:10.1f} calls/s (one jitted call at a time)")
    print(f"numpy reference:      {rate['numpy']:10.1f} calls/s")
    print(f"ratio: {rate['grid'] / rate['numpy']:.2f}x the reference, "
          f"{rate['grid'] / rate['whole']:.2f}x the whole-map update")
    print(json.dumps({"metric": f"raytrace_grid_update_calls_per_s_{args.preset}_b{b}",
                      "value": round(rate["grid"], 1), "unit": "calls/s",
                      "baseline": round(rate["numpy"], 1),
                      "ratio": round(rate["grid"] / rate["numpy"], 2),
                      "whole_map_calls_per_s": round(rate["whole"], 1),
                      "roofline_calls_per_s": round(rate["roofline"], 1),
                      "roofline_fraction": round(fraction, 3)}))


if __name__ == "__main__":
    main()
