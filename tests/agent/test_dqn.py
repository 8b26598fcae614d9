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


def test_target_actions_start_with_the_taken_one_and_are_distinct():
    from wayfinder_jax.agent.dqn import target_actions

    taken = jnp.array([0, 7, 19, 7], jnp.int32)
    picked = np.asarray(target_actions(jax.random.key(3), taken, 5))
    assert picked.shape == (4, 5) and (picked[:, 0] == np.asarray(taken)).all()
    assert all(len(set(row)) == 5 for row in picked) and picked.min() >= 0
    assert picked.max() < 20
    every = np.asarray(target_actions(jax.random.key(3), taken, 20))
    assert (np.sort(every, 1) == np.arange(20)).all()
    assert not np.array_equal(picked, np.asarray(target_actions(jax.random.key(4), taken, 5)))


@pytest.mark.parametrize("distance_weight, progress_weight", [(1.0, 0.0), (0.0, 1.0)])
def test_model_targets_match_stepping_the_env_with_every_action(small_trainer, distance_weight,
                                                                progress_weight):
    """Each action's target equals r + gamma (1 - terminated) max_a' Q_target(s') with
    (s', r, terminated) from `WayFinderEnv.transition`, including the timeout penalty, for
    the released reward and for the progress reward."""
    from wayfinder_jax.agent.dqn import model_targets
    from wayfinder_jax.agent.replay import Transition
    from wayfinder_jax.env import WayFinderEnv, observe

    env_params = small_trainer.env_params.replace(distance_weight=distance_weight,
                                                  progress_weight=progress_weight)
    net = small_trainer.net
    params = small_trainer.init(jax.random.key(0)).params
    n_states = env_params.next_state.shape[0]
    rng = np.random.default_rng(0)
    s_tm1 = rng.integers(0, n_states, 3)
    s_tm2 = np.array([rng.integers(0, n_states), -1, rng.integers(0, n_states)])
    xy = np.asarray(env_params.state_xy)
    # goal 2 m from the first state's cell: some actions reach it; the third is the last step
    target = np.stack([xy[s_tm1[0]] + [2.0, 0.0], xy[s_tm1[1]] + [60.0, 0.0],
                       xy[s_tm1[2]] + [0.0, 30.0]]).astype(np.float32)
    time_left = np.array([5, 5, 1])
    scale, gamma = 0.01, 0.99
    action = np.array([14, 3, 19])
    expected = np.zeros((3, 20))
    stored = np.zeros(3, np.float32)
    for b in range(3):
        history = jnp.array([s_tm1[b], s_tm2[b], -1], jnp.int32)
        state = small_trainer.init(jax.random.key(0)).env_state
        state = jax.tree_util.tree_map(lambda x: x[0], state).replace(
            state=jnp.int32(s_tm1[b]), history=history, goal=jnp.asarray(target[b]),
            target=jnp.asarray(target[b]), time=jnp.int32(10), max_steps=jnp.int32(
                10 + time_left[b]))
        for a in range(20):
            new, r, term, _, _ = WayFinderEnv.transition(state, a, env_params)
            obs = observe(env_params, new.history, new.target)
            q_next = float(net.apply(params, obs.depth[None], obs.vector[None]).max())
            expected[b, a] = scale * float(r) + gamma * (1.0 - float(term)) * q_next
            if a == action[b]:
                stored[b] = scale * float(r)
    states = np.stack([np.full(3, 0), s_tm1, s_tm2, np.full(3, -1)], 1).astype(np.int32)
    batch = Transition(states=jnp.asarray(states), target=jnp.asarray(target),
                       action=jnp.asarray(action, jnp.uint8), reward=jnp.asarray(stored),
                       terminated=jnp.zeros(3, bool))
    every = jnp.tile(jnp.arange(20, dtype=jnp.int32), (3, 1))
    got = np.asarray(model_targets(params, net, env_params, batch, every, gamma, scale))
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)
    assert (expected[0] > expected[1].max()).any()  # the near goal is reached by some moves
    shuffled = jnp.asarray(np.stack([rng.permutation(20)[:4] for _ in range(3)]), jnp.int32)
    picked = np.asarray(model_targets(params, net, env_params, batch, shuffled, gamma, scale))
    np.testing.assert_allclose(picked, np.take_along_axis(expected, np.asarray(shuffled), 1),
                               rtol=1e-5, atol=1e-6)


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


