"""Stable-Baselines3 DQN on a whole WayFinder map (the authors trained the low level with SB3
DQN), shaped as SB3's documented DQN example (`model = DQN("MlpPolicy", env); model.learn(...)`).

    OMP_NUM_THREADS=1 python examples/sb3_dqn.py [--map neighborhood] [--timesteps 100000]

Needs `pip install 'wayfinder-jax[sb3]'` and a torch (the CPU build:
`pip install torch --index-url https://download.pytorch.org/whl/cpu`). The lines that differ
from SB3's example, and why (each marked `# upstream:` below):

1. The env: `make_vec_env("wayfinder_jax.gymnasium:WayFinder-v0", n_envs, env_kwargs=
   {"map": ...})`: the module-qualified id, so that `SubprocVecEnv` children (which do not
   run your imports) find it; the `Dict` observation (uint8 depth, float32 vector) with
   `MultiInputPolicy` (upstream: `"MlpPolicy"` on a `Box`). SB3 scales the uint8 depth by
   1/255 as an image, as the released policy does.
2. `buffer_size=100_000` (SB3's default: 1,000,000). SB3's `DictReplayBuffer` keeps each
   observation twice (obs and next obs; it has no `optimize_memory_usage`), 6,960 bytes
   each (6,912 of uint8 depth, 48 of vector): 1M transitions are 13.9 GB, 100k 1.4 GB. The
   flat id's float32 Box is 27.7 KB an observation (25.8 GiB per million, per copy): use the
   Dict id for replay.
3. torch on one thread (`torch.set_num_threads(1)`): beside JAX on few cores, torch's
   default thread count oversubscribes them (docs/ecosystem.md).
4. SB3's `Monitor` (which `make_vec_env` adds) reads `info["is_success"]` where an episode
   ends: the log's `rollout/success_rate` is the share of episodes that reached the goal.
"""

from __future__ import annotations

import argparse

import torch
from stable_baselines3 import DQN
from stable_baselines3.common.env_util import make_vec_env

ENV_ID = "wayfinder_jax.gymnasium:WayFinder-v0"
BUFFER_SIZE = 100_000
"""1.4 GB of Dict observations (see 2. above)."""


def main(argv=None) -> DQN:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map", default="neighborhood", help="a reference map")
    parser.add_argument("--timesteps", type=int, default=100_000)
    parser.add_argument("--envs", type=int, default=4)
    parser.add_argument("--buffer-size", type=int, default=BUFFER_SIZE)
    parser.add_argument("--learning-starts", type=int, default=100)  # SB3's default
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    # upstream: env = gym.make("CartPole-v1")
    env = make_vec_env(ENV_ID, n_envs=args.envs, seed=args.seed, env_kwargs={"map": args.map})
    model = DQN("MultiInputPolicy", env, buffer_size=args.buffer_size,  # upstream: MlpPolicy
                learning_starts=args.learning_starts, seed=args.seed, verbose=1)
    model.learn(total_timesteps=args.timesteps, log_interval=4)
    env.close()
    return model


if __name__ == "__main__":
    main()
