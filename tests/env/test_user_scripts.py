"""The env driven as four well-known user scripts drive theirs (issue 27, item 8).

Each test rewrites, by hand and in miniature, the env-facing part of one script: the same
calls, wrappers, space attributes and info keys, a tiny linear Q / policy in place of the
torch or flax networks, a few hundred steps on `mini`. Read from (newest stored commits):

- CleanRL `cleanrl/dqn.py` (vwxyzjn/cleanrl fe8d8a0, written for gymnasium 0.29.1; ported
  here to Gymnasium 1.x's names: `infos["final_obs"]` / `infos["final_info"]` in SAME_STEP
  mode, where 0.29 had `final_observation` / a list of final infos);
- PureJaxRL `purejaxrl/dqn.py` (luchris429/purejaxrl 31756b1), which takes gymnax's own
  `FlattenObservationWrapper` and `LogWrapper` (here gymnax 1.x's, six return values);
- PureJaxRL `purejaxrl/ppo.py` with its own `purejaxrl/wrappers.py` (five return values,
  gymnax 0.x), re-implemented below over gymnax's `LegacyStepAPIWrapper`;
- Stable-Baselines3: `make_vec_env`, `check_env`, `DQN("MultiInputPolicy" | "MlpPolicy")`.

What every test asserts about the env: outputs match the spaces (shape, dtype, `in space`),
episode statistics appear and agree with the rewards the script saw (lengths within the
episode's limit), a finished episode's last observation reaches the script (it follows the
previous observation: the depth history shifts by one frame; the reset observation has
only its newest frame) and the same seed gives the same trajectory.
"""

from __future__ import annotations

import random
from functools import partial
from typing import NamedTuple

import gymnasium
import gymnax
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from gymnasium.vector import AutoresetMode
from gymnax.environments import spaces as gymnax_spaces
from gymnax.wrappers import LegacyStepAPIWrapper
from gymnax.wrappers.purerl import FlattenObservationWrapper as GymnaxFlatten
from gymnax.wrappers.purerl import LogWrapper as GymnaxLog

import wayfinder_jax  # noqa: F401  (registers the gymnax ids once gymnax is imported)
import wayfinder_jax.gymnasium  # noqa: F401  (registers the Gymnasium ids)

H, W, FRAMES = 36, 64, 3
HW = H * W
FLAT = FRAMES * HW + 12
N_ACTIONS = 20
GYM_ID, GYM_FLAT_ID = "WayFinder-v0", "WayFinderFlat-v0"
GYMNAX_ID = "WayFinder-mini"


# ---------------------------------------------------------------- observation checks

def depth_frames(obs) -> np.ndarray:
    """The depth history of an observation, (..., 3, H * W), newest frame first, from a flat
    array (depth / 255 in C order, then the vector) or a dict / `Observation`."""
    if isinstance(obs, dict) or hasattr(obs, "depth"):
        depth = np.asarray(obs["depth"] if isinstance(obs, dict) else obs.depth)
        return depth.reshape(*depth.shape[:-3], FRAMES, HW)
    flat = np.asarray(obs)
    return flat[..., :FRAMES * HW].reshape(*flat.shape[:-1], FRAMES, HW)


def assert_follows(prev, nxt) -> None:
    """`nxt` is the observation one step after `prev`: its older frames are `prev`'s newer."""
    p, n = depth_frames(prev), depth_frames(nxt)
    np.testing.assert_array_equal(n[..., 1:, :], p[..., :-1, :])


def assert_fresh(obs) -> None:
    """A reset observation: only the newest frame is present (the older slots are 0)."""
    frames = depth_frames(obs)
    assert (frames[..., 1:, :] == 0).all() and (frames[..., 0, :] != 0).any()


def same_obs(a, b) -> bool:
    if isinstance(a, dict):
        return all(np.array_equal(a[k], b[k]) for k in a)
    return np.array_equal(a, b)


# ================================================================= CleanRL dqn.py

def cleanrl_make_env(env_id, seed, idx, capture_video, run_name):
    """cleanrl/dqn.py's `make_env` thunk (capture_video would add `render_mode="rgb_array"`
    and `RecordVideo`); `map="mini"` is the one argument the script would need added."""
    def thunk():
        env = gymnasium.make(env_id, map="mini")
        env = gymnasium.wrappers.RecordEpisodeStatistics(env)
        env.action_space.seed(seed)
        return env

    return thunk


def cleanrl_linear_schedule(start_e, end_e, duration, t):
    return max((end_e - start_e) / duration * t + start_e, end_e)


class LinearQ:
    """Stands in for cleanrl's `QNetwork`: sized by the same two space attributes."""

    def __init__(self, envs, rng: np.random.Generator):
        n_in = int(np.array(envs.single_observation_space.shape).prod())
        self.w = rng.normal(0.0, 0.01, (n_in, envs.single_action_space.n)).astype(np.float32)
        self.b = np.zeros(envs.single_action_space.n, np.float32)

    def __call__(self, x):
        # einsum, not BLAS: OpenBLAS's threads crawl on a loaded 2-core machine
        return np.einsum("bi,ia->ba", np.asarray(x, np.float32).reshape(len(x), -1),
                         self.w) + self.b

    def copy_from(self, other: LinearQ):
        self.w, self.b = other.w.copy(), other.b.copy()


