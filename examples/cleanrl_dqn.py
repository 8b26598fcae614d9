"""DQN on a whole WayFinder map through Gymnasium, shaped as CleanRL's `cleanrl/dqn_jax.py`
(vwxyzjn/cleanrl fe8d8a0): a numpy replay buffer, a flax Q-network updated by one jitted
step every `train_frequency` env steps after `learning_starts`, epsilon annealed over
`exploration_fraction` of the run, the target network copied every
`target_network_frequency`; upstream's hyperparameters.

    python examples/cleanrl_dqn.py [--map neighborhood] [--total-timesteps 500000]

The lines that differ from upstream, and why (each marked `# upstream:` below):

1. The env: `gymnasium.make_vec("WayFinderFlat-v0", ..., vectorization_mode=
   "vector_entry_point", map=...)` (after `import wayfinder_jax.gymnasium`), the jitted
   vector env, with Gymnasium 1.x's `wrappers.vector.RecordEpisodeStatistics`; upstream
   builds a `SyncVectorEnv` of `make_env` thunks (one `gymnasium.make` each, which works
   too, slower). The flat id gives the one float32 Box upstream's MLP takes.
2. Gymnasium 1.x's NEXT_STEP auto-reset: upstream (written for gymnasium 0.29) reads a
   finished episode's last observation from `infos["final_observation"]`; in 1.x `next_obs`
   already is that observation, and the env's next step starts the new episode. So the
   step after an episode ended is not stored (its "transition" crosses two episodes), and
   the episode statistics come from `infos["episode"]` masked by `infos["_episode"]`
   (upstream: a loop over `infos["final_info"]`). The success rate is `infos["is_success"]`.
3. The replay buffer is a numpy ring written here (upstream: SB3's `ReplayBuffer`, whose
   `handle_timeout_termination` the `terminations`-only `dones` below stand in for): 10,000
   whole-map flat observations, twice (obs, next obs), are 554 MB.
4. `argparse` instead of `tyro`, and no tensorboard / wandb / video (not dependencies here).
"""

from __future__ import annotations

import argparse
import random
import time

import flax.linen as nn
import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState
from gymnasium.wrappers.vector import RecordEpisodeStatistics

import wayfinder_jax.gymnasium  # noqa: F401  (registers WayFinder-v0 and WayFinderFlat-v0)

DEFAULTS = {  # upstream's
    "total_timesteps": 500000, "learning_rate": 2.5e-4, "num_envs": 1, "buffer_size": 10000,
    "gamma": 0.99, "tau": 1.0, "target_network_frequency": 500, "batch_size": 128,
    "start_e": 1.0, "end_e": 0.05, "exploration_fraction": 0.5, "learning_starts": 10000,
    "train_frequency": 10, "seed": 1, "map": "neighborhood",
}


class QNetwork(nn.Module):
    action_dim: int

    @nn.compact
    def __call__(self, x):
        x = nn.relu(nn.Dense(120)(x))
        return nn.Dense(self.action_dim)(nn.relu(nn.Dense(84)(x)))


class QState(TrainState):
    target_params: dict


class Replay:
    """(obs, next_obs, action, reward, done) rows in a ring of `size` (SB3's layout)."""

    def __init__(self, size: int, obs_shape, n_envs: int):
        self.obs = np.zeros((size, n_envs, *obs_shape), np.float32)
        self.next_obs = np.zeros_like(self.obs)
        self.action = np.zeros((size, n_envs), np.int64)
        self.reward = np.zeros((size, n_envs), np.float32)
        self.done = np.zeros((size, n_envs), np.float32)
        self.pos, self.full = 0, False

    def add(self, obs, next_obs, action, reward, done, keep):
        for name, value in (("obs", obs), ("next_obs", next_obs), ("action", action),
                            ("reward", reward), ("done", done)):
            getattr(self, name)[self.pos] = value
        self.done[self.pos][~keep] = -1  # a row that crosses two episodes: never sampled
        self.pos = (self.pos + 1) % len(self.obs)
        self.full = self.full or self.pos == 0

    def sample(self, batch: int, rng: np.random.Generator):
        rows = len(self.obs) if self.full else self.pos
        t, e = rng.integers(0, rows, batch * 2), rng.integers(0, self.obs.shape[1], batch * 2)
        ok = self.done[t, e] >= 0
        t, e = t[ok][:batch], e[ok][:batch]
        return self.obs[t, e], self.action[t, e], self.next_obs[t, e], self.reward[t, e], \
            self.done[t, e]


