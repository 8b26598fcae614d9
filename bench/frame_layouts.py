"""What a tau = 3 observation costs to read, in each layout of the frame history.

    PYTHONPATH=. python bench/frame_layouts.py [--quick] [--map neighborhood] [--envs 1024]

Per env and step, under one jitted `lax.scan` on one device, each summed as
`bench/env_step.py` sums its observations (so XLA cannot drop the work): one random frame
gathered from the whole depth table (the env bench's roofline); three frames gathered by
state index (the env's layout: `EnvState.history`); a rolled pixel history (one new frame
gathered, the last two copied); a ring buffer written in place (one gather, no order); the
ring read newest first (what the network is given). The env step cannot beat the fastest
three-frame layout, so its fraction of the one-frame roofline is bounded by this ratio.
`--quick`: a 20 x 20 m crop, 50 steps. Ends with one JSON line: value = the fastest
three-frame layout (frames/s = env steps/s), baseline = one frame, ratio = value / baseline.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.env_step import best_rate  # noqa: E402
from wayfinder_jax import load_grid  # noqa: E402


def layouts(depth, n: int, steps: int) -> dict:
    """One jitted program per layout: key -> a float32 sum over `steps` steps of `n` envs."""
    num_states = depth.shape[0]
    pixels = jnp.zeros((n, 3, *depth.shape[1:]), depth.dtype)

    def scan(body, carry):
        def run(key):
            xs = (jax.random.split(key, steps), jnp.arange(steps))
            (_, acc), _ = jax.lax.scan(body, (carry, jnp.float32(0.0)), xs)
            return acc
        return jax.jit(run)

    def new_rows(k):
        return jax.random.randint(k, (n,), 0, num_states)

    def one(c, xs):
        return (c[0], c[1] + depth[new_rows(xs[0])].sum(dtype=jnp.float32)), None

    def by_index(c, xs):
        history = jnp.concatenate([new_rows(xs[0])[:, None], c[0][:, :2]], axis=1)
        return (history, c[1] + depth[history].sum(dtype=jnp.float32)), None

    def rolled(c, xs):
        frames = jnp.concatenate([depth[new_rows(xs[0])][:, None], c[0][:, :2]], axis=1)
        return (frames, c[1] + frames.sum(dtype=jnp.float32)), None

    def ring(c, xs):
        frames = jax.lax.dynamic_update_slice(c[0], depth[new_rows(xs[0])][:, None],
                                              (0, xs[1] % 3, 0, 0))
        return (frames, c[1] + frames.sum(dtype=jnp.float32)), None

    def ring_ordered(c, xs):
        frames = ring(c, xs)[0][0]
        newest_first = frames[:, (xs[1] - jnp.arange(3)) % 3]
        return (frames, c[1] + newest_first.sum(dtype=jnp.float32)), None

    index = jnp.zeros((n, 3), jnp.int32)
    return {"one frame": scan(one, index), "three by index": scan(by_index, index),
            "rolled pixels": scan(rolled, pixels), "ring, unordered": scan(ring, pixels),
            "ring, newest first": scan(ring_ordered, pixels)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--map", default="neighborhood")
    ap.add_argument("--envs", type=int, default=1024)
    args = ap.parse_args()
    grid = load_grid(args.map, "cpu", region=(-60, -60, -41, -41) if args.quick else None)
    depth = jnp.asarray(grid.depth)
    steps = 50 if args.quick else 200
    key = jax.random.PRNGKey(0)
    rates = {name: best_rate(fn, key, args.envs * steps, 3)
             for name, fn in layouts(depth, args.envs, steps).items()}
    for name, rate in rates.items():
        print(f"{name:>20}: {rate:12,.0f} env steps/s ({rate / rates['one frame']:.0%} of one "
              f"frame)", file=sys.stderr)
    three = {k: v for k, v in rates.items() if k != "one frame"}
    best = max(three, key=three.get)
    print(json.dumps({"metric": "three_frame_observation_steps_per_s", "value": round(three[best]),
                      "layout": best, "unit": "steps/s", "envs": args.envs,
                      "baseline": round(rates["one frame"]), "baseline_layout": "one frame",
                      "ratio": round(three[best] / rates["one frame"], 3)}))


if __name__ == "__main__":
    main()
