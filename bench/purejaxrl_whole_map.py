"""examples/purejaxrl_ppo.py on a whole map: compile time and peak memory, params as arguments.

    python bench/purejaxrl_whole_map.py [--map neighborhood] [--updates 2]

Builds `gymnax.make("WayFinder-<map>")` (the map's `cpu` cache must exist or is built first),
compiles the example's `train(rng, env_params)` with upstream's config (4 envs x 128 steps,
4 epochs of 4 minibatches) for `--updates` updates, runs it, and reports the compile time, the
run time and the process's peak RSS (`ru_maxrss`, which counts the memory-mapped cache pages
the run touched). Target (issue 43): compile <= 15 s, peak RSS <= 3 GB on `neighborhood`; the
closure upstream writes took 140.6 s and 12.4 GB there (not rerun: it needs 12 GB). The last
line is the JSON record.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import resource
import sys
import time
from pathlib import Path

import gymnax
import jax

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def load_example(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # flax's dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB on Linux


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map", default="neighborhood")
    parser.add_argument("--updates", type=int, default=2)
    args = parser.parse_args(argv)
    ppo = load_example("purejaxrl_ppo")
    start = time.perf_counter()
    env, env_params = gymnax.make(f"WayFinder-{args.map}")
    made = time.perf_counter() - start
    config = {**ppo.CONFIG, "ENV_NAME": f"WayFinder-{args.map}"}
    config["TOTAL_TIMESTEPS"] = args.updates * config["NUM_ENVS"] * config["NUM_STEPS"]
    rng = jax.random.PRNGKey(0)
    start = time.perf_counter()
    train = jax.jit(ppo.make_train(config, env)).lower(rng, env_params).compile()
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    jax.block_until_ready(train(rng, env_params))
    run_s = time.perf_counter() - start
    rss = peak_rss_gb()
    print(f"{args.map}: make {made:.1f} s, compile {compile_s:.1f} s (target <= 15), "
          f"{args.updates} updates {run_s:.1f} s, peak RSS {rss:.2f} GB (target <= 3), "
          f"cache {env_params.depth.nbytes / 2**30:.2f} GB")
    record = {"metric": "purejaxrl_ppo_whole_map_compile_s", "value": round(compile_s, 1),
              "unit": "s", "peak_rss_gb": round(rss, 2), "map": args.map,
              "run_s": round(run_s, 1), "make_s": round(made, 1)}
    print(json.dumps(record))
    return record


if __name__ == "__main__":
    main()