def linear_schedule(start_e: float, end_e: float, duration: int, t: int) -> float:
    return max(start_e + (end_e - start_e) * t / duration, end_e)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for name, value in DEFAULTS.items():
        parser.add_argument(f"--{name.replace('_', '-')}", type=type(value), default=value)
    args = parser.parse_args(argv)
    random.seed(args.seed)
    rng = np.random.default_rng(args.seed)
    # upstream: gym.vector.SyncVectorEnv([make_env(args.env_id, ...) for i in ...])
    envs = RecordEpisodeStatistics(gymnasium.make_vec(
        "WayFinderFlat-v0", num_envs=args.num_envs, vectorization_mode="vector_entry_point",
        map=args.map))
    obs_shape, n_actions = envs.single_observation_space.shape, envs.single_action_space.n
    network = QNetwork(n_actions)
    obs, _ = envs.reset(seed=args.seed)
    envs.action_space.seed(args.seed)
    params = network.init(jax.random.PRNGKey(args.seed), obs)
    q_state = QState.create(apply_fn=network.apply, params=params, target_params=params,
                            tx=optax.adam(args.learning_rate))
    rb = Replay(args.buffer_size // args.num_envs, obs_shape, args.num_envs)

    @jax.jit
    def update(q_state, observations, actions, next_observations, rewards, dones):
        q_next = network.apply(q_state.target_params, next_observations).max(-1)
        target = rewards + (1 - dones) * args.gamma * q_next

        def mse(params):
            q = network.apply(params, observations)[jnp.arange(len(actions)), actions]
            return ((q - target) ** 2).mean()

        loss, grads = jax.value_and_grad(mse)(q_state.params)
        return loss, q_state.apply_gradients(grads=grads)

    q_values = jax.jit(network.apply)
    episodes: list[tuple[float, int, bool]] = []  # (return, length, success)
    restart = np.zeros(args.num_envs, bool)  # upstream: not needed with final_observation
    start = time.perf_counter()
    for global_step in range(args.total_timesteps):
        epsilon = linear_schedule(args.start_e, args.end_e,
                                  int(args.exploration_fraction * args.total_timesteps),
                                  global_step)
        if random.random() < epsilon:
            actions = envs.action_space.sample()
        else:
            actions = np.asarray(q_values(q_state.params, obs)).argmax(-1)
        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        if "episode" in infos:  # upstream: for info in infos["final_info"]
            for i in np.flatnonzero(infos["_episode"]):
                episodes.append((float(infos["episode"]["r"][i]), int(infos["episode"]["l"][i]),
                                 bool(infos["is_success"][i])))
        rb.add(obs, next_obs, actions, rewards, terminations, keep=~restart)
        restart = terminations | truncations
        obs = next_obs
        if global_step > args.learning_starts and global_step % args.train_frequency == 0:
            loss, q_state = update(q_state, *rb.sample(args.batch_size, rng))
        if global_step % args.target_network_frequency == 0:
            q_state = q_state.replace(target_params=optax.incremental_update(
                q_state.params, q_state.target_params, args.tau))
        if global_step and global_step % max(1, args.total_timesteps // 10) == 0 and episodes:
            recent = episodes[-50:]
            print(f"step {global_step:>8,}: {len(episodes)} episodes, last {len(recent)}: "
                  f"return {np.mean([r for r, *_ in recent]):.1f}, success "
                  f"{np.mean([s for *_, s in recent]):.0%}, "
                  f"{global_step / (time.perf_counter() - start):,.0f} steps/s")
    envs.close()
    return {"episodes": episodes, "q_state": q_state}


if __name__ == "__main__":
    main()