def test_mirrored_loss_is_the_loss_of_the_mirrored_network(small_trainer):
    """Mirroring a transition (both observations and the action) gives the loss that the
    network Q'(o)[a] = Q(mirror(o))[mirror(a)] has on the unmirrored one; mirror all-False
    is the plain loss."""
    from wayfinder_jax.agent.dqn import batch_loss
    from wayfinder_jax.agent.replay import Transition, gather
    from wayfinder_jax.env import MIRRORED_ACTION, mirror_observation

    env_params, net = small_trainer.env_params, small_trainer.net
    params = small_trainer.init(jax.random.key(0)).params
    target_params = small_trainer.init(jax.random.key(1)).params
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
    plain = batch_loss(params, target_params, net, env_params, batch, 0.9)[0]
    none = batch_loss(params, target_params, net, env_params, batch, 0.9,
                      mirror=jnp.zeros(6, bool))[0]
    mirrored = batch_loss(params, target_params, net, env_params, batch, 0.9,
                          mirror=jnp.ones(6, bool))[0]
    obs_tm1, obs_t = gather(env_params, batch)
    q_of = lambda p, o: net.apply(p, *jax.tree_util.tree_leaves(mirror_observation(o)))[
        :, MIRRORED_ACTION]
    q_tm1 = np.asarray(q_of(params, obs_tm1))[np.arange(6), np.asarray(batch.action)]
    target = (np.asarray(batch.reward) + 0.9 * (1 - np.asarray(batch.terminated))
              * np.asarray(q_of(target_params, obs_t)).max(1))
    td = np.abs(target - q_tm1)
    expected = np.where(td <= 1, 0.5 * td**2, td - 0.5).mean()
    np.testing.assert_allclose(float(none), float(plain), rtol=1e-6)
    np.testing.assert_allclose(float(mirrored), expected, rtol=1e-5)
    assert abs(float(mirrored) - float(plain)) > 1e-4
    centred = batch_loss(params, target_params, net, env_params, batch, 0.9,
                         shift=jnp.full((2, 6, 2), 2, jnp.int32), shift_pixels=2)[0]
    shifted = batch_loss(params, target_params, net, env_params, batch, 0.9,
                         shift=jnp.zeros((2, 6, 2), jnp.int32), shift_pixels=2)[0]
    np.testing.assert_allclose(float(centred), float(plain), rtol=1e-6)
    assert abs(float(shifted) - float(plain)) > 1e-4


def test_shift_depth_matches_a_numpy_edge_padded_crop():
    """Hand case: one 3 x 4 frame moved down one row and left one column (offsets (0, 2)
    with pixels 1), then a random batch against np.pad(mode="edge") + slicing."""
    from wayfinder_jax.agent.dqn import shift_depth

    frame = jnp.arange(12, dtype=jnp.float32).reshape(1, 1, 3, 4)
    moved = shift_depth(frame, jnp.array([[0, 2]], jnp.int32), 1)
    np.testing.assert_array_equal(moved[0, 0], [[1, 2, 3, 3], [1, 2, 3, 3], [5, 6, 7, 7]])
    rng = np.random.default_rng(0)
    depth = rng.uniform(0, 1, (5, 3, 6, 8)).astype(np.float32)
    offsets = rng.integers(0, 5, (5, 2)).astype(np.int32)
    padded = np.pad(depth, ((0, 0), (0, 0), (2, 2), (2, 2)), mode="edge")
    expected = np.stack([padded[b, :, dy:dy + 6, dx:dx + 8]
                         for b, (dy, dx) in enumerate(offsets)])
    np.testing.assert_array_equal(shift_depth(jnp.asarray(depth), jnp.asarray(offsets), 2),
                                  expected)
