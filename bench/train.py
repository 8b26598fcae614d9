"""Throughput of the fused training loop (env steps/s and updates/s).

    PYTHONPATH=. python bench/train.py [--quick] [--map mini] [--profile cpu-hour|released]
                                       [--region X0 Y0 X1 Y1] [--set FIELD=VALUE ...]

value: env steps per second of `Trainer.chunk` (a `lax.scan` of `chunk_iterations`
iterations, each = `train_freq` vectorized env steps + `gradient_steps` updates), timed
after one compiling call; baseline: the same iteration dispatched from a Python loop one
iteration per call (`chunk_iterations=1`, the unfused shape of a CleanRL-style loop), same
run. ratio = value / baseline. Ends with one JSON line.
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

from wayfinder_jax.agent.cli_agent import parse_overrides  # noqa: E402
from wayfinder_jax.agent.train import CPU_HOUR, TrainConfig, make_train  # noqa: E402


def measure(trainer, seconds: float, key) -> tuple[float, float, float]:
    """(env steps/s, updates/s, compile s) over at least `seconds` of chunks."""
    state = trainer.init(key)
    t0 = time.perf_counter()
    state, _ = trainer.chunk(state)
    jax.block_until_ready(state)
    compile_s = time.perf_counter() - t0
    steps0, upd0 = int(state.env_steps), int(state.updates)
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        state, m = trainer.chunk(state)
        jax.block_until_ready(m)
    dt = time.perf_counter() - t0
    return (int(state.env_steps) - steps0) / dt, (int(state.updates) - upd0) / dt, compile_s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short timing windows (< 60 s)")
    ap.add_argument("--map", default="mini")
    ap.add_argument("--region", nargs=4, type=int)
    ap.add_argument("--profile", choices=["cpu-hour", "released"], default="cpu-hour")
    ap.add_argument("--set", action="append", default=[])
    args = ap.parse_args()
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
    fused = make_train(config)
    value, updates, compile_s = measure(fused, window, jax.random.key(0))
    base_cfg = dataclasses.replace(config, chunk_iterations=1)
    base = make_train(base_cfg, grid=fused.grid)
    baseline, base_updates, _ = measure(base, window / 2, jax.random.key(0))
    print(f"config: num_envs={config.num_envs} batch={config.batch_size} "
          f"train_freq={config.train_freq} gradient_steps={config.gradient_steps} "
          f"chunk_iterations={config.chunk_iterations} map={config.map} "
          f"states={fused.grid.num_states}")
    print(f"fused:   {value:,.0f} env steps/s, {updates:,.1f} updates/s "
          f"(batch {config.batch_size}; first chunk incl. compile {compile_s:.1f} s)")
    print(f"unfused: {baseline:,.0f} env steps/s, {base_updates:,.1f} updates/s "
          f"(one iteration per Python call)")
    print(json.dumps({"metric": "train_env_steps_per_s", "value": round(value, 1),
                      "unit": "env steps/s", "baseline": round(baseline, 1),
                      "ratio": round(value / baseline, 3),
                      "updates_per_s": round(updates, 2), "batch_size": config.batch_size,
                      "num_envs": config.num_envs}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
