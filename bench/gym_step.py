"""Gymnasium steps per second on `mini`: one env, sub-env vector envs, and the jitted vector env.

    python bench/gym_step.py [--quick] [--steps 3000]

(1) One `WayFinderGymEnv` (unwrapped), today's fused step (transition, pose, observation and
the byte-packed transfer in one jitted call), against the step as it was before issue 27,
measured in the same run: a jitted step keyed by the env instance, then an eager `jnp` pose
and one numpy conversion per output. (2) The same through `gymnasium.make` (TimeLimit,
order and checker wrappers). (3) `SyncVectorEnv` of 16 `gymnasium.make` sub-envs over its
first 100 steps, compiles included, and how many step programs the process holds. (4) The in-process
`WayFinderVectorEnv` of 16 envs (one jitted vmap per call), in env steps/s. (5) Gymnasium's
`AsyncVectorEnv` of 2 spawned sub-envs (not with --quick). (6) The flat id against the Dict id:
one `WayFinderFlat-v0` env (interleaved with (1)), and both ids' vector envs of
`--vector-envs` (1,024) envs.
Targets: >= 5,000 single-env steps/s (issue 27; issue 43: the flat id's too); the flat vector
env >= 0.8x the Dict one's steps/s (issue 43). The last line is the JSON record: value =
today's single-env rate, baseline = the old step's, plus the flat figures.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from pathlib import Path

import gymnasium
import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import wayfinder_jax.gymnasium as wf_gym  # noqa: E402
from wayfinder_jax.envs.env import WayFinderEnv  # noqa: E402

QUALIFIED_ID = f"wayfinder_jax.gymnasium:{wf_gym.ENV_ID}"


@functools.partial(jax.jit, static_argnums=0)
def _old_step(env: WayFinderEnv, env_state, action, params):
    new, reward, terminated, truncated, info = env.transition(env_state, action, params)
    return env.get_obs(new, params), new, reward, terminated, truncated, info


class OldStep:
    """The single-env step before issue 27, on the same env and state."""

    def __init__(self, gym_env: wf_gym.WayFinderGymEnv):
        self.env, self.params = gym_env.jax_env, gym_env.params
        self.state = gym_env._env_state

    def step(self, action: int):
        obs, self.state, reward, terminated, truncated, info = _old_step(
            self.env, self.state, action, self.params)
        x, y, heading = np.asarray(WayFinderEnv.pose(self.params, self.state))
        out = ({"depth": np.asarray(obs["depth"]), "vector": np.asarray(obs["vector"])},
               float(reward), bool(terminated), bool(truncated),
               {"reached_target": bool(info["reached_target"]),
                "pose": np.asarray((float(x), float(y), float(heading)), np.float32),
                "time": int(self.state.time), "max_steps": int(self.state.max_steps)})
        if out[2] or out[3]:
            self.state = self.env.reset(jax.random.PRNGKey(int(self.state.time)),
                                        self.params)[1]
        return out


def rate(step, actions) -> float:
    """Steps per second of `step(a)` over `actions`, after 50 warm-up steps."""
    for a in actions[:50]:
        step(int(a))
    start = time.perf_counter()
    for a in actions:
        step(int(a))
    return len(actions) / (time.perf_counter() - start)


def single_env_rates(steps: int) -> dict:
    env = gymnasium.make(wf_gym.ENV_ID, map="mini")
    raw = env.unwrapped
    env.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, 20, steps)

    def fused(a):
        out = raw.step(a)
        if out[2] or out[3]:
            raw.reset()

    def wrapped(a):
        out = env.step(a)
        if out[2] or out[3]:
            env.reset()

    flat_raw = gymnasium.make(wf_gym.FLAT_ENV_ID, map="mini").unwrapped
    flat_raw.reset(seed=0)

    def flat(a):
        out = flat_raw.step(a)
        if out[2] or out[3]:
            flat_raw.reset()

    old = OldStep(raw)
    rates = {}
    for _ in range(2):  # interleaved twice: a loaded core hits both sides alike
        for name, step in (("old", old.step), ("fused", fused), ("wrapped", wrapped),
                           ("flat", flat)):
            rates[name] = max(rates.get(name, 0.0), rate(step, actions))
    return rates


def sync_vector_rate(num_envs: int = 16, steps: int = 100) -> tuple[float, int]:
    start = time.perf_counter()
    envs = gymnasium.vector.SyncVectorEnv(
        [lambda: gymnasium.make(wf_gym.ENV_ID, map="mini") for _ in range(num_envs)])
    envs.reset(seed=0)
    actions = np.random.default_rng(1).integers(0, 20, (steps, num_envs))
    for a in actions:
        envs.step(a)
    elapsed = time.perf_counter() - start
    envs.close()
    return steps * num_envs / elapsed, wf_gym._single_step._cache_size()


def vector_rate(make, num_envs: int, steps: int) -> float:
    envs = make()
    envs.reset(seed=0)
    actions = np.random.default_rng(2).integers(0, 20, (steps + 20, num_envs))
    for a in actions[:20]:
        envs.step(a)
    start = time.perf_counter()
    for a in actions[20:]:
        envs.step(a)
    elapsed = time.perf_counter() - start
    envs.close()
    return steps * num_envs / elapsed


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps, no subprocesses")
    parser.add_argument("--steps", type=int, default=3000, help="single-env steps per side")
    parser.add_argument("--vector-envs", type=int, default=1024,
                        help="envs of the flat-against-Dict vector runs")
    args = parser.parse_args(argv)
    steps = 1000 if args.quick else args.steps
    single = single_env_rates(steps)
    print(f"one env, old step          {single['old']:9,.0f} steps/s")
    print(f"one env, fused step        {single['fused']:9,.0f} steps/s "
          f"({single['fused'] / single['old']:.1f}x)")
    print(f"one env, gymnasium.make    {single['wrapped']:9,.0f} steps/s (with its wrappers)")
    sync, compiled = sync_vector_rate()
    print(f"SyncVectorEnv x16, first 100 steps {sync:9,.0f} env steps/s "
          f"({compiled} step program(s) compiled in this process)")
    jitted = vector_rate(lambda: gymnasium.make_vec(
        wf_gym.ENV_ID, num_envs=16, vectorization_mode="vector_entry_point", map="mini"),
        16, 200 if args.quick else 1000)
    print(f"WayFinderVectorEnv x16 (in process) {jitted:9,.0f} env steps/s")
    if not args.quick:
        spawned = vector_rate(lambda: gymnasium.vector.AsyncVectorEnv(
            [lambda: gymnasium.make(QUALIFIED_ID, map="mini")] * 2, context="spawn"), 2, 500)
        print(f"AsyncVectorEnv x2 (spawn)  {spawned:9,.0f} env steps/s")
    flat_single = single["flat"]
    print(f"one env, {wf_gym.FLAT_ENV_ID}  {flat_single:9,.0f} steps/s (target >= 5,000)")
    n = args.vector_envs
    by_id = {}
    for _ in range(2):  # interleaved twice: a loaded core hits both sides alike
        for env_id in (wf_gym.ENV_ID, wf_gym.FLAT_ENV_ID):
            by_id[env_id] = max(by_id.get(env_id, 0.0), vector_rate(
                lambda env_id=env_id: gymnasium.make_vec(
                    env_id, num_envs=n, vectorization_mode="vector_entry_point", map="mini"),
                n, 10 if args.quick else 40))
    flat_ratio = by_id[wf_gym.FLAT_ENV_ID] / by_id[wf_gym.ENV_ID]
    print(f"WayFinderVectorEnv x{n:,}: Dict {by_id[wf_gym.ENV_ID]:9,.0f}, flat "
          f"{by_id[wf_gym.FLAT_ENV_ID]:9,.0f} env steps/s ({flat_ratio:.2f}x, target >= 0.8)")
    record = {"metric": "gym_single_env_steps_per_s", "value": round(single["fused"]),
              "unit": "steps/s", "baseline": round(single["old"]),
              "ratio": round(single["fused"] / single["old"], 2),
              "flat_single_env_steps_per_s": round(flat_single),
              "vector_envs": n, "vector_dict_steps_per_s": round(by_id[wf_gym.ENV_ID]),
              "vector_flat_steps_per_s": round(by_id[wf_gym.FLAT_ENV_ID]),
              "vector_flat_ratio": round(flat_ratio, 2)}
    print(json.dumps(record))
    return record


if __name__ == "__main__":
    main()
