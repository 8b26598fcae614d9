"""Environment: rewards, targets, termination, auto-reset, vmap, determinism, tracing."""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.experimental import checkify

from wayfinder_jax import WayFinderEnv, make_paths
from wayfinder_jax.base.config import FORWARD, ROTATE_CCW, ROTATE_CW
from wayfinder_jax.envs.env import (
    NO_FRAME,
    body_frame_vector,
    depth_to_float,
    flat_observation,
    observe_history,
    reset_to,
    set_target,
)

FORWARD_8, FORWARD_4, ROT_CW = FORWARD[8], FORWARD[4], ROTATE_CW


@pytest.fixture(scope="module")
def params(mini_grid):
    records = make_paths("mini", "all", 6, levels=range(2, 7), seed=1, show_progress=False)
    return WayFinderEnv.make_params(mini_grid, records.to_pathset(mini_grid))


def test_reward_and_observation(mini_grid, params):
    env = WayFinderEnv()
    start = mini_grid.state_of(-9, 3, 90)
    obs, state = reset_to(params, start, (-9.0, -10.0), 20)
    assert obs.depth.shape == (3, 36, 64) and obs.vector.shape == (12,)
    np.testing.assert_array_equal(np.asarray(state.history), [start, NO_FRAME, NO_FRAME])
    assert obs.depth.dtype == jnp.uint8
    assert int(obs.depth[1:].sum()) == 0 and float(jnp.abs(obs.vector[4:]).sum()) == 0
    np.testing.assert_array_equal(obs.depth[0], mini_grid.depth[start])
    # features: distance 13 m -> 0.1 + 0.9 * 13 / 255; bearing -90 deg -> 0.1 + 0.9 * 0.25;
    # bound ahead (y max 20) 17 m; heading code 1 of 3
    np.testing.assert_allclose(obs.vector[:4], [0.1 + 0.9 * 13 / 255, 0.1 + 0.9 * 0.25,
                                                0.1 + 0.9 * 17 / 255, 0.1 + 0.9 / 3], atol=1e-6)
    obs, state, reward, term, info = env.step_env(None, state, FORWARD_8, params)
    trunc = env.transition(state, FORWARD_8, params)[3]
    np.testing.assert_array_equal(obs.depth[1], mini_grid.depth[start])
    assert mini_grid.pose_of(int(state.state)) == (-9, 6, 90)  # halted by the wall
    np.testing.assert_allclose(float(reward), -1.0 - 16.0)
    assert not bool(term) and not bool(trunc) and not bool(info["reached_target"])
    assert int(state.history[1]) == start and int(state.history[2]) == NO_FRAME


def test_target_switch_and_termination(mini_grid, params):
    env = WayFinderEnv()
    start = mini_grid.state_of(-9, 3, 90)
    _, state = reset_to(params, start, (10.0, -1.0), 50)
    state, *_ = env.transition(state, ROT_CW, params)
    obs, state = set_target(params, state, (-9.0, 9.0))
    np.testing.assert_array_equal(np.asarray(state.history), [int(state.state), -1, -1])
    np.testing.assert_allclose(np.asarray(state.goal), [10.0, -1.0])
    # face north again and fly to the wall: 3 m from the waypoint -> reached, +40
    state, *_ = env.transition(state, ROTATE_CCW, params)
    state, reward, term, trunc, info = env.transition(state, FORWARD_8, params)
    assert bool(info["reached_target"]) and not bool(term)
    np.testing.assert_allclose(float(reward), -1.0 - 3.0 + 40.0)
    # back to the goal: reaching it terminates
    _, state = set_target(params, state, state.goal)
    _, state = reset_to(params, mini_grid.state_of(4, -1, 0), (10.0, -1.0), 50)
    state, reward, term, trunc, info = env.transition(state, FORWARD_4, params)
    assert bool(term) and bool(info["reached_target"]) and not bool(trunc)
    np.testing.assert_allclose(float(reward), -1.0 - 2.0 + 40.0)


