"""gymnax 1.x: `gymnax.make`, the step contract, spaces, every wrapper, a PureJaxRL rollout."""

from __future__ import annotations

import gymnax  # the test extra installs it
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnax import wrappers

import wayfinder_jax.gymnax  # noqa: F401  (registers WayFinder-<map>)
from wayfinder_jax import WayFinderEnv, make_paths
from wayfinder_jax.base.config import ROTATE_CW, STRAFE_RIGHT
from wayfinder_jax.envs.env import (
    depth_to_float,
    flat_observation,
    observe_history,
    reset_to,
    start_state,
)
from wayfinder_jax.paths.pathset import sample_path

HW = 36 * 64
FLAT = 3 * HW + 12


@pytest.fixture(scope="module")
def params(mini_grid):
    records = make_paths("mini", "all", 6, levels=range(2, 7), seed=1, show_progress=False)
    return WayFinderEnv.make_params(mini_grid, records.to_pathset(mini_grid))


@pytest.fixture(scope="module")
def flat_env(params):
    return WayFinderEnv(params, obs_mode="flat")


def test_make_registers_every_reference_map():
    ids = [i for i in gymnax.registered_envs if i.startswith("WayFinder-")]
    assert sorted(ids) == ["WayFinder-blocks", "WayFinder-city", "WayFinder-coastline",
                           "WayFinder-mini", "WayFinder-neighborhood",
                           "WayFinder-neighborhood-s101", "WayFinder-neighborhood-s102",
                           "WayFinder-neighborhood-s103", "WayFinder-neighborhood-s104",
                           "WayFinder-neighborhood-s105", "WayFinder-neighborhood-s106",
                           "WayFinder-neighborhood-s107", "WayFinder-neighborhood-s108",
                           "WayFinder-neighborhood-s24"]
    env, env_params = gymnax.make("WayFinder-mini")
    assert env.name == "WayFinder-mini" and env_params is env.default_params
    assert env_params.depth.shape == (6384, 36, 64) and env_params.depth.dtype == jnp.uint8
    key = jax.random.PRNGKey(3)
    obs, state = env.reset(key)  # params default to the held ones
    start, goal, limit = sample_path(key, env_params.paths, 4.0)  # drawn as before
    assert int(state.state) == int(start) and int(state.max_steps) == int(limit)
    # arrays by default, like every gymnax env: depth / 255 then the vector
    want = reset_to(env_params, start, goal, limit)[0]
    assert obs.shape == (FLAT,) and obs.dtype == jnp.float32
    np.testing.assert_array_equal(obs[:-12], np.ravel(jax.jit(depth_to_float)(want.depth)))
    structured, _ = gymnax.make("WayFinder-mini", obs_mode="structured")
    np.testing.assert_array_equal(structured.reset(key)[0].depth, want.depth)
    with pytest.raises(ValueError, match="WayFinder-nowhere is not in registered"):
        gymnax.make("WayFinder-nowhere")


def test_step_contract_split_key_and_final_observation(mini_grid, params):
    env = WayFinderEnv(params)
    start = mini_grid.state_of(-9, 3, 90)
    _, state = reset_to(params, start, (10.0, -1.0), 1)  # truncates on the first step
    key = jax.random.PRNGKey(7)
    obs, new, reward, term, trunc, info = env.step(key, state, ROTATE_CW, params)
    assert bool(trunc) and not bool(term) and bool(info["truncated"])
    assert not bool(info["terminated"]) and not bool(info["reached_target"])
    # the reset draws with the second half of the split key, not the whole key
    s_reset, _, limit = sample_path(jax.random.split(key)[1], params.paths, 4.0)
    assert int(new.state) == int(s_reset) and int(new.time) == 0
    assert int(new.max_steps) == int(limit)
    np.testing.assert_array_equal(obs.depth[0], mini_grid.depth[int(s_reset)])
    assert int(obs.depth[1:].sum()) == 0
    # final_observation is the truncated episode's last: the rotated frame, then the start
    final = info["final_observation"]
    raw_obs, raw_state, raw_reward, raw_term, raw_info = env.step_env(key, state, 0, params)
    assert len(env.step_env(key, state, 0, params)) == 5
    np.testing.assert_array_equal(final.depth, raw_obs.depth)
    np.testing.assert_array_equal(final.depth[1], mini_grid.depth[start])
    assert float(reward) == float(raw_reward) and bool(raw_term) == bool(term)
    assert bool(env.is_truncated(raw_state, params)) and float(env.discount(raw_state,
                                                                            params)) == 1.0
    # an episode that goes on: obs == final_observation
    _, state = reset_to(params, start, (10.0, -1.0), 50)
    obs, _, _, _, trunc, info = env.step(key, state, ROTATE_CW, params)
    assert not bool(trunc)
    np.testing.assert_array_equal(obs.depth, info["final_observation"].depth)