class CleanRLReplay:
    """cleanrl_utils' ReplayBuffer, minimal: arrays shaped and typed by the spaces."""

    def __init__(self, size, observation_space, action_space, n_envs):
        self.obs = np.zeros((size, n_envs, *observation_space.shape), observation_space.dtype)
        self.next_obs = np.zeros_like(self.obs)
        self.actions = np.zeros((size, n_envs), action_space.dtype)
        self.rewards = np.zeros((size, n_envs), np.float32)
        self.dones = np.zeros((size, n_envs), np.float32)
        self.valid = np.zeros((size, n_envs), bool)
        self.size, self.pos, self.full = size, 0, False

    def add(self, obs, next_obs, actions, rewards, dones, valid):
        self.obs[self.pos], self.next_obs[self.pos] = obs, next_obs
        self.actions[self.pos], self.rewards[self.pos] = actions, rewards
        self.dones[self.pos], self.valid[self.pos] = dones, valid
        self.pos = (self.pos + 1) % self.size
        self.full = self.full or self.pos == 0

    def sample(self, batch, rng):
        rows, cols = np.nonzero(self.valid[: self.size if self.full else self.pos])
        pick = rng.integers(0, len(rows), batch)
        r, c = rows[pick], cols[pick]
        return (self.obs[r, c], self.actions[r, c], self.next_obs[r, c], self.dones[r, c],
                self.rewards[r, c])


def finished_episodes(infos) -> dict[int, tuple[float, int]]:
    """{env index: (return, length)} from RecordEpisodeStatistics: in SyncVectorEnv's
    SAME_STEP mode inside `infos["final_info"]`, otherwise at the top level (the vector
    wrapper, and every NEXT_STEP env)."""
    src = infos.get("final_info", {})
    if "episode" not in src:
        src = infos
    if "episode" not in src:
        return {}
    ep = src["episode"]
    return {int(i): (float(ep["r"][i]), int(ep["l"][i])) for i in np.flatnonzero(src["_episode"])}


class GymVectorChecks:
    """What the test checks at each `envs.step` of the CleanRL loop (not part of the script)."""

    def __init__(self, envs, same_step: bool, limit: int, vector_stats: bool):
        self.envs, self.same_step, self.limit = envs, same_step, limit
        # gymnasium <= 1.3's vector RecordEpisodeStatistics drops each later episode's
        # first step in SAME_STEP mode (Farama-Foundation/Gymnasium#1624)
        self.stats_skip_first = vector_stats and same_step
        n = envs.num_envs
        self.ret, self.len = np.zeros(n), np.zeros(n, int)
        self.first_reward, self.episode_index = np.zeros(n), np.zeros(n, int)
        self.autoreset = np.zeros(n, bool)
        self.episodes: list[tuple[float, int, bool]] = []  # (return, length, truncated)
        self.truncated_finals = 0

    def reset(self, obs):
        self.check_obs(obs)
        assert_fresh(obs)

    def check_obs(self, obs):
        space = self.envs.single_observation_space
        assert obs.shape == (self.envs.num_envs, *space.shape) and obs.dtype == space.dtype
        assert obs in self.envs.observation_space

    def step(self, obs, next_obs, rewards, terms, truncs, infos):
        n = self.envs.num_envs
        self.check_obs(next_obs)
        assert rewards.shape == terms.shape == truncs.shape == (n,)
        assert terms.dtype == truncs.dtype == np.bool_ and np.isfinite(rewards).all()
        done = terms | truncs
        eps = finished_episodes(infos)
        assert sorted(eps) == list(np.flatnonzero(done))
        # per-env info keys of WayFinderGymEnv (SyncVectorEnv's and the jitted env's alike);
        # in SAME_STEP mode the finished step's are in final_info
        assert "max_steps" in infos and "is_success" in infos
        finals = infos.get("final_info", {}) if self.same_step else infos
        for i in range(n):
            if self.autoreset[i]:  # NEXT_STEP: this step only reset env i
                assert rewards[i] == 0 and not done[i]
                assert_fresh(next_obs[i])
                assert not same_obs(next_obs[i], obs[i])
                continue
            if self.len[i] == 0:
                self.first_reward[i] = float(rewards[i])
            self.ret[i] += float(rewards[i])
            self.len[i] += 1
            if not done[i]:
                assert_follows(obs[i], next_obs[i])
                continue
            if self.same_step:  # the last observation comes apart; next_obs is the reset's
                assert infos["_final_obs"][i]
                final = infos["final_obs"][i]
                assert final in self.envs.single_observation_space
                assert_fresh(next_obs[i])
                assert not same_obs(final, next_obs[i])
            else:  # NEXT_STEP: next_obs is the last observation, the reset comes next step
                assert "final_obs" not in infos
                final = next_obs[i]
            assert_follows(obs[i], final)
            self.truncated_finals += int(truncs[i])
            r, length = eps[i]
            want_r, want_len = flown = self.ret[i], self.len[i]
            if self.stats_skip_first and self.episode_index[i] > 0 and length == want_len - 1:
                want_r, want_len = want_r - self.first_reward[i], want_len - 1
            assert length == want_len and 1 <= length <= self.limit
            assert np.isfinite(r) and r == pytest.approx(want_r, rel=1e-5, abs=1e-5)
            # the steps flown (the statistics may count one fewer, above)
            assert finals["_time"][i] and finals["time"][i] == flown[1]
            assert flown[1] <= finals["max_steps"][i]
            assert (flown[1] == finals["max_steps"][i]) == bool(truncs[i]) or terms[i]
            assert finals["is_success"][i] == terms[i]  # SB3's and CleanRL's success rate
            self.episodes.append((r, length, bool(truncs[i])))
            self.ret[i], self.len[i] = 0.0, 0
            self.episode_index[i] += 1
        self.autoreset = done if not self.same_step else np.zeros(n, bool)