def test_progress_reward(mini_grid, params):
    """distance_weight 0, progress_weight 1: -1 + (metres gained toward the target)."""
    env = WayFinderEnv()
    progress = params.replace(distance_weight=0.0, progress_weight=1.0)
    _, state = reset_to(progress, mini_grid.state_of(-9, 3, 90), (-9.0, -10.0), 20)
    state, reward, *_ = env.transition(state, FORWARD_8, progress)  # 13 m -> 16 m
    np.testing.assert_allclose(float(reward), -1.0 + (13.0 - 16.0))
    state, reward, *_ = env.transition(state, ROT_CW, progress)  # a turn gains 0 m
    np.testing.assert_allclose(float(reward), -1.0)
    _, state = reset_to(progress, mini_grid.state_of(4, -1, 0), (10.0, -1.0), 50)
    state, reward, term, *_ = env.transition(state, FORWARD_4, progress)  # 6 m -> 2 m
    assert bool(term)
    np.testing.assert_allclose(float(reward), -1.0 + 4.0 + 40.0)


def test_truncation_penalty(mini_grid, params):
    env = WayFinderEnv()
    _, state = reset_to(params, mini_grid.state_of(-9, 3, 90), (10.0, -1.0), 2)
    state, r1, _, trunc1, _ = env.transition(state, ROT_CW, params)
    state, r2, term, trunc2, _ = env.transition(state, ROT_CW, params)
    assert not bool(trunc1) and bool(trunc2) and not bool(term)
    dist = float(np.hypot(19.0, 4.0))
    np.testing.assert_allclose([float(r1), float(r2)], [-1 - dist, -1 - dist - 10], rtol=1e-6)


def test_vmap_autoreset_and_determinism(params):
    env = WayFinderEnv()
    n = 16

    @jax.jit
    def rollout(key):
        keys = jax.random.split(key, n)
        _, states = jax.vmap(env.reset, in_axes=(0, None))(keys, params)

        def body(carry, k):
            states, done_count = carry
            ks = jax.random.split(k, n + 1)
            actions = jax.random.randint(ks[0], (n,), 0, 20)
            _, states, reward, term, trunc, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                ks[1:], states, actions, params)
            return (states, done_count + (term | trunc).sum()), (states.state, reward)

        (states, done), (trace, rewards) = jax.lax.scan(body, (states, 0), jax.random.split(
            key, 40))
        return trace, rewards, done, states.time

    a, b, c = rollout(jax.random.PRNGKey(0)), rollout(jax.random.PRNGKey(0)), rollout(
        jax.random.PRNGKey(1))
    np.testing.assert_array_equal(np.asarray(a[0]), np.asarray(b[0]))
    np.testing.assert_array_equal(np.asarray(a[1]), np.asarray(b[1]))
    assert not np.array_equal(np.asarray(a[0]), np.asarray(c[0]))
    assert int(a[2]) > 0  # some episodes ended and were auto-reset
    assert int(np.asarray(a[3]).max()) < 40  # time counters restarted


def test_no_retrace(params):
    env = WayFinderEnv()
    traces = []

    def step(key, state, action, p):
        traces.append(1)
        return env.step(key, state, action, p)

    jitted = jax.jit(step)
    _, state = env.reset(jax.random.PRNGKey(0), params)
    for i in range(5):
        _, state, *_ = jitted(jax.random.PRNGKey(i), state, jnp.int32(i), params)
    assert len(traces) == 1


def test_bad_action_raises(params):
    _, state = WayFinderEnv().reset(jax.random.PRNGKey(0), params)
    with pytest.raises(ValueError, match="action 20 is out of range"):
        WayFinderEnv().step_env(None, state, 20, params)
    with pytest.raises(ValueError, match="action 20 is out of range"):
        WayFinderEnv().step(jax.random.PRNGKey(0), state, 20, params)
    with pytest.raises(ValueError, match="obs_mode 'pixels' is not one of"):
        WayFinderEnv(obs_mode="pixels")
    with pytest.raises(ValueError, match="depth_dtype 'float16' is not one of"):
        observe_history(params, state.history, state.target, "float16")
    with pytest.raises(ValueError, match="holds no params"):
        WayFinderEnv().reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="start state"):
        reset_to(params, -5, (0.0, 0.0), 10)


