import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from wayfinder_jax.agent.dqn import double_q_learning, linear_epsilon, q_learning


def test_terminated_does_not_bootstrap_truncated_does():
    q_tm1, a, r, q_t = jnp.array([1.0, 2.0]), 1, -1.0, jnp.array([3.0, 5.0])
    td = q_learning(q_tm1, a, r, 0.99 * (1 - 1.0), q_t)  # terminated: -1 - 2
    assert float(td) == pytest.approx(-3.0) and float(optax.huber_loss(td)) == 2.5
    td = q_learning(q_tm1, a, r, 0.99 * (1 - 0.0), q_t)  # truncated or running: -1 + 4.95 - 2
    assert float(td) == pytest.approx(1.95) and float(optax.huber_loss(td)) == pytest.approx(
        1.45)


def test_quadratic_region_double_q_learning_and_vmap():
    td = q_learning(jnp.array([0.0, 0.5]), 0, 0.2, 0.5, jnp.array([0.4, 0.1]))
    assert float(td) == pytest.approx(0.4) and float(optax.huber_loss(td)) == pytest.approx(
        0.08)
    # double Q-learning: the selector (online net) picks action 1, the target net values it
    td = double_q_learning(jnp.array([0.0]), 0, 0.0, 1.0, jnp.array([0.4, 0.1]),
                           jnp.array([0.0, 9.0]))
    assert float(td) == pytest.approx(0.1)
    batched = jax.vmap(q_learning)(jnp.ones((3, 2)), jnp.array([0, 1, 0]), jnp.zeros(3),
                                   jnp.array([0.0, 0.99, 0.99]), jnp.full((3, 2), 2.0))
    np.testing.assert_allclose(batched, [-1.0, 0.98, 0.98], rtol=1e-6)


def test_ranks_are_checked_at_trace_time():
    with pytest.raises(ValueError, match=r"q_tm1 must have rank 1 .* vmap over the batch"):
        q_learning(jnp.ones((3, 2)), jnp.zeros(3, jnp.int32), jnp.zeros(3), jnp.ones(3),
                   jnp.ones((3, 2)))
    with pytest.raises(ValueError, match="q_t_selector must have rank 1"):
        double_q_learning(jnp.ones(2), 0, 0.0, 1.0, jnp.ones(2), jnp.ones((1, 2)))


def test_linear_epsilon_matches_sb3():
    assert float(linear_epsilon(0, 1000, 0.1, 1.0, 0.05)) == 1.0
    assert float(linear_epsilon(50, 1000, 0.1, 1.0, 0.05)) == pytest.approx(0.525)
    assert float(linear_epsilon(900, 1000, 0.1, 1.0, 0.05)) == pytest.approx(0.05)


def test_learning_rate_falls_linearly_to_the_final_value():
    from wayfinder_jax.agent.dqn import make_optimizer

    opt = make_optimizer(1e-2, 10.0, final_learning_rate=1e-3, decay_updates=10)
    x = jnp.float32(0.0)
    state = opt.init(x)
    steps = []
    for _ in range(14):  # a constant gradient: each Adam step moves by the step size
        update, state = opt.update(jnp.float32(1.0), state, x)
        steps.append(-float(update))
    np.testing.assert_allclose(steps[0], 1e-2, rtol=1e-4)
    np.testing.assert_allclose(steps[5], 1e-2 + 0.5 * (1e-3 - 1e-2), rtol=1e-4)
    np.testing.assert_allclose(steps[10:], 1e-3, rtol=1e-4)
    constant = make_optimizer(1e-2, 10.0)
    state = constant.init(x)
    for _ in range(12):
        update, state = constant.update(jnp.float32(1.0), state, x)
    np.testing.assert_allclose(-float(update), 1e-2, rtol=1e-4)


@pytest.mark.slow
def test_mirrored_loss_is_the_loss_of_the_mirrored_network(small_run):
    """Mirroring a transition (both observations and the action) gives the loss that the
    network Q'(o)[a] = Q(mirror(o))[mirror(a)] has on the unmirrored one; mirror all-False
    is the plain loss. The shipped network (no initialisation to compile) and a scaled copy
    as the target; each piece jitted (op by op, JAX compiled some 260 kernels)."""
    from wayfinder_jax.agent.dqn import batch_loss
    from wayfinder_jax.agent.mirror import MIRRORED_ACTION, mirror_observation, mirror_where
    from wayfinder_jax.agent.policy import load_policy
    from wayfinder_jax.agent.replay import ObservedBatch, Transition, gather

    shipped = load_policy()
    env_params, net, params = small_run.env_params, shipped.net, shipped.params
    target_params = jax.tree_util.tree_map(lambda x: 0.5 * x, params)
    n_states = env_params.next_state.shape[0]
    rng = np.random.default_rng(1)
    states = np.stack([rng.integers(0, n_states, 6) for _ in range(3)] + [np.full(6, -1)], 1)
    xy = np.asarray(env_params.state_xy)
    batch = Transition(states=jnp.asarray(states, jnp.int32),
                       target=jnp.asarray(xy[states[:, 0]] + rng.normal(0, 20, (6, 2)),
                                          jnp.float32),
                       action=jnp.asarray(rng.integers(0, 20, 6), jnp.uint8),
                       reward=jnp.asarray(rng.normal(0, 1, 6), jnp.float32),
                       terminated=jnp.asarray([False, True] * 3))
    obs_tm1, obs_t = jax.jit(gather)(env_params, batch)
    action = batch.action.astype(jnp.int32)
    discount = 0.9 * (1.0 - batch.terminated.astype(jnp.float32))

    @jax.jit
    def loss_of(mirror):
        o_tm1, a = mirror_where(mirror, obs_tm1, action)
        o_t, _ = mirror_where(mirror, obs_t, action)
        return batch_loss(params, target_params, net.apply,
                          ObservedBatch(o_tm1, a, batch.reward, discount, o_t))[0]

    plain = jax.jit(lambda: batch_loss(params, target_params, net.apply, ObservedBatch(
        obs_tm1, action, batch.reward, discount, obs_t))[0])()
    q_of = jax.jit(lambda p, o: net.apply(p, *jax.tree_util.tree_leaves(
        mirror_observation(o)))[:, MIRRORED_ACTION])
    q_tm1 = np.asarray(q_of(params, obs_tm1))[np.arange(6), np.asarray(batch.action)]
    target = (np.asarray(batch.reward) + 0.9 * (1 - np.asarray(batch.terminated))
              * np.asarray(q_of(target_params, obs_t)).max(1))
    td = np.abs(target - q_tm1)
    expected = np.where(td <= 1, 0.5 * td**2, td - 0.5).mean()
    mirrored = loss_of(jnp.ones(6, bool))
    np.testing.assert_allclose(float(loss_of(jnp.zeros(6, bool))), float(plain), rtol=1e-6)
    np.testing.assert_allclose(float(mirrored), expected, rtol=1e-5)
    assert abs(float(mirrored) - float(plain)) > 1e-4
