"""Gymnasium 1.x and SB3: both env checkers, seeding, reset options, render, the vector env."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import gymnasium
import jax
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from PIL import Image

from wayfinder_jax import WayFinderEnv, make_paths
from wayfinder_jax.base.config import FORWARD, ROTATE_CW, STRAFE_RIGHT
from wayfinder_jax.envs.env import observe_history, reset_to
from wayfinder_jax.gymnasium import ENV_ID, MAX_EPISODE_STEPS, WayFinderGymEnv
from wayfinder_jax.world.topview import DRONE_RGB, GOAL_RGB, VIEW_START_RGB

GOLDEN_FRAME = Path(__file__).resolve().parents[2] / "golden" / "gym_render_mini.png"
FLAT = 3 * 36 * 64 + 12
NO_SB3 = "SB3's check_env needs `pip install -e '.[sb3]'` and torch (.ci/run installs both)"


@pytest.fixture(scope="module")
def env(mini_grid):
    made = gymnasium.make(ENV_ID, map="mini", preset="cpu", render_mode="rgb_array")
    yield made
    made.close()


def _checked(checker, target) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        checker(target)
    return [str(w.message) for w in caught]


def test_gymnasium_env_checker_passes_without_warnings(env):
    assert env.spec.max_episode_steps == MAX_EPISODE_STEPS == 64
    flat = gymnasium.make(ENV_ID, map="mini", obs_mode="flat")
    assert flat.observation_space.shape == (FLAT,)
    for made in (env, flat):
        assert _checked(check_env, made.unwrapped) == []


def test_sb3_env_checker_passes_without_warnings(env):
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker", reason=NO_SB3)
    for made in (env, gymnasium.make(ENV_ID, map="mini", obs_mode="flat")):
        assert _checked(sb3.check_env, made.unwrapped) == []


def test_spaces_and_numpy_outputs(env):
    space = env.observation_space
    assert space["depth"].dtype == np.uint8 and space["depth"].shape == (3, 36, 64)
    assert space["vector"].dtype == np.float32 and space["vector"].shape == (12,)
    obs, info = env.reset(seed=5)
    assert space.contains(obs) and isinstance(obs["depth"], np.ndarray)
    for _ in range(6):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert space.contains(obs) and type(reward) is float and type(terminated) is bool
    assert set(info) == {"reached_target", "is_success", "pose", "time", "max_steps"}
    assert isinstance(info["pose"], np.ndarray) and info["time"] == 6


def test_seeding_same_seed_same_path_different_seeds_differ(env):
    starts = {}
    for seed in (0, 0, 1, 2, 3):
        obs, info = env.reset(seed=seed)
        starts.setdefault(seed, []).append((info["pose"].tolist(), info["max_steps"],
                                            obs["depth"].tobytes()))
    assert starts[0][0] == starts[0][1]
    assert len({str(v[0][:2]) for k, v in starts.items()}) > 1
    # the draw is WayFinderEnv.reset's with a key from np_random
    obs, _ = env.reset(seed=7)
    key = jax.random.PRNGKey(int(np.random.default_rng(7).integers(0, 2**31 - 1)))
    jax_obs, _ = env.unwrapped.jax_env.reset(key)
    np.testing.assert_array_equal(obs["depth"], np.asarray(jax_obs["depth"]))


def test_reset_options_start_goal_and_the_optimal_limit(env, mini_grid):
    records = make_paths("mini", "all", 3, levels=range(2, 7), seed=3, show_progress=False)
    i = int(np.argmax(records.optimal))
    start = (records.start_x[i], records.start_y[i], records.start_heading[i])
    goal = (records.goal_x[i], records.goal_y[i])
    obs, info = env.reset(options={"start": start, "goal": goal})
    # the limit is ceil(4 x the optimal count make_paths labelled)
    assert info["max_steps"] == math.ceil(4 * int(records.optimal[i]))
    np.testing.assert_array_equal(info["pose"], np.float32(start))
    state = mini_grid.state_of(*start)
    want, _ = reset_to(env.unwrapped.params, state, goal, info["max_steps"])
    np.testing.assert_array_equal(obs["depth"], np.asarray(want.depth))
    obs, info = env.reset(options={"start": state, "goal": goal, "max_steps": 3})
    assert info["max_steps"] == 3
    for _ in range(3):
        *_, truncated, info = env.step(ROTATE_CW)
    assert truncated and info["time"] == 3


@pytest.mark.parametrize("options, message", [
    ({"start": 0}, "need both 'start' and 'goal'"),
    ({"start": 0, "goal": (0, 0), "speed": 2}, r"unknown reset options \['speed'\]"),
    ({"start": 10**7, "goal": (0, 0)}, "out of range"),
    ({"start": (0.5, 0, 90), "goal": (0, 0)}, "not a free cell"),
    ({"start": 0, "goal": (float("nan"), 0)}, "must be finite"),
    ({"start": 0, "goal": (0, 0), "max_steps": 0}, r"must be an integer in \[1, "),
])
def test_reset_options_errors_name_the_problem(env, options, message):
    with pytest.raises(ValueError, match=message):
        env.reset(options=options)


@pytest.mark.parametrize("options, message", [
    ({"start": 2.7, "goal": (0, 0)}, r"options\['start'\] must be a state index"),
    ({"start": True, "goal": (0, 0)}, r"options\['start'\] must be a state index"),
    ({"start": "5", "goal": (0, 0)}, r"options\['start'\] must be a state index"),
    ({"start": (True, 3, 90), "goal": (0, 0)}, r"options\['start'\] must be a state index"),
    ({"start": 0, "goal": (3e38, 3e38)}, r"options\['goal'\] .* is off the grid: x in "
                                         r"\[-20, 20\], y in \[-20, 20\]"),
    ({"start": 0, "goal": (0, 0), "max_steps": True}, r"options\['max_steps'\] must be an "
                                                      r"integer in \[1, "),
], ids=["2.7", "True", "str", "bool-x", "off-map-goal", "max_steps-True"])
def test_reset_options_are_checked_as_actions_are(env, options, message):
    """2.7 was state 2, True and "5" were starts, an off-map goal gave a NaN reward."""
    with pytest.raises(ValueError, match=message):
        env.reset(options=options)


def test_a_whole_float_start_is_the_state_as_a_whole_float_action_is_the_action(env):
    _, by_float = env.reset(options={"start": np.float64(2.0), "goal": (10, -1)})
    _, by_int = env.reset(options={"start": 2, "goal": (10, -1)})
    np.testing.assert_array_equal(by_float["pose"], by_int["pose"])


def test_steps_match_the_jax_env(env, mini_grid):
    params = env.unwrapped.params
    state = mini_grid.state_of(-9, 3, 90)
    obs, _ = env.reset(options={"start": state, "goal": (10, -1), "max_steps": 40})
    _, jax_state = reset_to(params, state, (10.0, -1.0), 40)
    for action in (FORWARD[8], ROTATE_CW, FORWARD[4], STRAFE_RIGHT[2], FORWARD[8]):
        obs, reward, terminated, truncated, _ = env.step(action)
        jax_state, jax_reward, *_ = WayFinderEnv.transition(jax_state, action, params)
        want = observe_history(params, jax_state.history, jax_state.target)
        np.testing.assert_array_equal(obs["depth"], np.asarray(want.depth))
        np.testing.assert_allclose(obs["vector"], np.asarray(want.vector), rtol=1e-6)
        assert reward == float(jax_reward)
    for bad in (20, -1, 2.5, float("nan"), [3]):
        with pytest.raises(ValueError, match=r"actions must be an integer in \[0, 20\)"):
            env.step(bad)
    env.step(np.float64(3.0))  # a whole float is an action


def test_render_frame_pixels_and_golden(env, mini_grid):
    env.reset(options={"start": (-9, 3, 90), "goal": (10, -1), "max_steps": 40})
    for action in (ROTATE_CW, FORWARD[8], FORWARD[8]):  # turn to heading 0 (east), fly east
        *_, info = env.step(action)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (451, 451, 3)
    box, scale = env.unwrapped._view[1:]

    def pixel(x, y):
        return tuple(frame[int((box.y1 - y + 0.5) * scale), int((x - box.x0 + 0.5) * scale)])

    assert pixel(-9, 3) == VIEW_START_RGB and pixel(10, -1) == GOAL_RGB
    x, y, heading = info["pose"]
    assert heading == 0.0 and x > -9
    assert pixel(x + 1, y) == DRONE_RGB  # the triangle points east
    golden = np.asarray(Image.open(GOLDEN_FRAME).convert("RGB"))
    np.testing.assert_array_equal(frame, golden)
    plain = gymnasium.make(ENV_ID, map="mini")
    plain.reset(seed=0)
    assert plain.render() is None


def test_vector_env_same_step_autoreset_keeps_the_final_observation(mini_grid):
    envs = gymnasium.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point",
                              map="mini", max_episode_steps=3,
                              autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP)
    assert envs.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    assert envs.single_observation_space["depth"].shape == (3, 36, 64)
    obs, _ = envs.reset(seed=0)
    assert obs["depth"].shape == (4, 3, 36, 64) and envs.observation_space.contains(obs)
    again, _ = envs.reset(seed=0)
    np.testing.assert_array_equal(obs["depth"], again["depth"])
    previous = obs
    for step in range(1, 4):
        obs, reward, terminated, truncated, infos = envs.step(np.zeros(4, np.int64))
        assert reward.shape == (4,) and reward.dtype == np.float32
        if step < 3:
            assert not (terminated | truncated).any() and "final_obs" not in infos
            previous = obs
    done = terminated | truncated
    assert truncated.all() and infos["_final_obs"].all()  # capped at 3 steps
    for i in range(4):
        final = infos["final_obs"][i]
        # the last frame of the old episode is rotate-in-place of the previous newest one
        np.testing.assert_array_equal(final["depth"][1], previous["depth"][i][0])
        assert (obs["depth"][i][1:] == 0).all()  # the new episode has one frame
    assert done.all()
    for bad in (np.full(4, 20), np.full(4, np.nan), np.array([0, 1, 2.5, 3]), np.zeros(3)):
        with pytest.raises(ValueError, match="actions must be 4 integers"):
            envs.step(bad)  # NaN once passed the range check
    envs.close()


def test_constructor_errors():
    with pytest.raises(ValueError, match="obs_mode 'pixels'"):
        WayFinderGymEnv(map="mini", obs_mode="pixels")
    with pytest.raises(ValueError, match="render_mode 'human'"):
        WayFinderGymEnv(map="mini", render_mode="human")


@pytest.mark.parametrize("max_steps", [2 ** 31, 0, 2.5, "10"])
def test_reset_refuses_an_episode_length_it_cannot_count(max_steps):
    env = WayFinderGymEnv(map="mini")
    with pytest.raises(ValueError, match=r"options\['max_steps'\] must be an integer in"):
        env.reset(seed=0, options={"start": 0, "goal": (5, 5), "max_steps": max_steps})


def test_a_cache_path_that_is_a_file_is_one_clear_error(tmp_path, monkeypatch):
    from wayfinder_jax.base.cachedir import cache_dir

    (tmp_path / "cache").write_text("not a folder")
    monkeypatch.setenv("WAYFINDER_CACHE", str(tmp_path / "cache"))
    with pytest.raises(ValueError, match="cache directory .* is a file"):
        cache_dir()
    monkeypatch.setenv("WAYFINDER_CACHE", str(tmp_path / "cache" / "below"))
    with pytest.raises(ValueError, match="cannot be created"):
        cache_dir()


def test_every_finished_episode_says_is_success(env, mini_grid):
    """SB3's success rate (and CleanRL's) reads `info["is_success"]` where an episode ends:
    True where it reached the goal, False where it ran out of steps (and before the end)."""
    start = mini_grid.state_of(-9, 3, 90)
    obs, info = env.reset(options={"start": start, "goal": (10, -1), "max_steps": 40})
    assert info["is_success"] is False
    *_, info = env.step(FORWARD[8])
    ahead = tuple(float(v) for v in info["pose"][:2])
    env.reset(options={"start": start, "goal": ahead, "max_steps": 5})
    _, _, terminated, truncated, info = env.step(FORWARD[8])
    assert terminated and not truncated and info["is_success"] is True
    env.reset(options={"start": start, "goal": (10, -1), "max_steps": 2})
    *_, info = env.step(ROTATE_CW)
    assert info["is_success"] is False
    _, _, terminated, truncated, info = env.step(ROTATE_CW)
    assert truncated and not terminated and info["is_success"] is False


def test_render_passes_no_mode_to_pillow(monkeypatch):
    """Pillow 11.3 deprecates `Image.fromarray(..., mode)` (Pillow 11 is what moviepy pins
    for `RecordVideo`): the top view lets Pillow read RGB off the uint8 (H, W, 3) array."""
    real, calls = Image.fromarray, []
    monkeypatch.setattr(Image, "fromarray",
                        lambda obj, *args, **kw: calls.append(args or kw) or real(obj))
    made = gymnasium.make(ENV_ID, map="mini", render_mode="rgb_array")
    made.reset(seed=0)
    assert made.render().shape[2] == 3 and len(calls) >= 1
    assert all(not c for c in calls), calls
