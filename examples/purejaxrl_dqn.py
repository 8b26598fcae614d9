"""DQN on a whole WayFinder map, shaped as PureJaxRL's `purejaxrl/dqn.py` (luchris429/purejaxrl
31756b1, itself CleanRL's `dqn_jax.py` in one jit): a `lax.scan` of steps, each one vmapped
env step, the transition into a replay buffer, a learning step every `TRAINING_INTERVAL`
env steps once `LEARNING_STARTS` have passed, the target network copied every
`TARGET_UPDATE_INTERVAL`; upstream's hyperparameters.

    python examples/purejaxrl_dqn.py [--map neighborhood] [--timesteps 500000]

The lines that differ from upstream, and why (each marked `# upstream:` below):

1. `train(rng, env_params)`, run as `jax.jit(make_train(config, env))(rng, env_params)`:
   upstream's `vmap_reset` / `vmap_step` lambdas and `train(rng)` close over `env_params`,
   which hold the map's grid cache (1.6 GB on a whole map); a jit compiles closed-over
   arrays into the program (minutes and many GB on a whole map). See purejaxrl_ppo.py.
2. `gymnax.make("WayFinder-<map>")` (after `import wayfinder_jax`): already flat float32
   observations, so no `FlattenObservationWrapper`; gymnax 1.x's `LogWrapper`.
3. gymnax 1.x's six-value `step`; `done = terminated | truncated`, as upstream's `done`.
4. The replay buffer is a ring of `BUFFER_SIZE // NUM_ENVS` rows of `NUM_ENVS` steps written
   here (upstream: flashbax's flat buffer, not a dependency here), sampled as flashbax
   samples: a step and the same env's next one. 10,000 flat observations of the whole map
   are 277 MB.
5. The metrics keep the mean of the episodes' returns and `terminated` (successes) per step.
"""

from __future__ import annotations

import argparse
import time
from typing import NamedTuple

import flax.linen as nn
import gymnax
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState
from gymnax.wrappers import LogWrapper

import wayfinder_jax  # noqa: F401  (registers WayFinder-<map> with gymnax)

CONFIG = {  # upstream's defaults
    "NUM_ENVS": 10, "BUFFER_SIZE": 10000, "BUFFER_BATCH_SIZE": 128, "TOTAL_TIMESTEPS": 5e5,
    "EPSILON_START": 1.0, "EPSILON_FINISH": 0.05, "EPSILON_ANNEAL_TIME": 25e4,
    "TARGET_UPDATE_INTERVAL": 500, "LR": 2.5e-4, "LEARNING_STARTS": 10000,
    "TRAINING_INTERVAL": 10, "GAMMA": 0.99, "TAU": 1.0, "ENV_NAME": "WayFinder-neighborhood",
}


class QNetwork(nn.Module):
    """120 and 84 relu units (upstream's network)."""

    action_dim: int

    @nn.compact
    def __call__(self, x):
        x = nn.relu(nn.Dense(120)(x))
        return nn.Dense(self.action_dim)(nn.relu(nn.Dense(84)(x)))


class Replay(NamedTuple):
    """Ring buffer, time-major: row `t` holds one step of every env."""

    obs: jax.Array  # (rows, envs, obs)
    action: jax.Array  # (rows, envs)
    reward: jax.Array
    done: jax.Array
    written: jax.Array  # rows written so far


class DQNState(TrainState):
    target_params: dict
    timesteps: int
    n_updates: int


def replay_init(rows: int, obs) -> Replay:
    envs = obs.shape[0]
    return Replay(jnp.zeros((rows, *obs.shape), obs.dtype), jnp.zeros((rows, envs), jnp.int32),
                  jnp.zeros((rows, envs)), jnp.zeros((rows, envs)), jnp.int32(0))


def replay_add(buf: Replay, obs, action, reward, done) -> Replay:
    row = buf.written % buf.obs.shape[0]
    return Replay(buf.obs.at[row].set(obs), buf.action.at[row].set(action),
                  buf.reward.at[row].set(reward), buf.done.at[row].set(done), buf.written + 1)


def replay_sample(buf: Replay, key, batch: int):
    """`batch` (step, the same env's next step) pairs from the rows written."""
    rows = buf.obs.shape[0]
    size = jnp.minimum(buf.written, rows)
    k_t, k_e = jax.random.split(key)
    t = (buf.written - size + jax.random.randint(k_t, (batch,), 0, size - 1)) % rows
    e = jax.random.randint(k_e, (batch,), 0, buf.obs.shape[1])
    return (buf.obs[t, e], buf.action[t, e], buf.reward[t, e], buf.done[t, e],
            buf.obs[(t + 1) % rows, e])


