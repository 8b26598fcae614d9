"""Benchmark `raytrace_update` (batched, jit + vmap) against the released-style NumPy reference.

    PYTHONPATH=. python bench/raytrace.py --quick

Prints calls per second for both, in the same run, and ends with one JSON line.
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
from wayfinder_jax.config import get_preset  # noqa: E402
from wayfinder_jax.highlevel.raytrace import raytrace_update  # noqa: E402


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
    maps = jnp.full((b, 481, 481), -1, jnp.int8)
    origin = (-240, -240)
    step = jax.jit(jax.vmap(raytrace_update, in_axes=(0, 0, 0, None, None)),
                   static_argnums=(3, 4), donate_argnums=0)
    maps = step(maps, depth, pose, camera, origin).block_until_ready()  # compile + warm
    single = jax.jit(raytrace_update, static_argnums=(3, 4))
    one = single(maps[0], depth[0], pose[0], camera, origin).block_until_ready()
    gm = np.full((481, 481), -1, np.int8)
    depth_np, pose_np = np.asarray(depth), np.asarray(pose)

    # interleave short rounds of each side so that load from other processes hits both alike
    jax_calls = ref_calls = one_calls = 0
    jax_s = ref_s = one_s = 0.0
    rounds = 6
    for _ in range(rounds):
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds / rounds:
            maps = step(maps, depth, pose, camera, origin)  # the output feeds the next call
            jax_calls += b
        maps.block_until_ready()
        jax_s += time.perf_counter() - t0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds / rounds / 3:
            k = one_calls % b
            one = single(one, depth[k], pose[k], camera, origin)
            one_calls += 1
        one.block_until_ready()
        one_s += time.perf_counter() - t0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds / rounds:
            k = ref_calls % b
            gm = raytrace_update_reference(gm, depth_np[k], tuple(pose_np[k]), camera, origin)
            ref_calls += 1
        ref_s += time.perf_counter() - t0
    jax_rate, ref_rate, one_rate = jax_calls / jax_s, ref_calls / ref_s, one_calls / one_s
    known = int((maps >= 0).sum())

    print(f"preset {args.preset} ({camera.height}x{camera.width}), map 481x481, batch {b}, "
          f"{jax.device_count()} {jax.default_backend()} device(s), {os.cpu_count()} cpu(s)")
    print(f"jax   raytrace_update: {jax_rate:10.1f} calls/s (known cells {known})")
    print(f"jax   unbatched call:  {one_rate:10.1f} calls/s (one jitted call at a time)")
    print(f"numpy reference:       {ref_rate:10.1f} calls/s (known cells {int((gm >= 0).sum())})")
    print(f"ratio: {jax_rate / ref_rate:.2f}x")
    print(json.dumps({"metric": f"raytrace_update_calls_per_s_{args.preset}_b{b}",
                      "value": round(jax_rate, 1), "unit": "calls/s",
                      "baseline": round(ref_rate, 1), "ratio": round(jax_rate / ref_rate, 2)}))


if __name__ == "__main__":
    main()
