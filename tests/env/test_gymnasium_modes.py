"""Gymnasium as users drive it: the flat id, both autoreset modes, Gymnasium's vector wrappers,
one compile for N sub-envs, and subprocess vector envs (spawn works, a fork is refused)."""

from __future__ import annotations

import multiprocessing
import subprocess
import sys

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.wrappers.vector import NormalizeObservation, RecordEpisodeStatistics

import wayfinder_jax.gymnasium as wf_gym
from wayfinder_jax.gymnasium import ENV_ID, FLAT_ENV_ID, QUALIFIED_ID, WayFinderGymEnv

FLAT = 3 * 36 * 64 + 12
QUALIFIED_FLAT_ID = f"wayfinder_jax.gymnasium:{FLAT_ENV_ID}"


def _vector(num_envs=4, **kwargs):
    return gymnasium.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point",
                              map="mini", **kwargs)


def test_the_flat_id_gives_arrays_after_every_reset(mini_grid):
    env = gymnasium.make(FLAT_ENV_ID, map="mini")
    assert env.observation_space == gymnasium.spaces.Box(0.0, 1.0, (FLAT,), np.float32)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    # a chosen episode too (it once came back as the dict of the structured view)
    obs, _ = env.reset(options={"start": (-9, 3, 90), "goal": (10, -1)})
    assert isinstance(obs, np.ndarray) and env.observation_space.contains(obs)
    dict_obs, _ = gymnasium.make(ENV_ID, map="mini").reset(
        options={"start": (-9, 3, 90), "goal": (10, -1)})
    np.testing.assert_array_equal(obs[:-12] * 255, dict_obs["depth"].ravel().astype(np.float32))
    np.testing.assert_array_equal(obs[-12:], dict_obs["vector"])
    assert gymnasium.make(QUALIFIED_ID, map="mini").spec.id == ENV_ID


def test_next_step_is_the_default_and_restarts_on_the_following_step(mini_grid):
    """Capped at 3 steps, all four episodes truncate on step 3; NEXT_STEP returns their last
    observation (SAME_STEP's `final_obs` for the same seed and actions), and step 4 is the
    new episode's first: action ignored, reward 0, not done, one frame in the history."""
    nxt, same = _vector(max_episode_steps=3), _vector(max_episode_steps=3,
                                                      autoreset_mode=AutoresetMode.SAME_STEP)
    assert nxt.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert type(nxt).metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP  # the class default
    obs, _ = nxt.reset(seed=0)
    same_obs, _ = same.reset(seed=0)
    np.testing.assert_array_equal(obs["depth"], same_obs["depth"])
    for _ in range(3):
        obs, reward, terminated, truncated, infos = nxt.step(np.zeros(4, np.int64))
        _, same_reward, *_, same_infos = same.step(np.zeros(4, np.int64))
        np.testing.assert_array_equal(reward, same_reward)
    assert truncated.all() and not terminated.any() and "final_obs" not in infos
    for i in range(4):
        np.testing.assert_array_equal(obs["depth"][i], same_infos["final_obs"][i]["depth"])
        assert (obs["depth"][i] > 0).any(axis=(1, 2)).all()  # three frames flown
    obs, reward, terminated, truncated, infos = nxt.step(np.full(4, 17))
    assert (reward == 0).all() and not (terminated | truncated).any()
    assert not infos["reached_target"].any()
    assert (obs["depth"][:, 1:] == 0).all() and (obs["depth"][:, 0] > 0).any()
    obs, reward, *_ = nxt.step(np.zeros(4, np.int64))  # the new episodes fly again
    assert (reward != 0).all() and (obs["depth"][:, 1] > 0).any()
    with pytest.raises(ValueError, match="autoreset_mode must be one of"):
        _vector(autoreset_mode=AutoresetMode.DISABLED)


@pytest.mark.slow
def test_gymnasium_vector_wrappers_run_on_the_default_mode(mini_grid):
    envs = RecordEpisodeStatistics(NormalizeObservation(gymnasium.make_vec(
        FLAT_ENV_ID, num_envs=8, vectorization_mode="vector_entry_point", map="mini")))
    obs, _ = envs.reset(seed=1)
    rng = np.random.default_rng(1)
    lengths, returns = [], []
    for _ in range(60):
        obs, reward, terminated, truncated, infos = envs.step(rng.integers(0, 20, 8))
        assert obs.shape == (8, FLAT) and np.isfinite(obs).all()
        if "episode" in infos:
            done = infos["_episode"]
            lengths += list(infos["episode"]["l"][done])
            returns += list(infos["episode"]["r"][done])
    assert len(lengths) > 0 and max(lengths) <= wf_gym.MAX_EPISODE_STEPS
    assert np.isfinite(returns).all()
    assert abs(float(obs.mean())) < 1.0  # normalized


