import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wayfinder_jax.agent.replay import (
    BYTES_PER_TRANSITION,
    Transition,
    replay_add,
    replay_init,
    replay_sample,
)


def batch(values):
    v = jnp.asarray(values, jnp.int32)
    n = v.shape[0]
    return Transition(states=jnp.stack([v, v - 1, jnp.full(n, -1), jnp.full(n, -1)], 1),
                      target=jnp.zeros((n, 2)), action=v % 20, reward=v.astype(jnp.float32),
                      terminated=v % 2 == 0)


def test_bytes_per_transition():
    buf = replay_init(10)
    nbytes = sum(x.nbytes for x in jax.tree_util.tree_leaves(buf.data))
    assert BYTES_PER_TRANSITION == 30 == nbytes // 10


def test_wraparound_overwrites_oldest():
    buf = replay_init(5)
    buf = replay_add(buf, batch([1, 2, 3]))
    assert int(buf.size) == 3 and int(buf.pos) == 3
    buf = replay_add(buf, batch([4, 5, 6, 7]))
    assert int(buf.size) == 5 and int(buf.pos) == 2
    np.testing.assert_array_equal(buf.data.reward, [6, 7, 3, 4, 5])
    assert buf.data.action.dtype == jnp.uint8
    with pytest.raises(ValueError, match="capacity"):
        replay_add(buf, batch(list(range(6))))


def test_sample_only_filled_and_histories():
    buf = replay_add(replay_init(100), batch([10, 11, 12]))
    sample = replay_sample(jax.random.key(0), buf, 256)
    assert set(np.asarray(sample.reward).tolist()) == {10.0, 11.0, 12.0}
    np.testing.assert_array_equal(sample.history_t[:, 0], sample.reward.astype(int))
    np.testing.assert_array_equal(sample.history_tm1[:, 0], sample.reward.astype(int) - 1)
    assert sample.history_t.shape == (256, 3)
    jitted = jax.jit(replay_sample, static_argnums=2)(jax.random.key(0), buf, 256)
    np.testing.assert_array_equal(jitted.reward, sample.reward)


def _episodes_of_two_envs():
    """Per env, a list of (states, reward, terminated) in write order; env 0: an episode of
    4 steps that reaches the goal, then one still running; env 1: an episode truncated after
    2 steps, then one of 5 running steps. State ids encode (env, episode, step)."""
    def episode(env, ep, length, terminated_at_end):
        out = []
        for t in range(length):
            s = lambda k: 100 * env + 10 * ep + k if k >= 0 else -1
            history = [s(t), s(t - 1), s(t - 2)]
            out.append(([s(t + 1)] + history, float(2 ** (t + 3 * ep + 4 * env)),
                        terminated_at_end and t == length - 1))
        return out
    return [episode(0, 0, 4, True) + episode(0, 1, 3, False),
            episode(1, 0, 2, False) + episode(1, 1, 5, False)]


def _nstep_reference(envs, n, gamma, capacity):
    """Plain-Python n-step return of every live slot: slot -> (reward, discount, history_t,
    history_tm1). Env e's step t was write 2 t + e (slot (2 t + e) % capacity)."""
    writes = 2 * len(envs[0])
    ref = {}
    for e, env in enumerate(envs):
        for t, (states, _, _) in enumerate(env):
            if 2 * t + e < writes - capacity:
                continue  # overwritten
            reward, steps, last = 0.0, 0, t
            for k in range(n):
                j = t + k
                if j >= len(env) or (k > 0 and env[j][0][2] == -1):
                    break
                reward += gamma ** k * env[j][1]
                steps, last = steps + 1, j
                if env[j][2]:
                    break
            ref[(2 * t + e) % capacity] = (reward, gamma ** steps * (1 - env[last][2]),
                                           env[last][0][:3], states[1:])
    return ref


@pytest.mark.slow
@pytest.mark.parametrize("capacity", [100, 10])
def test_nstep_sample_matches_a_plain_reference(capacity):
    """capacity 10 wraps: the newest steps must not run on into the oldest slots."""
    from wayfinder_jax.agent.replay import replay_sample_nstep

    envs, n, gamma = _episodes_of_two_envs(), 3, 0.5
    buf = replay_init(capacity)
    for step in range(7):  # one vectorized step writes env 0 then env 1
        rows = [env[step] for env in envs]
        buf = replay_add(buf, Transition(
            states=jnp.asarray([r[0] for r in rows], jnp.int32), target=jnp.zeros((2, 2)),
            action=jnp.asarray([step, step]), reward=jnp.asarray([r[1] for r in rows]),
            terminated=jnp.asarray([r[2] for r in rows])))
    ref = _nstep_reference(envs, n, gamma, capacity)
    key = jax.random.key(1)
    got = replay_sample_nstep(key, buf, 64, n, 2, gamma)
    idx = np.asarray(jax.random.randint(key, (64,), 0, int(buf.size)))
    for b, i in enumerate(idx):
        reward, discount, history_t, history_tm1 = ref[int(i)]
        np.testing.assert_allclose(float(got.reward[b]), reward, rtol=1e-6)
        np.testing.assert_allclose(float(got.discount[b]), discount, rtol=1e-6)
        np.testing.assert_array_equal(np.asarray(got.history_t[b]), history_t)
        np.testing.assert_array_equal(np.asarray(got.history_tm1[b]), history_tm1)
    assert len(set(idx.tolist())) > 7
    # hand-derived: env 0's first step sums 1 + 0.5 x 2 + 0.25 x 4 and bootstraps x 0.125;
    # env 1's first step stops at the truncation after 2 steps (discount 0.25)
    if capacity == 100:
        assert ref[0][:2] == (3.0, 0.125) and ref[1][:2] == (16.0 + 0.5 * 32.0, 0.25)
        assert ref[6][:2] == (8.0, 0.0)  # env 0's goal step: terminated, no bootstrap


def test_nstep_of_one_is_the_one_step_sample():
    from wayfinder_jax.agent.replay import replay_sample_nstep

    buf = replay_add(replay_init(100), batch([10, 11, 12, 13]))
    one = replay_sample(jax.random.key(2), buf, 50)
    nstep = replay_sample_nstep(jax.random.key(2), buf, 50, 1, 2, 0.9)
    np.testing.assert_array_equal(nstep.history_t, one.history_t)
    np.testing.assert_array_equal(nstep.history_tm1, one.history_tm1)
    np.testing.assert_array_equal(nstep.reward, one.reward)
    np.testing.assert_allclose(nstep.discount, 0.9 * (1 - np.asarray(one.terminated)))
