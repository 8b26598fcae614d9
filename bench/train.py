"""Throughput of the fused training loop (env steps/s and updates/s).

    PYTHONPATH=. python bench/train.py [--quick] [--map mini] [--profile cpu-hour|released]
                                       [--region X0 Y0 X1 Y1] [--set FIELD=VALUE ...]
                                       [--vmap-seeds N | --devices N]

value: env steps per second of `TrainingRun.chunk` (a `lax.scan` of `chunk_iterations`
iterations, each = `train_freq` vectorized env steps + `gradient_steps` updates), timed
after one compiling call; baseline: the same iteration dispatched from a Python loop one
iteration per call (`chunk_iterations=1`, the unfused shape of a CleanRL-style loop), same
run. ratio = value / baseline.

With `--vmap-seeds N`: value = env steps/s of all N seeds together through
`jax.vmap(make_train(config).chunk)`; baseline = the runner's way, the N seeds in turn
through the one compiled single-seed chunk (bit-identical to separate runs); it also
reports the largest parameter difference between the two.

With `--devices N`: value = env steps/s of one seed split over N CPU devices
(`data_devices=N`: each device its share of the envs, the buffer and the batch, the
gradients averaged); baseline = the same config on one device, same run. Ends with one
JSON line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from wayfinder_jax.agent.train_config import CPU_HOUR, TrainConfig  # noqa: E402
from wayfinder_jax.experiments.runner import TrainingRun  # noqa: E402
from wayfinder_jax.experiments.training import parse_overrides  # noqa: E402


def compiled_state(run: TrainingRun, seed: int = 0):
    """(the state after one compiling chunk of `seed`, that chunk's seconds)."""
    t0 = time.perf_counter()
    state, _ = run.chunk(run.init(seed))
    jax.block_until_ready(state)
    return state, time.perf_counter() - t0


def timed_chunks(run: TrainingRun, state, seconds: float):
    """Chunks from `state` for at least `seconds`: (state, env steps/s, updates/s)."""
    steps0, upd0 = int(state.env_steps), int(state.learner.step)
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        state, m = run.chunk(state)
        jax.block_until_ready(m)
    dt = time.perf_counter() - t0
    return state, (int(state.env_steps) - steps0) / dt, (int(state.learner.step) - upd0) / dt


def measure(run: TrainingRun, seconds: float, seed: int = 0) -> tuple[float, float, float]:
    """(env steps/s, updates/s, compile s) over at least `seconds` of chunks."""
    state, compile_s = compiled_state(run, seed)
    _, steps, updates = timed_chunks(run, state, seconds)
    return steps, updates, compile_s


def json_line(metric: str, value: float, baseline: float, **extra) -> str:
    """The bench's closing JSON line (env steps/s, the ratio to `baseline`)."""
    return json.dumps({"metric": metric, "value": round(value, 1), "unit": "env steps/s",
                       "baseline": round(baseline, 1), "ratio": round(value / baseline, 3),
                       **extra})


def vmap_versus_in_turn(run: TrainingRun, n_seeds: int, chunks: int) -> dict:
    """Env steps/s of `n_seeds` seeds vmapped and in turn (each after one compiling chunk),
    and the largest |parameter difference| between the two after `chunks` chunks."""
    vmapped = jax.jit(jax.vmap(run.functions.chunk, in_axes=(None, 0)), donate_argnums=(1,))
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[run.init(s)
                                                               for s in range(n_seeds)])
    in_turn = [run.init(s) for s in range(n_seeds)]
    steps = chunks * n_seeds * run.config.chunk_iterations * run.config.env_steps_per_iteration

    def timed(step, state):
        state = step(state)
        jax.block_until_ready(state)
        t0 = time.perf_counter()
        for _ in range(chunks - 1):
            state = step(state)
        jax.block_until_ready(state)
        return state, steps * (chunks - 1) / chunks / (time.perf_counter() - t0)

    stacked, v_rate = timed(lambda s: vmapped(run.env_params, s)[0], stacked)
    in_turn, t_rate = timed(lambda ss: [run.chunk(s)[0] for s in ss], in_turn)
    diff = max(float(np.max(np.abs(np.asarray(a)[i] - np.asarray(b))))
               for i, state in enumerate(in_turn)
               for a, b in zip(jax.tree_util.tree_leaves(stacked.learner.params),
                               jax.tree_util.tree_leaves(state.learner.params), strict=True))
    return {"vmap": v_rate, "in_turn": t_rate, "max_param_diff": diff}