def test_spaces_describe_observations(params, flat_env):
    key = jax.random.PRNGKey(0)
    for env in (WayFinderEnv(params), WayFinderEnv(params, depth_dtype="float32"), flat_env):
        space = env.observation_space(params)
        obs, state = env.reset(key, params)
        assert bool(space.contains(obs))
        leaves = [(obs.depth, space.spaces["depth"]), (obs.vector, space.spaces["vector"])] \
            if env.obs_mode == "structured" else [(obs, space)]
        for value, box in leaves:
            assert value.shape == box.shape and value.dtype == box.dtype
    assert flat_env.observation_space(params).shape == (FLAT,)
    assert WayFinderEnv(params).observation_space().spaces["depth"].high == 255
    assert flat_env.action_space().n == 20
    obs, _ = flat_env.reset(key)
    structured, _ = WayFinderEnv(params).reset(key)
    np.testing.assert_array_equal(obs, jax.jit(flat_observation)(structured))  # both jitted


@pytest.mark.slow
def test_every_wrapper_runs_unchanged(params, flat_env):
    key = jax.random.PRNGKey(1)
    # LogWrapper: the returned return is the sum of the episode's rewards
    log = wrappers.LogWrapper(WayFinderEnv(params))
    obs, state = log.reset(key, params)
    total, returned = 0.0, None
    for i in range(40):
        obs, state, reward, term, trunc, info = log.step(jax.random.PRNGKey(i), state, 17,
                                                         params)
        total += float(reward)
        if bool(info["returned_episode"]):
            returned = float(info["returned_episode_returns"])
            break
    assert returned is not None and returned == pytest.approx(total, rel=1e-6)
    # FlattenObservationWrapper on the flat mode: arrays all the way
    flat = wrappers.FlattenObservationWrapper(flat_env)
    obs, state = flat.reset(key, params)
    obs, state, *_, info = flat.step(key, state, 3, params)
    assert obs.shape == (FLAT,) and info["final_observation"].shape == (FLAT,)
    assert flat.observation_space(params).shape == (FLAT,)
    # StickyActionWrapper with probability 1 repeats the previous action (0 after a reset)
    sticky = wrappers.StickyActionWrapper(flat_env, sticky_action_prob=1.0)
    obs, sstate = sticky.reset(key, params)
    _, sstate, *_ = sticky.step(key, sstate, 17, params)
    assert int(sstate.last_action) == 0
    _, plain = flat_env.reset(key, params)
    moved, *_ = WayFinderEnv.transition(plain, ROTATE_CW, params)
    assert int(sstate.env_state.state) == int(moved.state)
    # GymnaxToDmEnvWrapper: discount 1 - terminated
    dm = wrappers.GymnaxToDmEnvWrapper(WayFinderEnv(params))
    ts = dm.step(key, dm.reset(key, params), 3, params)
    assert float(ts.discount) == 1.0 and ts.observation.depth.dtype == jnp.uint8
    # Gymnasium wrappers (typed keys), and the five-value legacy API
    gym_env = wrappers.GymnaxToGymWrapper(flat_env, seed=0)
    obs, _ = gym_env.reset(seed=0)
    assert gym_env.observation_space.contains(np.asarray(obs))
    obs, reward, term, trunc, info = gym_env.step(STRAFE_RIGHT[4])
    assert np.asarray(obs).shape == (FLAT,) and "final_observation" in info
    vec = wrappers.GymnaxToVectorGymWrapper(flat_env, num_envs=4, seed=0)
    obs, _ = vec.reset(seed=0)
    obs, reward, term, trunc, info = vec.step(jnp.arange(4))
    assert obs.shape == (4, FLAT) and reward.shape == (4,)
    # what GymnaxToGymWrapper returns lies in the space it reports, in both array modes
    for mode in ("flat", "dict"):
        gym_env = wrappers.GymnaxToGymWrapper(WayFinderEnv(params, obs_mode=mode), seed=0)
        obs, _ = gym_env.reset(seed=0)
        obs = jax.tree.map(np.asarray, obs)
        assert gym_env.observation_space.contains(obs), mode
        obs = jax.tree.map(np.asarray, gym_env.step(STRAFE_RIGHT[4])[0])
        assert gym_env.observation_space.contains(obs), mode
    legacy = wrappers.LegacyStepAPIWrapper(WayFinderEnv(params))
    _, state = reset_to(params, 5, (10.0, -1.0), 1)
    out = legacy.step(key, state, 0, params)
    assert len(out) == 5 and bool(out[3]) and bool(out[4]["truncated"])


