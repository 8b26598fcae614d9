import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wayfinder_jax.agent import policy as policy_mod
from wayfinder_jax.agent.network import QNetwork, init_network
from wayfinder_jax.agent.policy import act, load_policy, save_policy
from wayfinder_jax.envs.env import Observation


def test_missing_default_policy_says_how_to_train(monkeypatch, tmp_path):
    monkeypatch.setattr(policy_mod, "DEFAULT_POLICY", tmp_path / "policy.msgpack")
    with pytest.raises(ValueError, match="wayfinder train --map neighborhood"):
        load_policy()


def test_mismatched_checkpoint_is_rejected(tmp_path):
    params = init_network(jax.random.key(0), QNetwork(feature_dim=0), "cpu")
    path = save_policy(tmp_path / "p.msgpack", params, {"feature_dim": 256, "preset": "cpu"})
    with pytest.raises(ValueError, match="do not match the network"):
        load_policy(path)
    (tmp_path / "junk.msgpack").write_bytes(b"not msgpack at all")
    with pytest.raises(ValueError, match="not a wayfinder policy"):
        load_policy(tmp_path / "junk.msgpack")


@pytest.mark.slow
def test_round_trip_and_batched_greedy_act(tmp_path):
    net = QNetwork(feature_dim=256)
    params = init_network(jax.random.key(3), net, "cpu")
    policy = load_policy(save_policy(tmp_path / "p.msgpack", params,
                                     {"feature_dim": 256, "preset": "cpu"}))
    obs = Observation(depth=jax.random.uniform(jax.random.key(0), (6, 3, 36, 64)),
                      vector=jnp.full((6, 12), 0.5))
    expected = jnp.argmax(jax.jit(net.apply)(params, obs.depth, obs.vector), -1)
    actions = act(policy, obs)
    assert actions.shape == (6,) and actions.dtype == jnp.int32
    assert (actions == expected).all()


def test_policy_config_selects_goal_frame(tmp_path):
    params = init_network(jax.random.key(3), QNetwork(), "cpu")
    body = load_policy(save_policy(tmp_path / "b.msgpack", params,
                                   {"feature_dim": 256, "preset": "cpu", "goal_frame": "body"}))
    world = load_policy(save_policy(tmp_path / "w.msgpack", params, {"preset": "cpu"}))
    assert body.goal_frame == "body" and world.goal_frame == "world"
    assert body.net == world.net  # the frame is the observation's, not the network's


@pytest.mark.parametrize("change, message", [
    (lambda p, c: (jax.tree_util.tree_map(lambda x: np.full_like(x, np.nan), p), c),
     "NaN or infinite"),
    (lambda p, c: (jax.tree_util.tree_map(lambda x: np.asarray(x).astype(np.int32), p), c),
     "dtype int32"),
    (lambda p, c: (p, {**c, "goal_frame": "bogus"}), "goal_frame must be one of"),
    (lambda p, c: (p, {**c, "feature_dim": "256"}), "feature_dim must be an integer"),
])
def test_a_bad_policy_file_is_refused_at_load(tmp_path, change, message):
    shipped = load_policy()
    params, config = change(jax.device_get(shipped.params), shipped.config)
    save_policy(tmp_path / "bad.msgpack", params, config)
    with pytest.raises(ValueError, match=message):
        load_policy(tmp_path / "bad.msgpack")