def one_versus_several_devices(config: TrainConfig, devices: int, seconds: float,
                               rounds: int = 3) -> dict:
    """Env steps/s of `config` on one device and split over `devices` (the fused chunk,
    each after its compiling chunk), timed in `rounds` alternating windows of
    `seconds / rounds` each (this sandbox's speed drifts within minutes): the median of
    each side's windows, and their compile seconds."""
    runs = {"one": TrainingRun(dataclasses.replace(config, data_devices=1))}
    runs["several"] = TrainingRun(dataclasses.replace(config, data_devices=devices),
                                  grid=runs["one"].grid)
    states, rates, out = {}, {"one": [], "several": []}, {}
    for name, run in runs.items():
        states[name], out[f"compile_{name}_s"] = compiled_state(run)
    for _ in range(rounds):
        for name, run in runs.items():
            states[name], rate, _ = timed_chunks(run, states[name], seconds / rounds)
            rates[name].append(rate)
    return {**out, **{name: float(np.median(r)) for name, r in rates.items()}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short timing windows (< 60 s)")
    ap.add_argument("--map", default="mini")
    ap.add_argument("--region", nargs=4, type=int)
    ap.add_argument("--profile", choices=["cpu-hour", "released"], default="cpu-hour")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--vmap-seeds", type=int, metavar="N",
                    help="compare N vmapped seeds with N seeds in turn instead")
    ap.add_argument("--devices", type=int, metavar="N",
                    help="compare one seed split over N CPU devices with one device instead")
    args = ap.parse_args()
    if args.devices:
        from wayfinder_jax.base.devices import use_cpu_devices

        use_cpu_devices(args.devices)  # before JAX's first computation
    os.environ.setdefault("WAYFINDER_CACHE", "/tmp/wf-bench-cache")
    fields = {"map": args.map, "region": tuple(args.region) if args.region else None,
              "max_level": 6 if args.map == "mini" else 16, "val_paths_per_level": 0,
              "train_paths_per_level": 20 if args.map == "mini" else 50,
              **(CPU_HOUR if args.profile == "cpu-hour" else {}), **parse_overrides(args.set)}
    # learning starts at once so that every timed chunk makes its updates
    if args.quick:
        fields.setdefault("chunk_iterations", 50)
        fields["chunk_iterations"] = min(fields["chunk_iterations"], 50)
    config = TrainConfig.from_json({**fields, "learning_starts": 0})
    window = 5.0 if args.quick else 30.0
    if args.devices:
        out = one_versus_several_devices(config, args.devices, window)
        print(f"num_envs={config.num_envs} batch={config.batch_size} "
              f"chunk_iterations={config.chunk_iterations} map={config.map}: one device "
              f"{out['one']:,.0f} env steps/s (compile {out['compile_one_s']:.1f} s), "
              f"{args.devices} devices {out['several']:,.0f} (compile "
              f"{out['compile_several_s']:.1f} s)")
        print(json_line("train_data_devices_env_steps_per_s", out["several"], out["one"],
                        devices=args.devices, num_envs=config.num_envs,
                        batch_size=config.batch_size))
        return 0
    fused = TrainingRun(config)
    if args.vmap_seeds:
        out = vmap_versus_in_turn(fused, args.vmap_seeds, 3 if args.quick else 8)
        print(f"{args.vmap_seeds} seeds, chunk_iterations={config.chunk_iterations}: vmapped "
              f"{out['vmap']:,.0f} env steps/s, in turn {out['in_turn']:,.0f}; largest "
              f"parameter difference {out['max_param_diff']:.3g}")
        print(json_line("train_vmap_seeds_env_steps_per_s", out["vmap"], out["in_turn"],
                        seeds=args.vmap_seeds, max_param_diff=out["max_param_diff"]))
        return 0
    value, updates, compile_s = measure(fused, window)
    base_cfg = dataclasses.replace(config, chunk_iterations=1)
    base = TrainingRun(base_cfg, grid=fused.grid)
    baseline, base_updates, _ = measure(base, window / 2)
    print(f"config: num_envs={config.num_envs} batch={config.batch_size} "
          f"train_freq={config.train_freq} gradient_steps={config.gradient_steps} "
          f"chunk_iterations={config.chunk_iterations} map={config.map} "
          f"states={fused.grid.num_states}")
    print(f"fused:   {value:,.0f} env steps/s, {updates:,.1f} updates/s "
          f"(batch {config.batch_size}; first chunk incl. compile {compile_s:.1f} s)")
    print(f"unfused: {baseline:,.0f} env steps/s, {base_updates:,.1f} updates/s "
          f"(one iteration per Python call)")
    print(json_line("train_env_steps_per_s", value, baseline, updates_per_s=round(updates, 2),
                    batch_size=config.batch_size, num_envs=config.num_envs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
