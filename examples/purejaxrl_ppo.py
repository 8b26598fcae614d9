"""PPO on a whole WayFinder map, shaped as PureJaxRL's `purejaxrl/ppo.py` (luchris429/purejaxrl
31756b1): `make_train(config)` builds one jitted `train`, a `lax.scan` of updates, each a scan
of vmapped env steps, GAE, then epochs of shuffled minibatches; upstream's hyperparameters.

    python examples/purejaxrl_ppo.py [--map neighborhood] [--timesteps 500000] [--envs 4]

The lines that differ from upstream, and why (each marked `# upstream:` below):

1. `train(rng, env_params)`, run as `jax.jit(make_train(config, env))(rng, env_params)`:
   upstream's `train(rng)` closes over `env_params`. WayFinder's params hold the map's grid
   cache (1.6 GB on a whole map), and a jitted function's closed-over arrays are compiled
   into the program: upstream's closure took 140.6 s and 12.4 GB to compile on
   `neighborhood`; as an argument, `python bench/purejaxrl_whole_map.py` measures it. The env
   warns once when a jit closes over a large map's params. `make_train` takes the env
   (`gymnax.make` in `main`) so that the params are made once, outside the jit.
2. `gymnax.make("WayFinder-<map>")` (after `import wayfinder_jax`, which registers the ids):
   its observations are already one flat float32 array, so upstream's
   `FlattenObservationWrapper` is left out, and gymnax 1.x's own `LogWrapper` replaces
   upstream's `wrappers.LogWrapper` (written for gymnax 0.x).
3. gymnax 1.x's `step` returns six values, `(obs, state, reward, terminated, truncated,
   info)`; upstream unpacks gymnax 0.x's five. `done = terminated | truncated`, as upstream.
4. The categorical policy is `jax.random.categorical` over the logits (upstream: distrax,
   not a dependency here).
5. The metrics keep the episode statistics and `terminated` (a success rate) per step, not
   the whole `info`: it holds `final_observation`, an observation per step, which upstream's
   stacked metrics would keep for every update (gigabytes over a long run).
6. GAE's reverse scan is not unrolled (upstream: `unroll=16`): 2 s less to compile, the
   same advantages.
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
from flax.linen.initializers import constant, orthogonal
from flax.training.train_state import TrainState
from gymnax.wrappers import LogWrapper

import wayfinder_jax  # noqa: F401  (registers WayFinder-<map> with gymnax)

CONFIG = {  # upstream's defaults
    "LR": 2.5e-4, "NUM_ENVS": 4, "NUM_STEPS": 128, "TOTAL_TIMESTEPS": 5e5,
    "UPDATE_EPOCHS": 4, "NUM_MINIBATCHES": 4, "GAMMA": 0.99, "GAE_LAMBDA": 0.95,
    "CLIP_EPS": 0.2, "ENT_COEF": 0.01, "VF_COEF": 0.5, "MAX_GRAD_NORM": 0.5,
    "ANNEAL_LR": True, "ENV_NAME": "WayFinder-neighborhood",
}
METRICS = ("returned_episode", "returned_episode_returns", "returned_episode_lengths",
           "terminated")


class ActorCritic(nn.Module):
    """Two tanh layers of 64 for the logits and two for the value (upstream's network)."""

    action_dim: int

    @nn.compact
    def __call__(self, x):
        def head(out: int, scale: float):
            h = x
            for _ in range(2):
                h = jnp.tanh(nn.Dense(64, kernel_init=orthogonal(np.sqrt(2)),
                                      bias_init=constant(0.0))(h))
            return nn.Dense(out, kernel_init=orthogonal(scale), bias_init=constant(0.0))(h)

        return head(self.action_dim, 0.01), head(1, 1.0)[..., 0]


class Transition(NamedTuple):
    done: jax.Array
    action: jax.Array
    value: jax.Array
    reward: jax.Array
    log_prob: jax.Array
    obs: jax.Array
    info: dict


def log_prob_of(logits, action):
    return jnp.take_along_axis(jax.nn.log_softmax(logits), action[..., None], -1)[..., 0]


def entropy_of(logits):
    return -(jax.nn.softmax(logits) * jax.nn.log_softmax(logits)).sum(-1)


def make_train(config: dict, env):
    """The jittable `train(rng, env_params)` of `config` on `env` (a gymnax env)."""
    num_updates = int(config["TOTAL_TIMESTEPS"] // config["NUM_STEPS"] // config["NUM_ENVS"])
    batch_size = config["NUM_ENVS"] * config["NUM_STEPS"]
    env = LogWrapper(env)  # upstream: LogWrapper(FlattenObservationWrapper(env))

    def learning_rate(count):
        done = count // (config["NUM_MINIBATCHES"] * config["UPDATE_EPOCHS"])
        return config["LR"] * (1.0 - done / num_updates)

    def train(rng, env_params):  # upstream: train(rng), closing over env_params
        network = ActorCritic(env.action_space(env_params).n)
        rng, k_init, k_reset = jax.random.split(rng, 3)
        obs_shape = env.observation_space(env_params).shape
        lr = learning_rate if config["ANNEAL_LR"] else config["LR"]
        train_state = TrainState.create(
            apply_fn=network.apply, params=network.init(k_init, jnp.zeros(obs_shape)),
            tx=optax.chain(optax.clip_by_global_norm(config["MAX_GRAD_NORM"]),
                           optax.adam(lr, eps=1e-5)))
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(
            jax.random.split(k_reset, config["NUM_ENVS"]), env_params)

        def env_step(carry, _):
            train_state, env_state, last_obs, rng = carry
            rng, k_act, k_step = jax.random.split(rng, 3)
            logits, value = network.apply(train_state.params, last_obs)
            action = jax.random.categorical(k_act, logits)  # upstream: distrax
            # upstream: obs, env_state, reward, done, info (gymnax 0.x)
            obs, env_state, reward, terminated, truncated, info = jax.vmap(
                env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(k_step, config["NUM_ENVS"]), env_state, action, env_params)
            info = {k: info[k] for k in METRICS}  # upstream: the whole info
            done = terminated | truncated
            step = Transition(done, action, value, reward, log_prob_of(logits, action),
                              last_obs, info)
            return (train_state, env_state, obs, rng), step

        def advantages_of(traj, last_value):
            def back(carry, t):
                gae, next_value = carry
                keep = 1.0 - t.done
                delta = t.reward + config["GAMMA"] * next_value * keep - t.value
                gae = delta + config["GAMMA"] * config["GAE_LAMBDA"] * keep * gae
                return (gae, t.value), gae

            _, adv = jax.lax.scan(back, (jnp.zeros_like(last_value), last_value), traj,
                                  reverse=True)  # upstream: unroll=16
            return adv, adv + traj.value

        def loss_fn(params, traj, gae, targets):
            logits, value = network.apply(params, traj.obs)
            clipped = traj.value + (value - traj.value).clip(-config["CLIP_EPS"],
                                                             config["CLIP_EPS"])
            value_loss = 0.5 * jnp.maximum(jnp.square(value - targets),
                                           jnp.square(clipped - targets)).mean()
            ratio = jnp.exp(log_prob_of(logits, traj.action) - traj.log_prob)
            gae = (gae - gae.mean()) / (gae.std() + 1e-8)
            actor_loss = -jnp.minimum(
                ratio * gae,
                jnp.clip(ratio, 1.0 - config["CLIP_EPS"], 1.0 + config["CLIP_EPS"]) * gae,
            ).mean()
            entropy = entropy_of(logits).mean()
            total = actor_loss + config["VF_COEF"] * value_loss - config["ENT_COEF"] * entropy
            return total, (value_loss, actor_loss, entropy)

        def epoch(carry, _):
            train_state, traj, adv, targets, rng = carry
            rng, k_perm = jax.random.split(rng)
            order = jax.random.permutation(k_perm, batch_size)
            batches = jax.tree.map(
                lambda x: x.reshape((batch_size, *x.shape[2:]))[order].reshape(
                    (config["NUM_MINIBATCHES"], -1, *x.shape[2:])), (traj, adv, targets))

            def minibatch(train_state, batch):
                (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(
                    train_state.params, *batch)
                return train_state.apply_gradients(grads=grads), loss

            train_state, losses = jax.lax.scan(minibatch, train_state, batches)
            return (train_state, traj, adv, targets, rng), losses

        def update(carry, _):
            carry, traj = jax.lax.scan(env_step, carry, None, config["NUM_STEPS"])
            train_state, env_state, last_obs, rng = carry
            adv, targets = advantages_of(traj, network.apply(train_state.params, last_obs)[1])
            (train_state, *_, rng), _ = jax.lax.scan(
                epoch, (train_state, traj, adv, targets, rng), None, config["UPDATE_EPOCHS"])
            return (train_state, env_state, last_obs, rng), traj.info

        rng, k_run = jax.random.split(rng)
        carry, metrics = jax.lax.scan(update, (train_state, env_state, obs, k_run), None,
                                      num_updates)
        return {"runner_state": carry, "metrics": metrics}

    return train


def summary(metrics) -> list[tuple[float, float]]:
    """Per update: the mean return and the success rate of the episodes that ended."""
    ended = np.asarray(metrics["returned_episode"])
    returns = np.asarray(metrics["returned_episode_returns"])
    success = np.asarray(metrics["terminated"]) & ended
    return [(float(returns[u][ended[u]].mean()) if ended[u].any() else float("nan"),
             float(success[u].sum() / max(ended[u].sum(), 1))) for u in range(len(ended))]


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map", default="neighborhood", help="a reference map")
    parser.add_argument("--timesteps", type=float, default=CONFIG["TOTAL_TIMESTEPS"])
    parser.add_argument("--envs", type=int, default=CONFIG["NUM_ENVS"])
    parser.add_argument("--steps", type=int, default=CONFIG["NUM_STEPS"])
    parser.add_argument("--seed", type=int, default=30)
    args = parser.parse_args(argv)
    config = {**CONFIG, "ENV_NAME": f"WayFinder-{args.map}", "TOTAL_TIMESTEPS": args.timesteps,
              "NUM_ENVS": args.envs, "NUM_STEPS": args.steps}
    env, env_params = gymnax.make(config["ENV_NAME"])
    rng = jax.random.PRNGKey(args.seed)
    start = time.perf_counter()
    train = jax.jit(make_train(config, env)).lower(rng, env_params).compile()
    compiled = time.perf_counter() - start
    out = jax.block_until_ready(train(rng, env_params))
    ran = time.perf_counter() - start - compiled
    rows = summary(out["metrics"])
    for u in range(0, len(rows), max(1, len(rows) // 10)):
        print(f"update {u + 1}/{len(rows)}: mean return {rows[u][0]:8.1f}, "
              f"success {rows[u][1]:.0%}")
    print(f"compile {compiled:.1f} s, train {ran:.1f} s "
          f"({config['TOTAL_TIMESTEPS'] / max(ran, 1e-9):,.0f} steps/s)")
    return {"compile_s": compiled, "train_s": ran, "updates": rows}


if __name__ == "__main__":
    main()
