"""The authors' trainer beside ours: SB3 DQN and the fused JAX trainer, same budget and setup.

    pip install -e '.[sb3]'
    PYTHONPATH=. python bench/sb3_side_by_side.py [--quick] [--map neighborhood] [--minutes 60]
                                                  [--buffer-size 200000] [--sequential]

Both sides train with the released hyperparameters (`TrainConfig()`'s defaults: SB3 2.3.2 DQN
with lr 1e-4, batch 32, gamma 0.99, learning starts 100, train every 4 steps, target copy every
10,000 steps, epsilon 1 -> 0.05 over 10% of 2M steps, Huber loss, grad-norm clip 10, the
released network; the released episode-count curriculum), on the same map, `cpu` preset and
training paths, for the same wall budget of training (setup and evaluation not counted). SB3
steps `WayFinderGymEnv` (Dict observation: uint8 depth, which SB3 scales by 1/255, and the
12 features), through `wayfinder_jax.gymnasium`, with the released network as a features
extractor plus `net_arch=[128, 128, 128]`. By default the two run at once, each pinned to one
of the two cores (torch and XLA each get one); `--sequential` runs them one after the other
on every core. Each side's final parameters are then scored on the map's committed test set
(`mini`: a 20-path set) at the evaluation step limit (multiplier 8).

SB3's replay buffer keeps each observation twice (obs and next_obs, ~13.9 kB per transition),
so the released 1M transitions would need ~14 GB; `--buffer-size` (default 200,000, ~2.8 GB)
is said in the output. SB3 makes ~500,000 steps in the hour on one core, so that buffer
wraps (it learns from the newest 200,000); that changes what it learns, not its throughput.
The fused trainer stores state indices (30 bytes each) and keeps the released 1M.

`--quick`: 25 s per side on `mini` (both at once) and a 20-path evaluation, under a minute.
Ends with one JSON line: value = the fused trainer's env steps/s, baseline = SB3's, ratio.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

EVAL_MULTIPLIER = 8.0
TRANSITION_BYTES_SB3 = 2 * (3 * 36 * 64 + 12 * 4)


def test_records(map_name: str):
    from wayfinder_jax.paths.committed import load_paths
    from wayfinder_jax.paths.generate import make_paths

    if map_name == "mini":
        return make_paths("mini", "all", 4, levels=range(2, 7), seed=99, show_progress=False)
    return load_paths(map_name, "test")


def run_fused(args) -> dict:
    import jax

    from wayfinder_jax.agent.policy import Policy
    from wayfinder_jax.agent.train_config import TrainConfig
    from wayfinder_jax.closedloop.evaluate import evaluate_records
    from wayfinder_jax.envs.env import WayFinderEnv
    from wayfinder_jax.experiments.runner import TrainingRun

    config = TrainConfig(map=args.map, preset="cpu")
    trainer = TrainingRun(config)
    t0 = time.perf_counter()
    result = trainer([args.seed], minutes=args.minutes, show_progress=not args.quiet)[0]
    train_s = time.perf_counter() - t0
    state = result.state
    policy = Policy(jax.device_get(state.learner.params), trainer.net,
                    json.dumps(config.to_json()))
    records = test_records(args.map)
    params = WayFinderEnv.make_params(trainer.grid, records.to_pathset(trainer.grid))
    scored = evaluate_records(policy, params, trainer.grid, records, map_name=args.map,
                              split="test", multiplier=EVAL_MULTIPLIER)
    return {"side": "fused", "train_s": train_s, "env_steps": int(state.env_steps),
            "updates": int(state.learner.step), "episodes": int(state.episodes),
            "level": int(state.level), "buffer_size": config.buffer_size,
            "test_success": scored.summary().success.value, "test_paths": len(records)}


def run_sb3(args) -> dict:
    import gymnasium
    import jax
    import numpy as np
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from torch import nn

    from wayfinder_jax.agent.curriculum import Curriculum, sample_episode, schedule_level
    from wayfinder_jax.agent.train_config import TrainConfig
    from wayfinder_jax.envs.env import WayFinderEnv
    from wayfinder_jax.experiments.runner import TrainingRun
    from wayfinder_jax.gymnasium import WayFinderGymEnv
    from wayfinder_jax.paths.pathset import step_limit

    if not args.sequential:
        torch.set_num_threads(1)
    config = TrainConfig(map=args.map, preset="cpu")
    trainer = TrainingRun(config)  # the same grid, training paths and env constants
    curriculum = Curriculum(**config.curriculum_kwargs())
    draw = jax.jit(sample_episode, static_argnums=3)

    class ReleasedCurriculum(gymnasium.Wrapper):
        """Each reset draws (start, goal, limit) from the training paths at `level`."""

        level = config.min_level

        def reset(self, *, seed=None, options=None):
            if seed is not None:
                self.env.reset(seed=seed)
            key = jax.random.PRNGKey(int(self.env.unwrapped.np_random.integers(2**31 - 1)))
            start, goal, limit, _ = draw(key, trainer.env_params.paths, self.level, curriculum,
                                         config.step_multiplier)
            return self.env.reset(options={"start": int(start), "goal": np.asarray(goal),
                                           "max_steps": int(limit)})

    class ReleasedExtractor(BaseFeaturesExtractor):
        """Conv(32, 8/4) - Conv(64, 4/2) - Conv(64, 3/1), ReLU, flatten, Linear(256) + ReLU,
        then the 12 vector features concatenated (the released network before its MLP)."""

        def __init__(self, space, feature_dim: int = config.feature_dim):
            channels, height, width = space["depth"].shape
            vector = space["vector"].shape[0]
            super().__init__(space, feature_dim + vector)
            self.cnn = nn.Sequential(
                nn.Conv2d(channels, 32, 8, 4), nn.ReLU(), nn.Conv2d(32, 64, 4, 2), nn.ReLU(),
                nn.Conv2d(64, 64, 3, 1), nn.ReLU(), nn.Flatten())
            with torch.no_grad():
                flat = self.cnn(torch.zeros(1, channels, height, width)).shape[1]
            self.linear = nn.Sequential(nn.Linear(flat, feature_dim), nn.ReLU())

        def forward(self, obs):
            return torch.cat([self.linear(self.cnn(obs["depth"])), obs["vector"]], dim=1)

    class Budget(BaseCallback):
        """Stops at the wall deadline; advances the curriculum on the episode schedule."""

        def __init__(self, env: ReleasedCurriculum, seconds: float):
            super().__init__()
            self.env, self.seconds, self.episodes = env, seconds, 0

        def _on_training_start(self):
            self.deadline = time.perf_counter() + self.seconds

        def _on_step(self) -> bool:
            self.episodes += int(np.sum(self.locals["dones"]))
            self.env.level = int(schedule_level(self.episodes, curriculum))
            return time.perf_counter() < self.deadline

    env = ReleasedCurriculum(WayFinderGymEnv(map=args.map, env=WayFinderEnv(trainer.env_params)))
    model = DQN(
        "MultiInputPolicy", env, learning_rate=config.learning_rate,
        buffer_size=args.buffer_size, learning_starts=config.learning_starts,
        batch_size=config.batch_size, gamma=config.gamma, train_freq=config.train_freq,
        gradient_steps=config.gradient_steps,
        target_update_interval=config.target_update_interval,
        exploration_fraction=config.exploration_fraction,
        exploration_initial_eps=config.exploration_initial_eps,
        exploration_final_eps=config.exploration_final_eps,
        max_grad_norm=config.max_grad_norm, seed=args.seed, device="cpu",
        policy_kwargs={"features_extractor_class": ReleasedExtractor,
                       "net_arch": list(config.hidden)})
    budget = Budget(env, 60 * args.minutes)
    t0 = time.perf_counter()
    model.learn(total_timesteps=config.total_timesteps, callback=budget,
                progress_bar=False)
    train_s = time.perf_counter() - t0

    records = test_records(args.map)
    test_env = WayFinderGymEnv(map=args.map, env=WayFinderEnv(WayFinderEnv.make_params(
        trainer.grid, records.to_pathset(trainer.grid))))
    starts = records.start_states(trainer.grid)
    successes = 0
    for i in range(len(records)):  # SB3 acts on the host, one observation at a time
        obs, _ = test_env.reset(options={
            "start": int(starts[i]), "goal": (records.goal_x[i], records.goal_y[i]),
            "max_steps": step_limit(int(records.optimal[i]), EVAL_MULTIPLIER)})
        terminated = truncated = False
        while not (terminated or truncated):
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, _ = test_env.step(int(action))
        successes += terminated
    return {"side": "sb3", "train_s": train_s, "env_steps": int(model.num_timesteps),
            "updates": int(model._n_updates), "episodes": budget.episodes,
            "level": env.level, "buffer_size": args.buffer_size,
            "buffer_gb": round(args.buffer_size * TRANSITION_BYTES_SB3 / 1e9, 2),
            "test_success": successes / len(records), "test_paths": len(records)}


def child(args) -> None:
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})
    result = (run_fused if args.side == "fused" else run_sb3)(args)
    Path(args.result).write_text(json.dumps(result))


def spawn(args, side: str, cpu: int | None, result: Path) -> subprocess.Popen:
    cmd = [sys.executable, __file__, "--side", side, "--map", args.map,
           "--minutes", str(args.minutes), "--buffer-size", str(args.buffer_size),
           "--seed", str(args.seed), "--result", str(result), "--quiet"]
    if cpu is not None:
        cmd += ["--cpu", str(cpu)]
    if args.sequential:
        cmd.append("--sequential")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    return subprocess.Popen(cmd, env=env)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="25 s per side on mini")
    ap.add_argument("--map", default="neighborhood")
    ap.add_argument("--minutes", type=float, default=60.0, help="training wall budget per side")
    ap.add_argument("--buffer-size", type=int, default=200_000, help="SB3 replay capacity")
    ap.add_argument("--sequential", action="store_true",
                    help="one side after the other on every core (default: both at once, "
                         "one core each)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--side", choices=["fused", "sb3"], help=argparse.SUPPRESS)
    ap.add_argument("--cpu", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--result", help=argparse.SUPPRESS)
    ap.add_argument("--quiet", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.side:
        return child(args)
    if args.quick:
        args.map, args.minutes, args.buffer_size = "mini", 25 / 60, 50_000
    if not math.isfinite(args.minutes) or args.minutes <= 0:
        ap.error(f"--minutes must be a positive number, got {args.minutes}")
    cores = sorted(os.sched_getaffinity(0))
    if not args.sequential and len(cores) < 2:
        ap.error("the parallel mode needs two cores; pass --sequential")
    print(f"map {args.map}, cpu preset, {args.minutes:g} min of training per side, "
          f"{'one after the other, all cores' if args.sequential else 'at once, one core each'}"
          f"; SB3 buffer {args.buffer_size:,} transitions "
          f"(~{args.buffer_size * TRANSITION_BYTES_SB3 / 1e9:.1f} GB; released: 1,000,000)",
          flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        files = {side: Path(tmp) / f"{side}.json" for side in ("fused", "sb3")}
        if args.sequential:
            for side in files:
                if spawn(args, side, None, files[side]).wait():
                    sys.exit(f"the {side} side failed")
        else:
            procs = {side: spawn(args, side, cpu, files[side])
                     for side, cpu in zip(files, cores[:2], strict=True)}
            for side, proc in procs.items():
                if proc.wait():
                    sys.exit(f"the {side} side failed")
        results = {side: json.loads(f.read_text()) for side, f in files.items()}
    print(f"{'side':6} {'train s':>8} {'env steps':>10} {'steps/s':>8} {'updates':>8} "
          f"{'updates/s':>9} {'episodes':>9} {'level':>5} {'test success':>13}")
    for side, r in results.items():
        r["env_steps_per_s"] = r["env_steps"] / r["train_s"]
        r["updates_per_s"] = r["updates"] / r["train_s"]
        print(f"{side:6} {r['train_s']:8.0f} {r['env_steps']:10,} {r['env_steps_per_s']:8.1f} "
              f"{r['updates']:8,} {r['updates_per_s']:9.1f} {r['episodes']:9,} "
              f"{r['level']:5} {100 * r['test_success']:12.2f}% (of {r['test_paths']})")
    fused, sb3 = results["fused"], results["sb3"]
    print(f"test success: fused {100 * fused['test_success']:.2f}%, "
          f"SB3 {100 * sb3['test_success']:.2f}%")
    print(json.dumps({"metric": f"fused trainer env steps/s ({args.map}, same wall budget)",
                      "value": round(fused["env_steps_per_s"], 1), "unit": "env steps/s",
                      "baseline": round(sb3["env_steps_per_s"], 1),
                      "ratio": round(fused["env_steps_per_s"] / sb3["env_steps_per_s"], 2)}))


if __name__ == "__main__":
    main()
