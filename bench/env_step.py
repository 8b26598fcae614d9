"""Environment steps per second at the `cpu` preset, batched under jit/vmap.

    python bench/env_step.py [--quick] [--map neighborhood] [--envs 1024 4096]

Four figures, each over the same grid cache: (1) state-only stepping (transition, reward,
termination; no observation), (2) full `WayFinderEnv.step` including the tau = 3 observation
gathered from the cache and auto-reset, with uint8 depth (the default) and (3) with float32
depth (/ 255 in the env, the old path), (4) a plain NumPy loop stepping one env at a time
with the float observation assembly. Outputs are summed into the scan carry so XLA cannot
drop work. JSON lines: state-only vs NumPy, float32 observations vs NumPy (best env count),
and last the uint8 rate as value with the float32 rate as baseline, both at the first
`--envs` count, and the fraction of the roofline it reaches: the rate at which the same
program shape gathers one random frame per env and step from the whole depth table (what a
step must at least read; measured in the same run, `gather_roofline`).
Last, the uint8 rate with the envs split over every device (`--devices`, default one CPU
device per core; `shard_map` over the `DATA` axis, the cache replicated) against one device,
same envs, same run.
Targets: >= 10,000,000 state-only steps/s and >= 500,000 with observations on 2 cores;
on 2 devices >= 1.8x one device and >= 1,000,000 steps/s (issue 39).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from jax.sharding import PartitionSpec  # noqa: E402

from wayfinder_jax import WayFinderEnv, load_grid, make_paths  # noqa: E402
from wayfinder_jax.base.devices import DATA, data_mesh, replicate, use_cpu_devices  # noqa: E402


def make_rollouts(env, params, n_envs: int, steps: int):
    def full(env_keys, params):
        """`steps` steps of the envs `env_keys` `(E, 2)`: each env's actions and resets
        come from its own key, so the envs step alike however they are split over devices."""
        _, states = jax.vmap(env.reset, in_axes=(0, None))(env_keys, params)

        def body(carry, t):
            states, acc = carry
            ks = jax.vmap(lambda k: jax.random.split(jax.random.fold_in(k, t)))(env_keys)
            actions = jax.vmap(lambda k: jax.random.randint(k, (), 0, 20))(ks[:, 0])
            obs, states, reward, term, trunc, _ = jax.vmap(
                env.step, in_axes=(0, 0, 0, None))(ks[:, 1], states, actions, params)
            acc = acc + obs.depth.sum(dtype=jnp.float32) + obs.vector.sum() + reward.sum()
            return (states, acc), None

        acc0 = jnp.zeros((), jnp.float32)
        (_, acc), _ = jax.lax.scan(body, (states, acc0), jnp.arange(steps))
        return acc

    def state_only(key):
        keys = jax.random.split(key, n_envs)
        _, states = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
        s0, target = states.state, states.target

        def body(carry, k):
            s, acc = carry
            actions = jax.random.randint(k, (n_envs,), 0, 20)
            s = params.next_state[s, actions]
            dist = jnp.linalg.norm(params.state_xy[s] - target, axis=-1)
            reward = -1.0 - dist + jnp.where(dist <= 4.0, 40.0, 0.0)
            return (s, acc + reward.sum()), None

        (_, acc), _ = jax.lax.scan(body, (s0, 0.0), jax.random.split(key, steps))
        return acc

    on_devices = jax.shard_map(lambda k, p: jax.lax.psum(full(k, p), DATA), mesh=data_mesh(),
                               in_specs=(PartitionSpec(DATA), PartitionSpec()),
                               out_specs=PartitionSpec(),
                               check_vma=False)  # reset's fresh fields are not per-device
    one, every = jax.jit(full), jax.jit(on_devices)
    params_everywhere = replicate(params)  # one copy of the cache per device
    return (lambda key: one(jax.random.split(key, n_envs), params),
            lambda key: every(jax.random.split(key, n_envs), params_everywhere),
            jax.jit(state_only))


def gather_roofline(depth, n_envs: int, steps: int):
    """The step's memory floor as a program: per step, `n_envs` random frames gathered from
    the whole depth table and summed (one new frame per env is what a step must read)."""
    num_states = depth.shape[0]

    def run(key):
        def body(acc, k):
            rows = jax.random.randint(k, (n_envs,), 0, num_states)
            return acc + depth[rows].sum(dtype=jnp.float32), None

        acc, _ = jax.lax.scan(body, jnp.float32(0.0), jax.random.split(key, steps))
        return acc

    return jax.jit(run)


def numpy_loop(grid, paths, steps: int) -> float:
    """One env at a time: transition, reward, tau = 3 observation, plain NumPy."""
    rng = np.random.default_rng(0)
    depth, nxt, xy = grid.depth, grid.next_state, grid.state_xy()
    bound = grid.bound_distance
    i = rng.integers(len(paths.start))
    s = int(paths.start[i])
    goal = np.asarray(paths.goal[i])
    history = [s, -1, -1]
    acc = 0.0
    start = time.perf_counter()
    for _ in range(steps):
        s = int(nxt[s, rng.integers(20)])
        history = [s] + history[:2]
        frames = np.zeros((3,) + depth.shape[1:], np.float32)
        vec = np.zeros((3, 4), np.float32)
        for j, h in enumerate(history):
            if h >= 0:
                frames[j] = depth[h] / 255.0
                d = goal - xy[h]
                vec[j] = [0.1 + 0.9 * min(np.hypot(*d) / 255, 1),
                          0.1 + 0.9 * (np.arctan2(d[1], d[0]) + np.pi) / (2 * np.pi),
                          0.1 + 0.9 * min(bound[h] / 255, 1), 0.1 + 0.9 * (h % 4) / 3]
        dist = np.hypot(*(xy[s] - goal))
        acc += frames.sum() + vec.sum() - 1 - dist
    return steps / (time.perf_counter() - start)


def best_rate(fn, key, work: int, repeats: int) -> float:
    return rate_and_cores(fn, key, work, repeats)[0]


def rate_and_cores(fn, key, work: int, repeats: int) -> tuple[float, float]:
    """The best of `repeats` rates (work / wall second) after a compiling call, and the cores
    the process kept busy in that run (CPU seconds / wall second: XLA's CPU runtime spreads
    one device's program over threads, so one device may already use every core)."""
    fn(key).block_until_ready()
    best, cores = 0.0, 0.0
    for r in range(repeats):
        start, cpu = time.perf_counter(), time.process_time()
        fn(jax.random.fold_in(key, r)).block_until_ready()
        wall = time.perf_counter() - start
        if work / wall > best:
            best, cores = work / wall, (time.process_time() - cpu) / wall
    return best, cores


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--map", default="neighborhood")
    ap.add_argument("--region", nargs=4, type=int)
    ap.add_argument("--envs", nargs="+", type=int, default=[1024, 4096])
    ap.add_argument("--devices", type=int, default=None,
                    help="CPU devices of the sharded run (default: one per core)")
    args = ap.parse_args()
    use_cpu_devices(args.devices)
    devices = jax.device_count()
    region = args.region or ((-60, -60, 19, 19) if args.quick else None)
    grid = load_grid(args.map, "cpu", region=region)
    records = make_paths(grid.map_name if region is None else args.map, "all", 20,
                         levels=range(2, 9), region=grid.region, show_progress=False)
    paths = records.to_pathset(grid)
    params = WayFinderEnv.make_params(grid, paths)
    envs = {dtype: WayFinderEnv(params, depth_dtype=dtype) for dtype in ("uint8", "float32")}
    steps = 50 if args.quick else 200
    repeats = 2 if args.quick else 3
    key = jax.random.PRNGKey(0)
    results = {}
    for n in args.envs:
        rates = {}
        for dtype, env in envs.items():
            full, sharded, state_only = make_rollouts(env, params, n, steps)
            rates[dtype], cores = rate_and_cores(full, key, n * steps, repeats)
            if dtype == "uint8":
                rates["cores"] = cores
                rates["devices"], rates["devices_cores"] = rate_and_cores(sharded, key,
                                                                          n * steps, repeats)
                same = np.isclose(float(full(key)), float(sharded(key)), rtol=1e-5)
                assert same, "the sharded rollout stepped other envs than the one-device one"
        rates["state"] = best_rate(state_only, key, n * steps, 3)
        rates["roofline"] = best_rate(gather_roofline(params.depth, n, steps), key, n * steps,
                                      repeats)
        results[n] = rates
        print(f"{n} envs: {rates['uint8']:,.0f} steps/s with uint8 observations "
              f"({rates['uint8'] / rates['roofline']:.0%} of the roofline: "
              f"{rates['roofline']:,.0f} random {params.depth[0].nbytes:,}-byte frames "
              f"gathered per second), {rates['float32']:,.0f} with float32 observations, "
              f"{rates['state']:,.0f} state-only; uint8 on {devices} devices: "
              f"{rates['devices']:,.0f} ({rates['devices'] / rates['uint8']:.2f}x one device; "
              f"cores busy: {rates['cores']:.2f} on one device, {rates['devices_cores']:.2f} "
              f"on {devices})",
              file=sys.stderr)
    baseline = numpy_loop(grid, paths, 2000 if args.quick else 10000)
    print(f"NumPy one-env loop (float32 observations): {baseline:,.0f} steps/s",
          file=sys.stderr)
    best = {k: max(r[k] for r in results.values()) for k in ("uint8", "float32", "state")}
    print(json.dumps({"metric": "env_steps_per_s_state_only", "value": round(best["state"]),
                      "unit": "steps/s", "baseline": round(baseline),
                      "ratio": round(best["state"] / baseline, 1)}))
    print(json.dumps({"metric": "env_steps_per_s_with_obs_float32",
                      "value": round(best["float32"]), "unit": "steps/s",
                      "baseline": round(baseline),
                      "ratio": round(best["float32"] / baseline, 1)}))
    at = results[args.envs[0]]  # both dtypes at the same env count (the target's: 1,024)
    print(json.dumps({"metric": "env_steps_per_s_with_obs", "value": round(at["uint8"]),
                      "value_dtype": "uint8", "envs": args.envs[0], "unit": "steps/s",
                      "baseline": round(at["float32"]), "baseline_dtype": "float32",
                      "ratio": round(at["uint8"] / at["float32"], 2),
                      "roofline": round(at["roofline"]),
                      "roofline_fraction": round(at["uint8"] / at["roofline"], 3)}))
    print(json.dumps({"metric": "env_steps_per_s_with_obs_devices", "value": round(at["devices"]),
                      "devices": devices, "envs": args.envs[0], "unit": "steps/s",
                      "baseline": round(at["uint8"]), "baseline_devices": 1,
                      "ratio": round(at["devices"] / at["uint8"], 2),
                      "cores_busy": round(at["devices_cores"], 2),
                      "baseline_cores_busy": round(at["cores"], 2)}))


if __name__ == "__main__":
    main()
