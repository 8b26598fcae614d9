import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wayfinder_jax.agent.dqn import huber, linear_epsilon, q_learning_loss


def test_terminated_does_not_bootstrap_truncated_does():
    q_tm1, a, r, q_t = jnp.array([1.0, 2.0]), 1, -1.0, jnp.array([3.0, 5.0])
    loss, td = q_learning_loss(q_tm1, a, r, 0.99 * (1 - 1.0), q_t)  # terminated
    assert float(td) == pytest.approx(-3.0) and float(loss) == pytest.approx(2.5)
    loss, td = q_learning_loss(q_tm1, a, r, 0.99 * (1 - 0.0), q_t)  # truncated / running
    assert float(td) == pytest.approx(-1 + 0.99 * 5 - 2) and float(loss) == pytest.approx(1.45)


def test_quadratic_region_double_dqn_and_vmap():
    loss, td = q_learning_loss(jnp.array([0.0, 0.5]), 0, 0.2, 0.5, jnp.array([0.4, 0.1]))
    assert float(td) == pytest.approx(0.4) and float(loss) == pytest.approx(0.08)
    # double DQN: the online net picks action 1, the target net values it
    _, td = q_learning_loss(jnp.array([0.0]), 0, 0.0, 1.0, jnp.array([0.4, 0.1]),
                            jnp.array([0.0, 9.0]))
    assert float(td) == pytest.approx(0.1)
    batched = jax.vmap(q_learning_loss)(jnp.ones((3, 2)), jnp.array([0, 1, 0]),
                                        jnp.zeros(3), jnp.array([0.0, 0.99, 0.99]),
                                        jnp.full((3, 2), 2.0))
    np.testing.assert_allclose(batched[1], [-1.0, 0.98, 0.98], rtol=1e-6)
    assert float(huber(jnp.float32(-3.0))) == 2.5


def test_linear_epsilon_matches_sb3():
    assert float(linear_epsilon(0, 1000, 0.1, 1.0, 0.05)) == 1.0
    assert float(linear_epsilon(50, 1000, 0.1, 1.0, 0.05)) == pytest.approx(0.525)
    assert float(linear_epsilon(900, 1000, 0.1, 1.0, 0.05)) == pytest.approx(0.05)