def test_a_sync_vector_env_of_sub_envs_compiles_one_step(mini_grid):
    envs = SyncVectorEnv([lambda: gymnasium.make(ENV_ID, map="mini") for _ in range(4)])
    envs.reset(seed=0)
    envs.step(np.zeros(4, np.int64))
    compiled = wf_gym._single_step._cache_size()
    more = SyncVectorEnv([lambda: gymnasium.make(ENV_ID, map="mini") for _ in range(4)])
    more.reset(seed=1)
    for _ in range(3):
        more.step(np.arange(4))
    assert wf_gym._single_step._cache_size() == compiled  # 8 sub-envs, the same program


def _make_in_fork(pipe):
    try:
        WayFinderGymEnv(map="mini")
        pipe.send("made")
    except RuntimeError as err:
        pipe.send(str(err))


def test_a_process_forked_after_jax_started_refuses_with_the_way_out(mini_grid):
    parent, child = multiprocessing.Pipe()
    process = multiprocessing.get_context("fork").Process(target=_make_in_fork, args=(child,))
    with pytest.warns(RuntimeWarning, match="fork"):  # JAX's own warning, in this process
        process.start()
    assert parent.poll(60), "the forked child neither built the env nor refused"
    message = parent.recv()
    process.join(10)
    assert "forked after JAX started" in message and "context='spawn'" in message
    assert "start_method='spawn'" in message and "vector_entry_point" in message
    assert QUALIFIED_ID in message


FORK_WITHOUT_THE_MODULE = f"""
import os, signal, time, warnings
import jax, wayfinder_jax  # JAX starts in the parent; wayfinder_jax.gymnasium is not imported
jax.numpy.zeros(1).block_until_ready()
warnings.simplefilter("ignore")  # JAX's own fork warning
pid = os.fork()
if pid == 0:
    import gymnasium
    try:
        gymnasium.make({QUALIFIED_ID!r}, map="mini")
    except RuntimeError as err:
        print(err, flush=True)
        os._exit(3)
    os._exit(0)
for _ in range(300):  # 30 s, then the hung child is killed (no orphan outlives the test)
    done, status = os.waitpid(pid, os.WNOHANG)
    if done:
        os._exit(os.waitstatus_to_exitcode(status))
    time.sleep(0.1)
os.kill(pid, signal.SIGKILL)
os._exit(4)
"""


def test_the_fork_refusal_holds_when_the_parent_never_imported_the_gymnasium_module(mini_grid):
    """It hung: the refusal was keyed on a fork hook this module installs, not on JAX."""
    try:
        done = subprocess.run([sys.executable, "-c", FORK_WITHOUT_THE_MODULE], timeout=90,
                              capture_output=True, text=True)
    except subprocess.TimeoutExpired:
        pytest.fail("the parent of the fork hung")
    assert done.returncode != 4, "the forked child hung instead of refusing"
    assert done.returncode == 3, done.stderr
    assert "forked after JAX started" in done.stdout and QUALIFIED_ID in done.stdout


@pytest.mark.slow
def test_subprocess_vector_envs_with_the_qualified_id(mini_grid):
    """Gymnasium's AsyncVectorEnv (spawn) and SB3's SubprocVecEnv (its default start method)
    with the module-qualified id: the children import the module themselves, and their first
    observations equal this process's for the same seeds."""
    here = [gymnasium.make(FLAT_ENV_ID, map="mini").reset(seed=s)[0] for s in (5, 6)]
    envs = gymnasium.vector.AsyncVectorEnv(
        [lambda: gymnasium.make(QUALIFIED_FLAT_ID, map="mini")] * 2, context="spawn")
    obs, _ = envs.reset(seed=5)  # sub-env i is seeded 5 + i
    np.testing.assert_array_equal(obs, np.stack(here))
    obs, reward, *_ = envs.step(np.array([3, 4]))
    assert obs.shape == (2, FLAT) and np.isfinite(reward).all()
    envs.close()
    sb3_vec = pytest.importorskip("stable_baselines3.common.env_util",
                                  reason="SB3 is the [sb3] extra")
    from stable_baselines3.common.vec_env import SubprocVecEnv
    sb3 = sb3_vec.make_vec_env(QUALIFIED_FLAT_ID, n_envs=2, seed=5, vec_env_cls=SubprocVecEnv,
                               env_kwargs={"map": "mini"})
    np.testing.assert_array_equal(sb3.reset(), np.stack(here))
    obs, reward, done, infos = sb3.step(np.array([3, 4]))
    assert obs.shape == (2, FLAT) and len(infos) == 2
    sb3.close()


