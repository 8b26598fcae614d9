"""One seed trained over two devices (`TrainConfig.data_devices`, `agent.data_parallel`):
the refusals here, the two-device runs in a subprocess of two CPU devices (this process has
one)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from wayfinder_jax.agent.train_config import TrainConfig

REPO = Path(__file__).resolve().parents[2]


def test_a_split_that_leaves_a_remainder_is_refused():
    with pytest.raises(ValueError, match=r"data_devices 3 must divide .*num_envs 8, "
                                         r"batch_size 32 do not"):
        TrainConfig(map="mini", num_envs=8, batch_size=32, buffer_size=3 * 1024,
                    data_devices=3)
    with pytest.raises(ValueError, match="data_devices must be >= 1"):
        TrainConfig(map="mini", data_devices=0)


def test_more_devices_than_the_process_has_says_how_to_get_them(small_config, mini_grid):
    from wayfinder_jax.experiments.runner import TrainingRun

    config = TrainConfig(**{**small_config.to_json(), "hidden": tuple(small_config.hidden),
                            "region": None, "data_devices": 2})
    with pytest.raises(ValueError, match=r"data_devices 2: this process has 1 CPU device.*"
                                         r"wayfinder train --devices 2"):
        TrainingRun(config, grid=mini_grid)


TWO_DEVICES = """
import json, sys, tempfile
import jax, jax.numpy as jnp, numpy as np
from jax.sharding import PartitionSpec as P
assert jax.local_device_count() == 2
from wayfinder_jax.agent.dqn import create_learner, make_optimizer, update_step
from wayfinder_jax.agent.network import init_network
from wayfinder_jax.agent.replay import ObservedBatch
from wayfinder_jax.agent.train_config import TrainConfig
from wayfinder_jax.agent.train import make_network
from wayfinder_jax.base.devices import DATA, data_mesh
from wayfinder_jax.envs.env import Observation
from wayfinder_jax.experiments.runner import TrainingRun

out = {}
# 1. One update of a batch split over the devices is the update of the whole batch.
config = TrainConfig(map="mini", hidden=(32, 32), feature_dim=32)
net = make_network(config)
learner = jax.jit(lambda key: create_learner(net.apply, init_network(key, net, "cpu"),
                                            make_optimizer(1e-3)))(jax.random.key(0))
rng = np.random.default_rng(0)
def obs():
    return Observation(depth=jnp.asarray(rng.integers(0, 256, (8, 3, 36, 64), np.uint8)),
                       vector=jnp.asarray(rng.normal(size=(8, 12)).astype(np.float32)))
batch = ObservedBatch(obs_tm1=obs(), action=jnp.asarray(rng.integers(0, 20, 8)),
                      reward=jnp.asarray(rng.normal(size=8).astype(np.float32)),
                      discount=jnp.full(8, 0.9, jnp.float32), obs_t=obs())
whole, loss, *_ = jax.jit(update_step)(learner, batch)
split = jax.jit(jax.shard_map(lambda l, b: update_step(l, b, DATA)[:2], mesh=data_mesh(),
                              in_specs=(P(), P(DATA)), out_specs=(P(), P()), check_vma=False))
halves, split_loss = split(learner, batch)
out["update_max_diff"] = max(float(jnp.abs(a - b).max()) for a, b in zip(
    jax.tree.leaves(whole.params), jax.tree.leaves(halves.params)))
out["loss"] = [float(loss), float(split_loss)]

# 2. A small training over both devices: deterministic, the same network on each device,
# and a checkpoint written on two devices resumes there to the uninterrupted run.
small = json.loads(sys.argv[1])
run = TrainingRun(TrainConfig.from_json({**small, "data_devices": 2}))
straight, again = (run([0], show_progress=False)[0] for _ in range(2))
leaves = lambda tree: [np.asarray(x) for x in jax.tree.leaves(tree)]
out["deterministic"] = all(np.array_equal(a, b) for a, b in zip(
    leaves(straight.state), leaves(again.state)))
kernel = jax.tree.leaves(straight.state.learner.params)[0]
shards = [np.asarray(s.data) for s in kernel.addressable_shards]
out["same_on_each_device"] = len(shards) == 2 and np.array_equal(*shards)
out["envs_split"] = straight.state.env_state.state.sharding.spec == P(DATA)
with tempfile.TemporaryDirectory() as run_dir:
    run([0], run_dirs=[run_dir], max_chunks=1, show_progress=False)
    resumed = run.resume([run_dir], show_progress=False)[0]
out["resume_equal"] = all(np.array_equal(a, b) for a, b in zip(
    leaves(straight.state), leaves(resumed.state)))
state = straight.state
out["env_steps"] = int(state.env_steps)
out["episodes"] = int(state.episodes)
out["logged_episodes"] = sum(m["chunk_episodes"] for m in straight.metrics)
print(json.dumps(out))
"""


@pytest.mark.slow
def test_one_seed_over_two_devices(small_config):
    """Over two CPU devices (a subprocess): one gradient step on a batch split in halves is
    the step on the whole batch (to float rounding: the mean is summed in another order);
    a small `mini` training is deterministic, keeps one network on both devices, shards its
    envs along `DATA`, counts every device's steps and episodes, and a run stopped after
    its first chunk resumes to the uninterrupted run's state, bit for bit."""
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               PYTHONPATH=str(REPO))
    small = {**small_config.to_json(), "hidden": list(small_config.hidden),
             "val_paths_per_level": 0}  # no validation: the chunk's compile alone
    done = subprocess.run([sys.executable, "-c", TWO_DEVICES, json.dumps(small)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.splitlines()[-1])
    assert out["update_max_diff"] < 1e-6
    assert out["loss"][0] == pytest.approx(out["loss"][1], rel=1e-5)
    assert out["deterministic"] and out["same_on_each_device"] and out["resume_equal"]
    assert out["envs_split"]
    chunks = -(-small_config.total_timesteps // (small_config.chunk_iterations
                                                  * small_config.num_envs))
    assert out["env_steps"] == chunks * small_config.chunk_iterations * small_config.num_envs
    assert out["episodes"] == out["logged_episodes"] > 0
