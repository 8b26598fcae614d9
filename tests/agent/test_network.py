import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wayfinder_jax.agent.network import (
    PatchConv,
    QNetwork,
    flat_features,
    init_network,
    param_count,
)


def shapes(net, preset):
    return jax.eval_shape(lambda: init_network(jax.random.key(0), net, preset))["params"]


def test_paper_preset_flattens_25088_features():
    assert flat_features(144, 256) == 25_088
    released = shapes(QNetwork(feature_dim=256), "paper")
    assert released["Dense_0"]["kernel"].shape == (25_088, 256)
    paper = shapes(QNetwork(feature_dim=0), "paper")
    assert paper["Dense_0"]["kernel"].shape == (25_088 + 12, 128)


@pytest.mark.parametrize(("preset", "feature_dim", "count"), [
    ("paper", 0, 3_324_468), ("paper", 256, 6_568_756),
    ("cpu", 0, 145_972), ("cpu", 256, 211_764)])
def test_param_counts(preset, feature_dim, count):
    assert param_count(shapes(QNetwork(feature_dim=feature_dim), preset)) == count


@pytest.mark.slow
def test_output_shapes_batched_and_single():
    net = QNetwork()
    params = init_network(jax.random.key(0), net, "cpu")
    depth = jnp.zeros((5, 3, 36, 64))
    vec = jnp.zeros((5, 12))
    apply = jax.jit(net.apply)
    assert apply(params, depth, vec).shape == (5, 20)
    assert apply(params, depth[0], vec[0]).shape == (20,)


@pytest.mark.slow
def test_patch_conv_matches_flax_conv():
    x = jax.random.uniform(jax.random.key(1), (2, 36, 64, 3))
    for feats, k, s in ((32, 8, 4), (4, 3, 1)):
        conv, ref = PatchConv(feats, k, s), nn.Conv(feats, (k, k), (s, s), padding="VALID")
        params = {"params": {"kernel": jax.random.normal(jax.random.key(2), (k, k, 3, feats)),
                             "bias": jnp.arange(feats, dtype=jnp.float32)}}
        both = jax.jit(lambda p, x, conv=conv, ref=ref: (conv.apply(p, x), ref.apply(p, x)))
        got, want = both(params, x)
        np.testing.assert_allclose(got, want, atol=1e-4)


def test_observe_emits_the_goal_frame_the_network_consumes(mini_grid):
    """`observe_history(goal_frame="body")` is `body_frame_vector` of the released world
    features (to float32 rounding: XLA fuses it with the gather here; in the jitted policy
    programs the bits are those of the network-side transform it replaced, which the golden
    tests check); the network takes the vector as given and has no frame of its own."""
    from wayfinder_jax.envs.env import WayFinderEnv, body_frame_vector, observe_history
    from wayfinder_jax.paths.generate import make_paths

    params = WayFinderEnv.make_params(mini_grid, make_paths("mini", "all", 2, levels=range(2, 4),
                                                            show_progress=False
                                                            ).to_pathset(mini_grid))
    history = jnp.asarray([[5, 9, 13], [40, -1, -1], [101, 97, 93]], jnp.int32)
    target = jnp.asarray([[3.0, -4.0], [-9.0, 6.0], [0.0, 0.0]], jnp.float32)
    both = jax.jit(jax.vmap(lambda h, t: (observe_history(params, h, t),
                                          observe_history(params, h, t, goal_frame="body"))))
    world, body = both(history, target)
    np.testing.assert_allclose(body.vector, body_frame_vector(world.vector), atol=1e-6)
    np.testing.assert_array_equal(body.depth, world.depth)
    assert not np.allclose(body.vector, world.vector)
    assert (body.vector[1, 4:] == 0).all()  # empty frames stay 0
    assert "goal_frame" not in {f.name for f in dataclasses.fields(QNetwork)}
    with pytest.raises(ValueError, match="goal_frame 'ego'"):
        observe_history(params, history[0], target[0], goal_frame="ego")


@pytest.mark.slow
def test_uint8_depth_is_scaled_in_the_network_bit_for_bit():
    """uint8 depth gives exactly the Q-values of the old float path (x / 255 in the env)."""
    net = QNetwork()
    params = init_network(jax.random.key(1), net, "cpu")
    rng = np.random.default_rng(0)
    depth = jnp.asarray(rng.integers(0, 256, (4, 3, 36, 64)), jnp.uint8)
    vector = jnp.asarray(rng.uniform(0.1, 1.0, (4, 12)), jnp.float32)
    apply = jax.jit(net.apply)
    q_uint8 = np.asarray(apply(params, depth, vector))
    q_float = np.asarray(apply(params, depth.astype(jnp.float32) / 255.0, vector))
    np.testing.assert_array_equal(q_uint8, q_float)
    # float input is taken as already scaled, not divided again
    assert not np.allclose(q_float, apply(params, depth.astype(jnp.float32), vector))