def test_observe_stack_order(mini_grid, params):
    hist = jnp.asarray([5, 9, NO_FRAME])
    obs = observe_history(params, hist, jnp.zeros(2))
    assert obs.depth.dtype == jnp.uint8
    np.testing.assert_array_equal(obs.depth[0], mini_grid.depth[5])
    np.testing.assert_array_equal(obs.depth[1], mini_grid.depth[9])
    assert int(obs.depth[2].sum()) == 0
    # the float path: exactly x.astype(float32) / 255, as the network scales uint8 depth
    f32 = observe_history(params, hist, jnp.zeros(2), "float32")
    assert f32.depth.dtype == jnp.float32
    np.testing.assert_array_equal(f32.depth, depth_to_float(obs.depth))
    np.testing.assert_allclose(f32.depth[0], mini_grid.depth[5] / 255.0, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(f32.vector, obs.vector)
    flat = flat_observation(obs)
    assert flat.shape == (3 * 36 * 64 + 12,) and flat.dtype == jnp.float32
    np.testing.assert_array_equal(flat[:36 * 64], f32.depth[0].reshape(-1))
    np.testing.assert_array_equal(flat[-12:], obs.vector)


def test_body_frame_vector_hand_derived():
    """Facing +y (heading code 1 -> 0.4): a target ahead is sin 0 / cos 1, one to the -x
    side is 90 degrees to the left (sin 1 / cos 0); bearings +-180 give the same features."""
    def released(bearing):
        return [0.5, 0.1 + 0.9 * (bearing + np.pi) / (2 * np.pi), 0.3, 0.4]

    vec = jnp.asarray(released(np.pi / 2) + released(np.pi) + [0.0] * 4, jnp.float32)
    body = np.asarray(body_frame_vector(vec))
    np.testing.assert_allclose(body[:4], [0.5, 0.55, 1.0, 0.3], atol=1e-6)
    np.testing.assert_allclose(body[4:8], [0.5, 1.0, 0.55, 0.3], atol=1e-6)
    assert (body[8:] == 0).all()
    both_sides = jnp.asarray([released(np.pi), released(-np.pi)], jnp.float32)
    out = np.asarray(body_frame_vector(both_sides))
    np.testing.assert_allclose(out[0], out[1], atol=1e-6)


def test_mirror_observation_hand_derived():
    """Facing +x (code 0 -> 0.1): bearing +45 degrees mirrors to -45; facing +y a target
    ahead stays ahead; depth columns reverse; mirroring twice is the identity; in the
    drone's frame the mirror negates the sine and keeps the cosine."""
    from wayfinder_jax.agent.mirror import MIRRORED_ACTION, mirror_observation
    from wayfinder_jax.envs.env import Observation

    scale = lambda b: 0.1 + 0.9 * (b + np.pi) / (2 * np.pi)
    vec = jnp.asarray([0.5, scale(np.pi / 4), 0.3, 0.1,
                       0.7, scale(np.pi / 2), 0.2, 0.4, 0, 0, 0, 0], jnp.float32)
    depth = jnp.arange(3 * 2 * 4, dtype=jnp.float32).reshape(3, 2, 4)
    out = mirror_observation(Observation(depth=depth, vector=vec))
    np.testing.assert_allclose(out.vector, [0.5, scale(-np.pi / 4), 0.3, 0.1,
                                            0.7, scale(np.pi / 2), 0.2, 0.4, 0, 0, 0, 0],
                               atol=1e-6)
    np.testing.assert_array_equal(out.depth[1, 0], [11, 10, 9, 8])
    rng = np.random.default_rng(0)
    batch = Observation(depth=jnp.asarray(rng.random((5, 3, 2, 4)), jnp.float32),
                        vector=jnp.asarray(np.tile([0.5, 0.0, 0.3, 0.0], 15).reshape(5, 12)
                                           + np.tile([0, 1, 0, 0], 15).reshape(5, 12)
                                           * rng.uniform(0.2, 0.9, (5, 12))
                                           + np.tile([0, 0, 0, 1], 15).reshape(5, 12)
                                           * rng.choice([0.1, 0.4, 0.7, 1.0], (5, 12)),
                                           jnp.float32))
    twice = mirror_observation(mirror_observation(batch))
    np.testing.assert_allclose(twice.vector, batch.vector, atol=1e-5)
    np.testing.assert_array_equal(twice.depth, batch.depth)
    body, body_m = (np.asarray(body_frame_vector(v)).reshape(5, 3, 4)
                    for v in (batch.vector, mirror_observation(batch).vector))
    np.testing.assert_allclose(body_m[..., 1] - 0.55, -(body[..., 1] - 0.55), atol=1e-5)
    np.testing.assert_allclose(body_m[..., [0, 2, 3]], body[..., [0, 2, 3]], atol=1e-5)
    assert (MIRRORED_ACTION[MIRRORED_ACTION] == np.arange(20)).all()
    assert MIRRORED_ACTION[0] == 1 and MIRRORED_ACTION[2] == 8 and MIRRORED_ACTION[7] == 13
    assert (MIRRORED_ACTION[14:] == np.arange(14, 20)).all()


@pytest.mark.slow
def test_env_goal_frame_is_a_static_choice(params):
    """`WayFinderEnv(goal_frame="body")` emits the body-frame vector from reset, step and
    the final observation, with the same episode as the world-frame env; a bad name is
    refused."""
    world, body = WayFinderEnv(params), WayFinderEnv(params, goal_frame="body")
    key = jax.random.key(4)
    (ow, sw), (ob, sb) = world.reset(key), body.reset(key)
    np.testing.assert_allclose(ob.vector, body_frame_vector(ow.vector), atol=1e-6)
    step_w = world.step(key, sw, FORWARD_8)
    step_b = body.step(key, sb, FORWARD_8)
    np.testing.assert_allclose(step_b[0].vector, body_frame_vector(step_w[0].vector),
                               atol=1e-6)
    np.testing.assert_allclose(step_b[5]["final_observation"].vector,
                               body_frame_vector(step_w[5]["final_observation"].vector),
                               atol=1e-6)
    assert int(step_b[1].state) == int(step_w[1].state) and float(step_b[2]) == float(step_w[2])
    with pytest.raises(ValueError, match="goal_frame 'egocentric'"):
        WayFinderEnv(params, goal_frame="egocentric")


def test_make_params_refuses_what_no_episode_can_use(mini_grid):
    paths = make_paths("mini", "all", 2, levels=range(2, 4), show_progress=False)
    good = paths.to_pathset(mini_grid)
    WayFinderEnv.make_params(mini_grid, good, reach_radius=4.0, step_multiplier=8.0)
    off = good.replace(start=good.start.at[0].set(mini_grid.num_states))
    with pytest.raises(ValueError, match="path starts must be states of the grid"):
        WayFinderEnv.make_params(mini_grid, off)
    nan = good.replace(goal=good.goal.at[1, 0].set(jnp.nan))
    with pytest.raises(ValueError, match="path 1 has goal"):
        WayFinderEnv.from_grid(mini_grid, nan)
    for name, value in (("reach_radius", float("nan")), ("step_multiplier", -1.0),
                        ("reach_radius", 0.0), ("step_penalty", float("inf")),
                        ("max_steps_in_episode", 0), ("max_steps_in_episode", 2.5)):
        with pytest.raises(ValueError, match=name):
            WayFinderEnv.make_params(mini_grid, good, **{name: value})


@pytest.mark.slow
def test_out_of_range_actions_under_jit_are_caught_by_checkify(mini_grid):
    paths = make_paths("mini", "all", 2, levels=range(2, 5), show_progress=False)
    env = WayFinderEnv.from_grid(mini_grid, paths.to_pathset(mini_grid))
    _, state = env.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="action 20 is out of range"):
        env.step(jax.random.PRNGKey(1), state, 20)
    checked = jax.jit(checkify.checkify(env.step, errors=checkify.index_checks))
    err, _ = checked(jax.random.PRNGKey(1), state, jnp.int32(3))
    assert err.get() is None
    for action in (20, 10**6, -21):
        err, _ = checked(jax.random.PRNGKey(1), state, jnp.int32(action))
        assert "out-of-bounds indexing" in err.get()


