"""One seed's training split over devices (`TrainConfig.data_devices` = D > 1).

Each device steps `num_envs / D` of the envs, keeps their transitions in its own
`buffer_size / D` slots of the replay buffer and samples `batch_size / D` of every gradient
batch from them; the gradients are averaged over the devices (`dqn.update_step`'s
`axis_name`), so the network, its target, the Adam state and the counters stay the same on
every device. In the `RunnerState` the envs and the buffer's slots are stacked along their
leading axis and sharded along `DATA`, device d holding block d; everything else is
replicated.

    fns = make_train(config)
    chunk = jax.jit(sharded_chunk(config, fns.chunk))  # (env_params, state) -> (state, m)
    state = jax.device_put(fns.init(key, env_params), state_shardings(config))
"""

from __future__ import annotations

from collections.abc import Callable

import jax
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from wayfinder_jax.agent.replay import ReplayBuffer
from wayfinder_jax.agent.train import RunnerState
from wayfinder_jax.agent.train_config import TrainConfig
from wayfinder_jax.base.devices import DATA, data_mesh


def training_mesh(config: TrainConfig):
    """The mesh of the run's `data_devices` devices (the first of this process's); a
    ValueError saying how to get more when the process has fewer."""
    devices = jax.local_devices()
    if len(devices) < config.data_devices:
        raise ValueError(
            f"data_devices {config.data_devices}: this process has {len(devices)} "
            f"{devices[0].platform.upper()} device(s); `wayfinder train --devices "
            f"{config.data_devices}` (or jax.config.update('jax_num_cpu_devices', "
            f"{config.data_devices}) before JAX starts) gives a CPU that many")
    return data_mesh(devices[:config.data_devices])


def state_specs(config: TrainConfig) -> RunnerState:
    """The `PartitionSpec`s of the run's `RunnerState` (a prefix tree of it): the envs
    (`env_state`, `episode_optimal`) and the buffer's slots along `DATA`, the rest whole."""
    whole = P()
    return RunnerState(learner=whole, buffer=ReplayBuffer(data=P(DATA), pos=whole, size=whole),
                       env_state=P(DATA), episode_optimal=P(DATA), key=whole,
                       env_steps=whole, episodes=whole, level=whole,
                       average=whole if config.average_decay > 0 else None)


def state_shardings(config: TrainConfig) -> RunnerState:
    """`state_specs` as `NamedSharding`s on the run's mesh (for `jax.device_put`, `jit`)."""
    mesh = training_mesh(config)
    return jax.tree.map(lambda spec: NamedSharding(mesh, spec), state_specs(config),
                        is_leaf=lambda x: isinstance(x, P))


def sharded_chunk(config: TrainConfig, chunk: Callable) -> Callable:
    """`chunk(env_params, state)` (`make_train(config).chunk`) run on each of the run's
    devices with its block of the envs and buffer (`state_specs`); the env params (cache,
    paths) are replicated and the metrics come back whole."""
    specs = state_specs(config)
    return jax.shard_map(chunk, mesh=training_mesh(config), in_specs=(P(), specs),
                         out_specs=(specs, P()), check_vma=False)