def cleanrl_dqn(envs, seed: int, total_timesteps: int, checks: GymVectorChecks,
                stop_at: int | None = None, learning_starts=100, train_frequency=10,
                target_network_frequency=50, batch_size=32, gamma=0.99, lr=1e-3, buffer_size=1000):
    """cleanrl/dqn.py's main loop over `envs` (num_envs from the envs), ended after
    `stop_at` steps if given (the test's). Returns the trajectory (obs, actions, rewards,
    terminations, truncations) per step, the losses and the replay buffer."""
    py_rng, np_rng = random.Random(seed), np.random.default_rng(seed)
    assert isinstance(envs.single_action_space, gymnasium.spaces.Discrete), \
        "only discrete action space is supported"
    q_network, target_network = LinearQ(envs, np_rng), LinearQ(envs, np_rng)
    target_network.copy_from(q_network)
    rb = CleanRLReplay(buffer_size, envs.single_observation_space, envs.single_action_space,
                       envs.num_envs)
    same_step = envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    trajectory, losses = [], []

    obs, _ = envs.reset(seed=seed)
    checks.reset(obs)
    autoreset = np.zeros(envs.num_envs, bool)
    for global_step in range(total_timesteps if stop_at is None else stop_at):
        epsilon = cleanrl_linear_schedule(1, 0.05, 0.5 * total_timesteps, global_step)
        if py_rng.random() < epsilon:
            actions = np.array([envs.single_action_space.sample() for _ in range(envs.num_envs)])
        else:
            actions = np.argmax(q_network(obs), axis=1)

        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        checks.step(obs, next_obs, rewards, terminations, truncations, infos)
        trajectory.append((obs, actions, rewards, terminations, truncations))

        # the script's `real_next_obs`: the truncated episode's last observation; in
        # NEXT_STEP mode next_obs already is it and the following reset step is skipped
        real_next_obs = next_obs.copy()
        if same_step:
            for idx, trunc in enumerate(truncations):
                if trunc:
                    real_next_obs[idx] = infos["final_obs"][idx]
        rb.add(obs, real_next_obs, actions, rewards, terminations, ~autoreset)
        obs = next_obs
        if not same_step:
            autoreset = terminations | truncations

        if global_step > learning_starts:
            if global_step % train_frequency == 0:
                o, a, o2, d, r = rb.sample(batch_size, np_rng)
                td_target = r + gamma * target_network(o2).max(axis=1) * (1 - d)
                q = q_network(o)
                err = q[np.arange(batch_size), a] - td_target
                losses.append(float(np.mean(err ** 2)))
                grad = np.zeros_like(q)
                grad[np.arange(batch_size), a] = 2 * err / batch_size
                flat = o.reshape(batch_size, -1).astype(np.float32)
                q_network.w -= lr * np.einsum("bi,ba->ia", flat, grad)
                q_network.b -= lr * grad.sum(axis=0)
            if global_step % target_network_frequency == 0:
                target_network.copy_from(q_network)
    envs.close()
    return trajectory, losses, rb


def cleanrl_envs(kind: str, seed: int):
    """The vector env: the script's SyncVectorEnv of make_env thunks (num_envs 1, as the
    script asserts), or the jitted `make_vec` env under the vector RecordEpisodeStatistics."""
    builder, mode = kind.split("-", 1)
    autoreset = AutoresetMode.SAME_STEP if mode == "same-step" else AutoresetMode.NEXT_STEP
    if builder == "sync":  # the module-qualified id, as `--env-id` would take it
        envs = gymnasium.vector.SyncVectorEnv(
            [cleanrl_make_env(f"wayfinder_jax.gymnasium:{GYM_FLAT_ID}", seed + i, i, False,
                              "test") for i in range(1)], autoreset_mode=autoreset)
    else:
        extra = {"autoreset_mode": autoreset} if mode == "same-step" else {}
        envs = gymnasium.make_vec(GYM_FLAT_ID, num_envs=4,
                                  vectorization_mode="vector_entry_point", map="mini", **extra)
        envs = gymnasium.wrappers.vector.RecordEpisodeStatistics(envs)
        envs.single_action_space.seed(seed)  # what make_env does for each sub-env
    assert envs.metadata["autoreset_mode"] == autoreset
    return envs


def run_cleanrl(kind: str, seed: int, stop_at: int | None = None):
    envs = cleanrl_envs(kind, seed)
    checks = GymVectorChecks(envs, kind.endswith("same-step"),
                             gymnasium.spec(GYM_FLAT_ID).max_episode_steps,
                             vector_stats=kind.startswith("jitted"))
    return (envs, checks, *cleanrl_dqn(envs, seed, 300, checks, stop_at))


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["sync-same-step", "sync-next-step", "jitted-next-step",
                                  "jitted-same-step"])