def test_a_read_only_depth_file_is_aliased_and_a_writable_array_copied(tmp_path):
    """`make_params` hands the cache's read-only memmap to the device without a copy; a
    writable array is copied, so changing it afterwards leaves the device array alone."""
    from wayfinder_jax.envs.env import device_array

    data = np.arange(4096, dtype=np.uint8).reshape(64, 64)
    np.save(tmp_path / "d.npy", data)
    mapped = np.load(tmp_path / "d.npy", mmap_mode="r")
    aliased = device_array(mapped)
    assert aliased.unsafe_buffer_pointer() == np.asarray(mapped).ctypes.data
    np.testing.assert_array_equal(np.asarray(aliased), data)
    writable = data.copy()
    copied = device_array(writable)
    writable[0, 0] = 7
    assert int(copied[0, 0]) == 0


def test_for_map_says_when_it_has_to_build_a_cache(tmp_path, monkeypatch, capsys,
                                                  write_small_map):
    """`gymnax.make` and `gymnasium.make` (both `for_map`) name the build before it starts
    (a whole map's takes minutes and 1.7 GB), once: the second make loads the cache."""
    monkeypatch.setenv("WAYFINDER_CACHE", str(tmp_path / "cache"))
    small = write_small_map(tmp_path / "small.npz", "small")
    WayFinderEnv.for_map(str(small), levels=range(2, 4), per_level=2)
    err = capsys.readouterr().err
    assert "building the cpu grid cache of small once" in err and str(tmp_path) in err
    WayFinderEnv.for_map(str(small), levels=range(2, 4), per_level=2)
    assert "building" not in capsys.readouterr().err


