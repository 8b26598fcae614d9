"""examples/purejaxrl_ppo.py on a whole map: compile time and peak memory, params as arguments.

    python bench/purejaxrl_whole_map.py [--map neighborhood] [--updates 2] [--quick]

Builds `gymnax.make("WayFinder-<map>")` (the map's `cpu` cache must exist or is built first),
compiles the example's `train(rng, env_params)` with upstream's config (4 envs x 128 steps,
4 epochs of 4 minibatches) for `--updates` updates, runs it, and reports the compile time, the
run time and the process's peak RSS (`ru_maxrss`, which counts the memory-mapped cache pages
the run touched). Target (issue 43): compile <= 15 s, peak RSS <= 3 GB on `neighborhood`; the
closure upstream writes took 140.6 s and 12.4 GB there (not rerun: it needs 12 GB). The
baseline, in the same run, is the same program compiled for the `mini` map first: with params
as arguments the compile should not grow with the map (ratio about 1). `--quick` runs one
update (under 60 s once the cache is built). The last line is the JSON record.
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


def compiled(ppo, map_name: str, updates: int):
    """(the compiled train function, env params, seconds to make the env, seconds to compile)."""
    start = time.perf_counter()
    env, env_params = gymnax.make(f"WayFinder-{map_name}")
    made = time.perf_counter() - start
    config = {**ppo.CONFIG, "ENV_NAME": f"WayFinder-{map_name}"}
    config["TOTAL_TIMESTEPS"] = updates * config["NUM_ENVS"] * config["NUM_STEPS"]
    start = time.perf_counter()
    train = jax.jit(ppo.make_train(config, env)).lower(jax.random.PRNGKey(0),
                                                       env_params).compile()
    return train, env_params, made, time.perf_counter() - start


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map", default="neighborhood")
    parser.add_argument("--updates", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="one update")
    args = parser.parse_args(argv)
    updates = 1 if args.quick else args.updates
    ppo = load_example("purejaxrl_ppo")
    baseline_s = compiled(ppo, "mini", updates)[3]
    train, env_params, made, compile_s = compiled(ppo, args.map, updates)
    rng = jax.random.PRNGKey(0)
    start = time.perf_counter()
    jax.block_until_ready(train(rng, env_params))
    run_s = time.perf_counter() - start
    rss = peak_rss_gb()
    print(f"{args.map}: make {made:.1f} s, compile {compile_s:.1f} s (target <= 15; mini "
          f"{baseline_s:.1f} s), {updates} updates {run_s:.1f} s, peak RSS {rss:.2f} GB "
          f"(target <= 3), cache {env_params.depth.nbytes / 2**30:.2f} GB")
    record = {"metric": "purejaxrl_ppo_whole_map_compile_s", "value": round(compile_s, 1),
              "unit": "s", "baseline": round(baseline_s, 1),
              "ratio": round(compile_s / baseline_s, 2), "peak_rss_gb": round(rss, 2),
              "map": args.map, "run_s": round(run_s, 1), "make_s": round(made, 1)}
    print(json.dumps(record))
    return record


if __name__ == "__main__":
    main()