@pytest.mark.slow
def test_purejaxrl_rollout(params, flat_env):
    """LogWrapper(FlattenObservationWrapper(flat env)), `lax.scan` over `vmap(env.step)`."""
    env = wrappers.LogWrapper(wrappers.FlattenObservationWrapper(flat_env))
    n, steps = 16, 60

    @jax.jit
    def rollout(key):
        _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, n), params)

        def body(state, k):
            k_act, k_step = jax.random.split(k)
            action = jax.random.randint(k_act, (n,), 0, 20)
            obs, nxt, reward, term, trunc, info = jax.vmap(
                env.step, in_axes=(0, 0, 0, None))(jax.random.split(k_step, n), state,
                                                   action, params)
            pre = jax.vmap(WayFinderEnv.transition, in_axes=(0, 0, None))(
                state.env_state, action, params)[0]
            want_final = jax.vmap(flat_observation)(jax.vmap(
                observe_history, in_axes=(None, 0, 0))(params, pre.history, pre.target))
            return nxt, (obs, info, term, trunc, state.env_state.max_steps, nxt.env_state.time,
                         want_final)

        return jax.lax.scan(body, state, jax.random.split(key, steps))[1]

    obs, info, term, trunc, limit, time, want_final = jax.tree_util.tree_map(
        np.asarray, rollout(jax.random.PRNGKey(0)))
    done = term | trunc
    assert trunc.sum() > 0 and obs.shape == (steps, n, FLAT) and obs.dtype == np.float32
    np.testing.assert_array_equal(info["final_observation"], want_final)
    np.testing.assert_array_equal(obs[~done], info["final_observation"][~done])
    # after a reset: time 0 and only the newest frame present; truncation at the path's limit
    assert (time[done] == 0).all() and (obs[done][:, HW:3 * HW] == 0).all()
    np.testing.assert_array_equal(info["returned_episode_lengths"][trunc], limit[trunc])
    assert (info["returned_episode"] == done).all()


def test_start_state_matches_reset_to(params):
    obs, state = reset_to(params, 5, (1.0, 2.0), 9)
    np.testing.assert_array_equal(np.asarray(start_state(5, (1.0, 2.0), 9).history),
                                  np.asarray(state.history))


@pytest.mark.slow
def test_import_wayfinder_registers_without_importing_gymnax():
    import subprocess
    import sys

    code = ("import sys, wayfinder_jax; before = 'gymnax' in sys.modules; import gymnax; "
            "print(before, 'WayFinder-mini' in gymnax.registered_envs)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["False", "True"]


def test_max_steps_in_episode_is_the_longest_limit_and_caps_reset_when_lowered(params):
    """gymnax's field: the longest limit a reset draws (ceil(4 x the longest optimal count),
    so by default it cuts nothing); lowered, it caps the limits `reset` draws."""
    longest = int(np.ceil(4.0 * int(np.max(np.asarray(params.paths.optimal)))))
    assert params.max_steps_in_episode == longest == 24  # levels 2-6 on mini
    capped, env = params.replace(max_steps_in_episode=3), WayFinderEnv(params)
    keys = jax.random.split(jax.random.PRNGKey(1), 8)
    assert max(int(env.reset(k, capped)[1].max_steps) for k in keys) == 3
    assert max(int(env.reset(k)[1].max_steps) for k in keys) > 3


@pytest.mark.slow  # 8-12 s on 2 loaded cores: compiling gymnax's scan
def test_gymnax_rollout_wrapper_runs_for_max_steps_in_episode(params):
    """gymnax's own `RolloutWrapper` scans `params.max_steps_in_episode` steps, so each
    rollout holds one whole first episode, whose return it sums."""
    from gymnax.experimental import RolloutWrapper

    rollout = RolloutWrapper(env=WayFinderEnv(params))
    assert rollout.num_env_steps == params.max_steps_in_episode == 24
    obs, action, reward, next_obs, done, cum_return = rollout.batch_rollout(
        jax.random.split(jax.random.PRNGKey(0), 3), None)
    assert obs.depth.shape == (3, 24, 3, 36, 64) and done.shape == (3, 24)
    first_end = np.argmax(np.asarray(done), axis=1)
    assert np.asarray(done).any(axis=1).all()  # every first episode ends in the scan
    np.testing.assert_allclose(np.asarray(cum_return)[:, 0], [
        float(np.asarray(reward)[i, :first_end[i] + 1].sum()) for i in range(3)], rtol=1e-5)