def test_a_jit_closing_over_a_large_maps_params_warns_once_naming_the_fix(params,
                                                                          monkeypatch):
    """PureJaxRL's `make_train` closes over `env_params`: under `jit` the cache becomes a
    compile-time constant (a whole map: 140 s and 12 GB to compile). Tracing reset or step
    with concrete params of a large cache warns once; params passed as an argument (or an
    un-jitted call, or a small cache) do not."""
    import wayfinder_jax.envs.env as env_module

    env = WayFinderEnv(params, obs_mode="flat")
    _, state = env.reset(jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(1)
    monkeypatch.setattr(env_module, "_closure_warned", False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        jax.jit(lambda k: env.step(k, state, 3, params)[2])(key)  # mini is small
        monkeypatch.setattr(env_module, "LARGE_CACHE_BYTES", params.depth.nbytes - 1)
        env.step(key, state, 3, params)  # not traced
        jax.jit(lambda k, p: env.step(k, state, 3, p)[2])(key, params)  # an argument
        assert caught == []
        jax.jit(lambda k: env.reset(k, params)[0])(key)  # closed over
        jax.jit(lambda k: env.step(k, state, 3)[2])(key)  # the default params: closed too
    assert len(caught) == 1, [str(w.message) for w in caught]
    message = str(caught[0].message)
    assert "closed over" in message and "pass params as an argument" in message
    assert "examples/purejaxrl_ppo.py" in message
