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