def test_cleanrl_dqn(kind):
    envs, checks, trajectory, losses, rb = run_cleanrl(kind, 1)
    assert np.array(envs.single_observation_space.shape).prod() == FLAT
    assert envs.single_action_space.n == N_ACTIONS
    assert envs.single_observation_space.dtype == np.float32
    assert len(checks.episodes) > 0 and checks.truncated_finals > 0
    assert losses and np.isfinite(losses).all()
    # every stored transition that bootstraps (not terminated; truncations included) has
    # the observation that followed its own: never a reset's
    stored = rb.valid & (rb.dones == 0)
    assert stored.sum() > 250 and not rb.full
    assert_follows(rb.obs[stored], rb.next_obs[stored])
    # the same seed flies the same first steps; another seed does not
    n = 40
    again = run_cleanrl(kind, 1, stop_at=n)[2]
    for a, b in zip(trajectory[:n], again, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
    other = run_cleanrl(kind, 2, stop_at=1)[2]
    assert not np.array_equal(other[0][0], trajectory[0][0])


# ================================================================= PureJaxRL dqn.py

class TimeStep(NamedTuple):  # dqn.py's chex dataclass
    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    done: jax.Array


def flat_buffer(max_length, min_length, sample_batch_size, add_batch_size):
    """flashbax's `make_flat_buffer(..., add_sequences=False)`, minimal: one row per env,
    samples (first, second) pairs of consecutive steps; never wraps (sized for the test)."""
    rows = max_length // add_batch_size

    def init(timestep):
        exp = jax.tree_util.tree_map(
            lambda x: jnp.zeros((add_batch_size, rows, *jnp.shape(x)), jnp.asarray(x).dtype),
            timestep)
        return {"experience": exp, "count": jnp.int32(0)}

    def add(state, batch):
        exp = jax.tree_util.tree_map(lambda buf, x: buf.at[:, state["count"]].set(x),
                                     state["experience"], batch)
        return {"experience": exp, "count": state["count"] + 1}

    def can_sample(state):
        return (state["count"] >= 2) & (state["count"] * add_batch_size >= min_length)

    def sample(state, rng):
        k_row, k_t = jax.random.split(rng)
        row = jax.random.randint(k_row, (sample_batch_size,), 0, add_batch_size)
        t = jax.random.randint(k_t, (sample_batch_size,), 0, jnp.maximum(state["count"] - 1, 1))
        pick = lambda dt: jax.tree_util.tree_map(lambda b: b[row, t + dt], state["experience"])
        return {"first": pick(0), "second": pick(1)}

    return rows, init, add, can_sample, sample


def purejaxrl_dqn_make_train(config):
    """purejaxrl/dqn.py's `make_train`, with a linear Q-network, the buffer above, and the
    six-value step of gymnax 1.x's wrappers (`done = terminated | truncated`; the script
    unpacks five, as gymnax 0.x returned)."""
    config["NUM_UPDATES"] = config["TOTAL_TIMESTEPS"] // config["NUM_ENVS"]
    basic_env, env_params = gymnax.make(config["ENV_NAME"])
    env = GymnaxFlatten(basic_env)
    env = GymnaxLog(env)

    vmap_reset = lambda n_envs: lambda rng: jax.vmap(env.reset, in_axes=(0, None))(
        jax.random.split(rng, n_envs), env_params)
    vmap_step = lambda n_envs: lambda rng, env_state, action: jax.vmap(
        env.step, in_axes=(0, 0, 0, None))(jax.random.split(rng, n_envs), env_state, action,
                                           env_params)
    rows, buf_init, buf_add, buf_can_sample, buf_sample = flat_buffer(
        config["BUFFER_SIZE"], config["BUFFER_BATCH_SIZE"], config["BUFFER_BATCH_SIZE"],
        config["NUM_ENVS"])
    assert rows >= config["NUM_UPDATES"], "the test's buffer does not wrap"
    n_actions = env.action_space(env_params).n
    q_apply = lambda params, x: x @ params["w"] + params["b"]
    tx = optax.adam(learning_rate=config["LR"])

    def train(rng):
        rng, _rng = jax.random.split(rng)
        init_obs, env_state = vmap_reset(config["NUM_ENVS"])(_rng)

        rng = jax.random.PRNGKey(0)  # dqn.py's dummy rng, as there
        _action = basic_env.action_space().sample(rng)
        _, _env_state = env.reset(rng, env_params)
        _obs, _, _reward, _term, _trunc, _ = env.step(rng, _env_state, _action, env_params)
        buffer_state = buf_init(TimeStep(obs=_obs, action=_action, reward=_reward,
                                         done=_term | _trunc))

        rng, _rng = jax.random.split(rng)
        init_x = jnp.zeros(env.observation_space(env_params).shape)
        params = {"w": 0.01 * jax.random.normal(_rng, (init_x.size, n_actions)),
                  "b": jnp.zeros(n_actions)}
        train_state = {"params": params, "target": jax.tree_util.tree_map(jnp.copy, params),
                       "opt": tx.init(params), "timesteps": jnp.int32(0),
                       "n_updates": jnp.int32(0)}

        def eps_greedy_exploration(rng, q_vals, t):
            rng_a, rng_e = jax.random.split(rng)
            eps = jnp.clip((config["EPSILON_FINISH"] - config["EPSILON_START"])
                           / config["EPSILON_ANNEAL_TIME"] * t + config["EPSILON_START"],
                           config["EPSILON_FINISH"])
            greedy = jnp.argmax(q_vals, axis=-1)
            return jnp.where(jax.random.uniform(rng_e, greedy.shape) < eps,
                             jax.random.randint(rng_a, greedy.shape, 0, q_vals.shape[-1]),
                             greedy)

        def _update_step(runner_state, unused):
            train_state, buffer_state, env_state, last_obs, rng = runner_state
            rng, rng_a, rng_s = jax.random.split(rng, 3)
            q_vals = q_apply(train_state["params"], last_obs)
            action = eps_greedy_exploration(rng_a, q_vals, train_state["timesteps"])
            limit = env_state.env_state.max_steps  # the test's: each episode's own limit
            obs, env_state, reward, terminated, truncated, info = vmap_step(
                config["NUM_ENVS"])(rng_s, env_state, action)
            done = terminated | truncated
            train_state = {**train_state,
                           "timesteps": train_state["timesteps"] + config["NUM_ENVS"]}
            buffer_state = buf_add(buffer_state, TimeStep(obs=last_obs, action=action,
                                                          reward=reward, done=done))

            def _learn_phase(train_state, rng):
                batch = buf_sample(buffer_state, rng)
                first, second = batch["first"], batch["second"]
                q_next = jnp.max(q_apply(train_state["target"], second.obs), axis=-1)
                target = first.reward + (1 - first.done) * config["GAMMA"] * q_next

                def _loss_fn(params):
                    q = q_apply(params, first.obs)
                    chosen = jnp.take_along_axis(q, first.action[:, None], axis=-1)[:, 0]
                    return jnp.mean((chosen - target) ** 2)

                loss, grads = jax.value_and_grad(_loss_fn)(train_state["params"])
                updates, opt = tx.update(grads, train_state["opt"])
                return {**train_state, "params": optax.apply_updates(train_state["params"],
                                                                     updates),
                        "opt": opt, "n_updates": train_state["n_updates"] + 1}, loss

            rng, _rng = jax.random.split(rng)
            is_learn_time = (buf_can_sample(buffer_state)
                             & (train_state["timesteps"] > config["LEARNING_STARTS"])
                             & (train_state["timesteps"] % config["TRAINING_INTERVAL"] == 0))
            train_state, loss = jax.lax.cond(is_learn_time, _learn_phase,
                                             lambda ts, rng: (ts, jnp.array(0.0)),
                                             train_state, _rng)
            train_state = jax.lax.cond(
                train_state["timesteps"] % config["TARGET_UPDATE_INTERVAL"] == 0,
                lambda ts: {**ts, "target": optax.incremental_update(ts["params"], ts["target"],
                                                                     config["TAU"])},
                lambda ts: ts, train_state)

            metrics = {"timesteps": train_state["timesteps"],
                       "updates": train_state["n_updates"], "loss": loss.mean(),
                       "returns": info["returned_episode_returns"].mean(),
                       # the test's: the step itself
                       "step": (last_obs, action, obs, reward, terminated, truncated, limit,
                                info)}
            return (train_state, buffer_state, env_state, obs, rng), metrics

        rng, _rng = jax.random.split(rng)
        runner_state = (train_state, buffer_state, env_state, init_obs, _rng)
        runner_state, metrics = jax.lax.scan(_update_step, runner_state, None,
                                             config["NUM_UPDATES"])
        return {"runner_state": runner_state, "metrics": metrics}

    return train


def assert_gymnax_rollout(last_obs, action, obs, reward, term, trunc, limit, info,
                          timestep_key: str | None = None):
    """Checks of a (steps, envs, ...) gymnax rollout of the flat env under LogWrapper."""
    steps, n = reward.shape
    done = term | trunc
    assert obs.shape == last_obs.shape == (steps, n, FLAT) and obs.dtype == np.float32
    assert ((obs >= 0) & (obs <= 1)).all() and np.isfinite(reward).all()
    assert action.shape == (steps, n) and ((action >= 0) & (action < N_ACTIONS)).all()
    np.testing.assert_array_equal(obs[:-1], last_obs[1:])  # the carried observation
    np.testing.assert_array_equal(info["returned_episode"], done)
    assert trunc.sum() > 0 and not (term & trunc).any()
    # the episode statistics agree with the rewards, within each episode's limit
    ret, length = np.zeros(n), np.zeros(n, int)
    for t in range(steps):
        ret += reward[t]
        length += 1
        for i in np.flatnonzero(done[t]):
            assert info["returned_episode_lengths"][t, i] == length[i] <= limit[t, i]
            assert (length[i] == limit[t, i]) == bool(trunc[t, i]) or term[t, i]
            assert info["returned_episode_returns"][t, i] == pytest.approx(ret[i], rel=1e-4,
                                                                           abs=1e-4)
        ret[done[t]], length[done[t]] = 0.0, 0
    assert np.isfinite(info["returned_episode_returns"]).all()
    # the finished episode's last observation is in info; the returned one is the reset's
    final = info["final_observation"]
    np.testing.assert_array_equal(final[~done], obs[~done])
    assert_follows(last_obs, final)
    assert_fresh(obs[done])
    assert all(not np.array_equal(f, o) for f, o in zip(final[trunc], obs[trunc], strict=True))
    if timestep_key:  # PureJaxRL's own LogWrapper counts every step, never reset
        np.testing.assert_array_equal(info[timestep_key],
                                      np.broadcast_to(np.arange(1, steps + 1)[:, None], (steps, n)))


DQN_CONFIG = {
    "NUM_ENVS": 4, "BUFFER_SIZE": 4 * 64, "BUFFER_BATCH_SIZE": 32, "TOTAL_TIMESTEPS": 4 * 64,
    "EPSILON_START": 1.0, "EPSILON_FINISH": 0.05, "EPSILON_ANNEAL_TIME": 128,
    "TARGET_UPDATE_INTERVAL": 40, "LR": 2.5e-4, "LEARNING_STARTS": 64,
    "TRAINING_INTERVAL": 8, "GAMMA": 0.99, "TAU": 1.0, "ENV_NAME": GYMNAX_ID, "SEED": 0,
    "NUM_SEEDS": 2,
}


@pytest.mark.slow  # 9-25 s on 2 loaded cores, nearly all of it compiling
def test_purejaxrl_dqn():
    config = dict(DQN_CONFIG)
    basic_env, env_params = gymnax.make(config["ENV_NAME"])
    space = basic_env.observation_space(env_params)  # the default is the flat Box
    assert isinstance(space, gymnax_spaces.Box) and space.shape == (FLAT,)
    assert space.dtype == jnp.float32
    assert GymnaxFlatten(basic_env).observation_space(env_params).shape == (FLAT,)
    assert basic_env.action_space().n == N_ACTIONS  # dqn.py calls it without params

    rngs = jax.random.split(jax.random.PRNGKey(config["SEED"]), config["NUM_SEEDS"])
    train_vjit = jax.jit(jax.vmap(purejaxrl_dqn_make_train(config)))
    outs = jax.block_until_ready(train_vjit(rngs))
    metrics = jax.tree_util.tree_map(np.asarray, outs["metrics"])
    steps = config["NUM_UPDATES"]
    assert metrics["timesteps"].shape == (2, steps)
    np.testing.assert_array_equal(metrics["timesteps"][0], 4 * np.arange(1, steps + 1))
    assert metrics["updates"][:, -1].min() > 0 and np.isfinite(metrics["loss"]).all()
    assert np.isfinite(metrics["returns"]).all()
    for seed in range(2):
        step = jax.tree_util.tree_map(lambda x, s=seed: x[s], metrics["step"])
        assert_gymnax_rollout(*step)
        assert step[-1]["returned_episode_valid"][-1].all()
    # the seeds differ (here only through the first resets: dqn.py's dummy rng), and the
    # same seeds fly the same again
    assert not np.array_equal(metrics["step"][0][0, 0], metrics["step"][0][1, 0])
    again = jax.tree_util.tree_map(np.asarray, train_vjit(rngs)["metrics"])
    jax.tree_util.tree_map(np.testing.assert_array_equal, again, metrics)


# ================================================================= PureJaxRL ppo.py

class PJGymnaxWrapper:
    """purejaxrl/wrappers.py's base: attributes fall through to the wrapped env."""

    def __init__(self, env):
        self._env = env

    def __getattr__(self, name):
        return getattr(self._env, name)


class PJFlattenObservationWrapper(PJGymnaxWrapper):
    """purejaxrl/wrappers.py's: a Box space only, obs reshaped to one axis (5-value step)."""

    def observation_space(self, params):
        inner = self._env.observation_space(params)
        assert isinstance(inner, gymnax_spaces.Box), "Only Box spaces are supported for now."
        return gymnax_spaces.Box(low=inner.low, high=inner.high,
                                 shape=(int(np.prod(inner.shape)),), dtype=inner.dtype)

    @partial(jax.jit, static_argnums=(0,))
    def reset(self, key, params=None):
        obs, state = self._env.reset(key, params)
        return jnp.reshape(obs, (-1,)), state

    @partial(jax.jit, static_argnums=(0,))
    def step(self, key, state, action, params=None):
        obs, state, reward, done, info = self._env.step(key, state, action, params)
        return jnp.reshape(obs, (-1,)), state, reward, done, info


class PJLogEnvState(NamedTuple):
    env_state: object
    episode_returns: jax.Array
    episode_lengths: jax.Array
    returned_episode_returns: jax.Array
    returned_episode_lengths: jax.Array
    timestep: jax.Array


class PJLogWrapper(PJGymnaxWrapper):
    """purejaxrl/wrappers.py's LogWrapper: its state starts at python zeros, and `info` gets
    returned_episode_returns / _lengths, timestep and returned_episode."""

    @partial(jax.jit, static_argnums=(0,))
    def reset(self, key, params=None):
        obs, env_state = self._env.reset(key, params)
        return obs, PJLogEnvState(env_state, 0, 0, 0, 0, 0)

    @partial(jax.jit, static_argnums=(0,))
    def step(self, key, state, action, params=None):
        obs, env_state, reward, done, info = self._env.step(key, state.env_state, action,
                                                            params)
        ret, length = state.episode_returns + reward, state.episode_lengths + 1
        keep = 1 - done
        state = PJLogEnvState(
            env_state=env_state, episode_returns=ret * keep, episode_lengths=length * keep,
            returned_episode_returns=state.returned_episode_returns * keep + ret * done,
            returned_episode_lengths=state.returned_episode_lengths * keep + length * done,
            timestep=state.timestep + 1)
        info["returned_episode_returns"] = state.returned_episode_returns
        info["returned_episode_lengths"] = state.returned_episode_lengths
        info["timestep"] = state.timestep
        info["returned_episode"] = done
        return obs, state, reward, done, info


class Transition(NamedTuple):  # ppo.py's, plus the test's pre-step limit
    done: jax.Array
    action: jax.Array
    value: jax.Array
    reward: jax.Array
    log_prob: jax.Array
    obs: jax.Array
    info: dict
    limit: jax.Array


def purejaxrl_ppo_make_train(config):
    """purejaxrl/ppo.py's `make_train` with a linear actor-critic (`jax.random.categorical`
    for distrax's Categorical) over PureJaxRL's own wrappers; gymnax 1.x's
    `LegacyStepAPIWrapper` gives them the five-value step they unpack."""
    config["NUM_UPDATES"] = config["TOTAL_TIMESTEPS"] // config["NUM_STEPS"] // config["NUM_ENVS"]
    config["MINIBATCH_SIZE"] = config["NUM_ENVS"] * config["NUM_STEPS"] // config["NUM_MINIBATCHES"]
    env, env_params = gymnax.make(config["ENV_NAME"])
    env = PJFlattenObservationWrapper(LegacyStepAPIWrapper(env))
    env = PJLogWrapper(env)

    def network_apply(params, x):
        return x @ params["pi"] + params["pi_b"], x @ params["v"] + params["v_b"]

    def log_prob_of(logits, action):
        return jnp.take_along_axis(jax.nn.log_softmax(logits), action[..., None], -1)[..., 0]

    def linear_schedule(count):
        frac = 1.0 - (count // (config["NUM_MINIBATCHES"] * config["UPDATE_EPOCHS"])) \
            / config["NUM_UPDATES"]
        return config["LR"] * frac

    def train(rng):
        n_actions = env.action_space(env_params).n
        rng, _rng = jax.random.split(rng)
        init_x = jnp.zeros(env.observation_space(env_params).shape)
        params = {"pi": 0.01 * jax.random.normal(_rng, (init_x.size, n_actions)),
                  "pi_b": jnp.zeros(n_actions), "v": jnp.zeros(init_x.size), "v_b": jnp.zeros(())}
        tx = optax.chain(optax.clip_by_global_norm(config["MAX_GRAD_NORM"]),
                         optax.adam(learning_rate=linear_schedule, eps=1e-5))
        train_state = (params, tx.init(params))

        rng, _rng = jax.random.split(rng)
        reset_rng = jax.random.split(_rng, config["NUM_ENVS"])
        obsv, env_state = jax.vmap(env.reset, in_axes=(0, None))(reset_rng, env_params)

        def _update_step(runner_state, unused):
            def _env_step(runner_state, unused):
                train_state, env_state, last_obs, rng = runner_state
                rng, _rng = jax.random.split(rng)
                logits, value = network_apply(train_state[0], last_obs)
                action = jax.random.categorical(_rng, logits)
                log_prob = log_prob_of(logits, action)
                rng, _rng = jax.random.split(rng)
                rng_step = jax.random.split(_rng, config["NUM_ENVS"])
                limit = env_state.env_state.max_steps
                obsv, env_state, reward, done, info = jax.vmap(
                    env.step, in_axes=(0, 0, 0, None))(rng_step, env_state, action, env_params)
                transition = Transition(done, action, value, reward, log_prob, last_obs, info,
                                        limit)
                return (train_state, env_state, obsv, rng), transition

            runner_state, traj_batch = jax.lax.scan(_env_step, runner_state, None,
                                                    config["NUM_STEPS"])
            train_state, env_state, last_obs, rng = runner_state
            _, last_val = network_apply(train_state[0], last_obs)

            def _get_advantages(gae_and_next_value, transition):
                gae, next_value = gae_and_next_value
                done, value, reward = transition.done, transition.value, transition.reward
                delta = reward + config["GAMMA"] * next_value * (1 - done) - value
                gae = delta + config["GAMMA"] * config["GAE_LAMBDA"] * (1 - done) * gae
                return (gae, value), gae

            _, advantages = jax.lax.scan(_get_advantages, (jnp.zeros_like(last_val), last_val),
                                         traj_batch, reverse=True, unroll=16)
            targets = advantages + traj_batch.value

            def _update_epoch(update_state, unused):
                def _update_minbatch(train_state, batch_info):
                    traj, gae, targets = batch_info

                    def _loss_fn(params):
                        logits, value = network_apply(params, traj.obs)
                        log_prob = log_prob_of(logits, traj.action)
                        value_clipped = traj.value + (value - traj.value).clip(
                            -config["CLIP_EPS"], config["CLIP_EPS"])
                        value_loss = 0.5 * jnp.maximum(jnp.square(value - targets),
                                                       jnp.square(value_clipped - targets)).mean()
                        ratio = jnp.exp(log_prob - traj.log_prob)
                        g = (gae - gae.mean()) / (gae.std() + 1e-8)
                        loss_actor = -jnp.minimum(
                            ratio * g,
                            jnp.clip(ratio, 1 - config["CLIP_EPS"], 1 + config["CLIP_EPS"]) * g,
                        ).mean()
                        p = jax.nn.softmax(logits)
                        entropy = -(p * jax.nn.log_softmax(logits)).sum(-1).mean()
                        total = (loss_actor + config["VF_COEF"] * value_loss
                                 - config["ENT_COEF"] * entropy)
                        return total, (value_loss, loss_actor, entropy)

                    params, opt = train_state
                    total_loss, grads = jax.value_and_grad(_loss_fn, has_aux=True)(params)
                    updates, opt = tx.update(grads, opt, params)
                    return (optax.apply_updates(params, updates), opt), total_loss

                train_state, traj_batch, advantages, targets, rng = update_state
                rng, _rng = jax.random.split(rng)
                batch_size = config["MINIBATCH_SIZE"] * config["NUM_MINIBATCHES"]
                assert batch_size == config["NUM_STEPS"] * config["NUM_ENVS"], \
                    "batch size must be equal to number of steps * number of envs"
                permutation = jax.random.permutation(_rng, batch_size)
                batch = jax.tree_util.tree_map(
                    lambda x: x.reshape((batch_size, *x.shape[2:])),
                    (traj_batch, advantages, targets))
                shuffled = jax.tree_util.tree_map(lambda x: jnp.take(x, permutation, axis=0),
                                                  batch)
                minibatches = jax.tree_util.tree_map(
                    lambda x: jnp.reshape(x, [config["NUM_MINIBATCHES"], -1, *x.shape[1:]]),
                    shuffled)
                train_state, total_loss = jax.lax.scan(_update_minbatch, train_state,
                                                       minibatches)
                return (train_state, traj_batch, advantages, targets, rng), total_loss

            update_state = (train_state, traj_batch, advantages, targets, rng)
            update_state, loss_info = jax.lax.scan(_update_epoch, update_state, None,
                                                   config["UPDATE_EPOCHS"])
            train_state, rng = update_state[0], update_state[-1]
            metric = {"traj": traj_batch, "loss": loss_info}
            return (train_state, env_state, last_obs, rng), metric

        rng, _rng = jax.random.split(rng)
        runner_state = (train_state, env_state, obsv, _rng)
        runner_state, metric = jax.lax.scan(_update_step, runner_state, None,
                                            config["NUM_UPDATES"])
        return {"runner_state": runner_state, "metrics": metric}

    return train


PPO_CONFIG = {
    "LR": 2.5e-4, "NUM_ENVS": 4, "NUM_STEPS": 32, "TOTAL_TIMESTEPS": 4 * 32 * 3,
    "UPDATE_EPOCHS": 2, "NUM_MINIBATCHES": 2, "GAMMA": 0.99, "GAE_LAMBDA": 0.95,
    "CLIP_EPS": 0.2, "ENT_COEF": 0.01, "VF_COEF": 0.5, "MAX_GRAD_NORM": 0.5,
    "ENV_NAME": GYMNAX_ID, "ANNEAL_LR": True,
}


@pytest.mark.slow  # 11-27 s on 2 loaded cores, nearly all of it compiling
def test_purejaxrl_ppo():
    config = dict(PPO_CONFIG)
    # the Box assertion: the default (flat) passes, the Dict modes are refused as there
    env = PJFlattenObservationWrapper(LegacyStepAPIWrapper(gymnax.make(GYMNAX_ID)[0]))
    assert env.observation_space(env.default_params).shape == (FLAT,)
    for mode in ("dict", "structured"):
        dict_env, dict_params = gymnax.make(GYMNAX_ID, obs_mode=mode)
        with pytest.raises(AssertionError, match="Only Box spaces"):
            PJFlattenObservationWrapper(dict_env).observation_space(dict_params)

    train_jit = jax.jit(purejaxrl_ppo_make_train(config))
    out = jax.block_until_ready(train_jit(jax.random.PRNGKey(30)))
    metric = jax.tree_util.tree_map(np.asarray, out["metrics"])
    traj = metric["traj"]
    updates, steps, n = traj.reward.shape
    assert (updates, steps, n) == (3, 32, 4) and np.isfinite(metric["loss"][0]).all()
    flat = jax.tree_util.tree_map(lambda x: x.reshape(updates * steps, *x.shape[2:]), traj)
    info = flat.info
    # ppo.py's DEBUG callback: returns and global steps of the finished episodes
    return_values = info["returned_episode_returns"][info["returned_episode"]]
    timesteps = info["timestep"][info["returned_episode"]] * config["NUM_ENVS"]
    assert len(return_values) > 0 and np.isfinite(return_values).all()
    assert timesteps.min() >= config["NUM_ENVS"] and timesteps.max() <= updates * steps * n
    next_obs = np.concatenate([flat.obs[1:], np.asarray(out["runner_state"][2])[None]])
    assert_gymnax_rollout(flat.obs, flat.action, next_obs, flat.reward, info["terminated"],
                          info["truncated"], flat.limit, info, timestep_key="timestep")
    np.testing.assert_array_equal(flat.done, info["terminated"] | info["truncated"])
    # the same key trains the same; another key flies other episodes
    again = jax.tree_util.tree_map(np.asarray, train_jit(jax.random.PRNGKey(30))["metrics"])
    jax.tree_util.tree_map(np.testing.assert_array_equal, again, metric)
    other = np.asarray(train_jit(jax.random.PRNGKey(31))["metrics"]["traj"].obs[0, 0])
    assert not np.array_equal(other, traj.obs[0, 0])


# ================================================================= Stable-Baselines3

@pytest.fixture(scope="module")
def sb3():
    sb3 = pytest.importorskip("stable_baselines3",
                              reason="SB3 (and torch) come with the test extra's sb3 part")
    import torch

    torch.set_num_threads(1)
    return sb3


def index(obs, i):
    return {k: v[i] for k, v in obs.items()} if isinstance(obs, dict) else obs[i]


def sb3_vec_env(env_id, seed=0, n_envs=2):
    from stable_baselines3.common.env_util import make_vec_env

    return make_vec_env(env_id, n_envs=n_envs, seed=seed, env_kwargs={"map": "mini"})


@pytest.mark.parametrize("env_id", [GYM_ID, GYM_FLAT_ID])
def test_sb3_check_env_and_vec_env_infos(sb3, env_id):
    import warnings

    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gymnasium.make(env_id, map="mini"), warn=True)

    def rollout(seed, steps):
        vec_env = sb3_vec_env(env_id, seed)
        rng = np.random.default_rng(seed)
        obs = vec_env.reset()
        out, episodes, ret, length = [obs], [], np.zeros(2), np.zeros(2, int)
        for _ in range(steps):
            actions = rng.integers(0, N_ACTIONS, 2)
            new_obs, rewards, dones, infos = vec_env.step(actions)
            assert all(index(new_obs, i) in vec_env.observation_space for i in range(2))
            ret += rewards
            length += 1
            for i in range(2):
                if not dones[i]:
                    assert_follows(index(obs, i), index(new_obs, i))
                    continue
                final = infos[i]["terminal_observation"]  # DummyVecEnv keeps the last obs
                assert final in vec_env.observation_space
                assert_follows(index(obs, i), final)
                assert_fresh(index(new_obs, i))
                assert not same_obs(final, index(new_obs, i))
                ep = infos[i]["episode"]  # Monitor's r, l, t
                assert ep["l"] == length[i] == infos[i]["time"] <= infos[i]["max_steps"]
                assert ep["r"] == pytest.approx(ret[i], rel=1e-5, abs=1e-4)
                if infos[i]["TimeLimit.truncated"] or ep["l"] < infos[i]["max_steps"]:
                    assert infos[i]["TimeLimit.truncated"] == (ep["l"] == infos[i]["max_steps"])
                episodes.append((ep["r"], ep["l"], infos[i]["TimeLimit.truncated"]))
                ret[i], length[i] = 0.0, 0
            obs = new_obs
            out.append(obs)
        vec_env.close()
        return out, episodes

    out, episodes = rollout(0, 60)
    assert episodes and any(trunc for _, _, trunc in episodes)
    again, _ = rollout(0, 30)
    assert all(same_obs(a, b) for a, b in zip(out[:31], again, strict=True))
    other, _ = rollout(1, 1)
    assert not same_obs(other[0], out[0])


@pytest.mark.slow
@pytest.mark.parametrize("policy, env_id", [("MultiInputPolicy", GYM_ID),
                                            ("MlpPolicy", GYM_FLAT_ID)])
def test_sb3_dqn_learns_a_few_hundred_steps(sb3, policy, env_id):
    vec_env = sb3_vec_env(env_id)
    model = sb3.DQN(policy, vec_env, learning_starts=64, buffer_size=1000, batch_size=32,
                    train_freq=4, target_update_interval=100, seed=0, device="cpu",
                    policy_kwargs={"net_arch": [32]})
    model.learn(total_timesteps=300)
    assert model.num_timesteps >= 300 and model._n_updates > 0
    limit = gymnasium.spec(env_id).max_episode_steps
    assert len(model.ep_info_buffer) > 0
    for ep in model.ep_info_buffer:
        assert np.isfinite(ep["r"]) and 1 <= ep["l"] <= limit
    # the replay buffer holds each finished episode's last observation as next_obs, and
    # the truncations as timeouts (SB3 bootstraps from those)
    rb = model.replay_buffer
    pos = rb.buffer_size if rb.full else rb.pos
    assert rb.timeouts[:pos].any()
    if isinstance(rb.observations, dict):
        assert_follows({"depth": rb.observations["depth"][:pos]},
                       {"depth": rb.next_observations["depth"][:pos]})
    else:
        assert_follows(rb.observations[:pos], rb.next_observations[:pos])
    actions, _ = model.predict(vec_env.reset(), deterministic=True)
    assert actions.shape == (2,) and ((actions >= 0) & (actions < N_ACTIONS)).all()
    vec_env.close()