def make_train(config: dict, env):
    """The jittable `train(rng, env_params)` of `config` on `env` (a gymnax env)."""
    num_updates = int(config["TOTAL_TIMESTEPS"] // config["NUM_ENVS"])
    n = config["NUM_ENVS"]
    env = LogWrapper(env)  # upstream: LogWrapper(FlattenObservationWrapper(basic_env))

    def epsilon(t):
        slope = (config["EPSILON_FINISH"] - config["EPSILON_START"]) / config[
            "EPSILON_ANNEAL_TIME"]
        return jnp.maximum(config["EPSILON_START"] + slope * t, config["EPSILON_FINISH"])

    def train(rng, env_params):  # upstream: train(rng), closing over env_params
        rng, k_reset, k_init = jax.random.split(rng, 3)
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, n),
                                                                 env_params)
        network = QNetwork(env.action_space(env_params).n)
        params = network.init(k_init, jnp.zeros(env.observation_space(env_params).shape))
        state = DQNState.create(apply_fn=network.apply, params=params,
                                target_params=jax.tree.map(jnp.copy, params),
                                tx=optax.adam(config["LR"]), timesteps=0, n_updates=0)
        buf = replay_init(config["BUFFER_SIZE"] // n, obs)

        def learn(state, buf, key):
            obs, action, reward, done, next_obs = replay_sample(
                buf, key, config["BUFFER_BATCH_SIZE"])
            target = reward + (1 - done) * config["GAMMA"] * network.apply(
                state.target_params, next_obs).max(-1)

            def loss_fn(params):
                q = jnp.take_along_axis(network.apply(params, obs), action[:, None], -1)[:, 0]
                return jnp.mean((q - target) ** 2)

            loss, grads = jax.value_and_grad(loss_fn)(state.params)
            state = state.apply_gradients(grads=grads)
            return state.replace(n_updates=state.n_updates + 1), loss

        def step(carry, _):
            state, buf, env_state, last_obs, rng = carry
            rng, k_rand, k_eps, k_step, k_learn = jax.random.split(rng, 5)
            greedy = network.apply(state.params, last_obs).argmax(-1)
            explore = jax.random.uniform(k_eps, (n,)) < epsilon(state.timesteps)
            random = jax.random.randint(k_rand, (n,), 0, env.action_space(env_params).n)
            action = jnp.where(explore, random, greedy)
            # upstream: obs, env_state, reward, done, info (gymnax 0.x)
            obs, env_state, reward, terminated, truncated, info = jax.vmap(
                env.step, in_axes=(0, 0, 0, None))(jax.random.split(k_step, n), env_state,
                                                   action, env_params)
            done = terminated | truncated
            state = state.replace(timesteps=state.timesteps + n)
            buf = replay_add(buf, last_obs, action, reward, done)
            ready = ((buf.written >= 2) & (state.timesteps > config["LEARNING_STARTS"])
                     & (state.timesteps % config["TRAINING_INTERVAL"] == 0))
            state, loss = jax.lax.cond(ready, learn, lambda s, b, k: (s, jnp.float32(0.0)),
                                       state, buf, k_learn)
            state = jax.lax.cond(
                state.timesteps % config["TARGET_UPDATE_INTERVAL"] == 0,
                lambda s: s.replace(target_params=optax.incremental_update(
                    s.params, s.target_params, config["TAU"])), lambda s: s, state)
            ended = info["returned_episode"]
            metrics = {"timesteps": state.timesteps, "loss": loss,
                       "returns": info["returned_episode_returns"].mean(),
                       "episodes": ended.sum(), "successes": (terminated & ended).sum()}
            return (state, buf, env_state, obs, rng), metrics

        rng, k_run = jax.random.split(rng)
        carry, metrics = jax.lax.scan(step, (state, buf, env_state, obs, k_run), None,
                                      num_updates)
        return {"runner_state": carry, "metrics": metrics}

    return train


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map", default="neighborhood", help="a reference map")
    parser.add_argument("--timesteps", type=float, default=CONFIG["TOTAL_TIMESTEPS"])
    parser.add_argument("--learning-starts", type=int, default=CONFIG["LEARNING_STARTS"])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    config = {**CONFIG, "ENV_NAME": f"WayFinder-{args.map}", "TOTAL_TIMESTEPS": args.timesteps,
              "LEARNING_STARTS": args.learning_starts}
    env, env_params = gymnax.make(config["ENV_NAME"])
    rng = jax.random.PRNGKey(args.seed)
    start = time.perf_counter()
    train = jax.jit(make_train(config, env)).lower(rng, env_params).compile()
    compiled = time.perf_counter() - start
    metrics = jax.device_get(jax.block_until_ready(train(rng, env_params))["metrics"])
    ran = time.perf_counter() - start - compiled
    episodes, successes = np.asarray(metrics["episodes"]), np.asarray(metrics["successes"])
    for part in np.array_split(np.arange(len(episodes)), 5):
        print(f"steps {int(metrics['timesteps'][part[-1]]):>8,}: success "
              f"{successes[part].sum() / max(episodes[part].sum(), 1):.0%} of "
              f"{int(episodes[part].sum())} episodes, loss {metrics['loss'][part].mean():.3f}")
    print(f"compile {compiled:.1f} s, train {ran:.1f} s")
    return {"compile_s": compiled, "train_s": ran, "metrics": metrics}


if __name__ == "__main__":
    main()