def _same_infos(mine: dict, sync: dict) -> None:
    assert sorted(mine) == sorted(sync)
    for key in sync:
        if isinstance(sync[key], dict):
            _same_infos(mine[key], sync[key])
        elif key != "final_obs":
            assert mine[key].dtype == sync[key].dtype, key
            np.testing.assert_array_equal(mine[key], sync[key], err_msg=key)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_a_list_of_seeds_and_the_infos_match_sync_vector_env(mini_grid, mode):
    """`reset(seed=[...])` seeds env i as `SyncVectorEnv` seeds its sub-env i (the same
    first observations), and the infos hold SyncVectorEnv's keys, masks, dtypes and values
    (reached_target, is_success, pose, time, max_steps; SAME_STEP's final_info), up to the
    first episode's end: rotating in place, each truncates at its own path's limit."""
    shared = WayFinderGymEnv(map="mini").jax_env
    seeds = [3, 1, 4]
    mine = gymnasium.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point",
                              env=shared, autoreset_mode=mode)
    sync = SyncVectorEnv([lambda: gymnasium.make(ENV_ID, env=shared)] * 3, autoreset_mode=mode)
    (obs, infos), (want, want_infos) = mine.reset(seed=seeds), sync.reset(seed=seeds)
    np.testing.assert_array_equal(obs["depth"], want["depth"])
    _same_infos(infos, want_infos)
    done = np.zeros(3, bool)
    while not done.any():
        *_, terminated, truncated, infos = mine.step(np.zeros(3, np.int64))
        *_, want_done, want_truncated, want_infos = sync.step(np.zeros(3, np.int64))
        done = terminated | truncated
        np.testing.assert_array_equal(done, want_done | want_truncated)
    if mode == AutoresetMode.SAME_STEP:  # the next episodes' paths: each its own key stream
        for key in ("pose", "max_steps"):
            infos[key][done] = want_infos[key][done]
    _same_infos(infos, want_infos)
    final = infos.get("final_info", infos)  # the finished episodes' own step
    np.testing.assert_array_equal(final["time"][done], final["max_steps"][done])
    assert not final["is_success"][done].any()
    with pytest.raises(ValueError, match="3 seeds, one per env"):
        mine.reset(seed=[1, 2])


def test_the_vector_env_renders_its_envs_tiled(mini_grid):
    """`render_mode="rgb_array"`: one uint8 image, env i's frame (as `WayFinderGymEnv` draws
    it for the same seed and actions) in row i // cols, column i % cols of a square grid."""
    shared = WayFinderGymEnv(map="mini", render_mode="rgb_array")
    envs = gymnasium.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point",
                              map="mini", env=shared.jax_env, render_mode="rgb_array")
    envs.reset(seed=[7, 8, 9])
    for _ in range(2):
        envs.step(np.full(3, 14))
    tiled = envs.render()
    shared.reset(seed=8)
    for _ in range(2):
        shared.step(14)
    one = shared.render()
    h, w, _ = one.shape
    assert tiled.shape == (2 * h, 2 * w, 3) and tiled.dtype == np.uint8
    np.testing.assert_array_equal(tiled[:h, w:], one)  # env 1: row 0, column 1
    assert (tiled[h:, w:] == 0).all()  # the fourth cell is empty
    assert gymnasium.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
                              map="mini").render() is None


def test_the_flat_id_is_the_envs_flat_observation_bit_for_bit(mini_grid):
    """The flat id's array, made on the host from the device's uint8 depth, equals the
    jitted `flat_observation` of the same state, for the single and the vector env."""
    import jax

    from wayfinder_jax.envs.env import flat_observation, observe_history

    env = WayFinderGymEnv(map="mini", obs_mode="flat")
    params = env.params
    flat = jax.jit(jax.vmap(lambda h, t: flat_observation(observe_history(params, h, t))))
    obs, _ = env.reset(seed=3)
    obs, *_ = env.step(15)
    state = env._env_state
    want = flat(state.history[None], state.target[None])[0]
    assert obs.dtype == np.float32
    np.testing.assert_array_equal(obs, np.asarray(want))
    vec = gymnasium.make_vec(FLAT_ENV_ID, num_envs=3, vectorization_mode="vector_entry_point",
                             env=env.jax_env)
    vec.reset(seed=[3, 4, 5])
    obs, *_ = vec.step(np.array([14, 15, 16]))
    np.testing.assert_array_equal(obs, np.asarray(flat(vec._env_state.history,
                                                       vec._env_state.target)))
