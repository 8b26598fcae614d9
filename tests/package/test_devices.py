"""The device mesh and the process settings: `--devices`, `ProcessSettings` checks, each
process's block of work, and the env stepped by two localhost `jax.distributed` processes
against one process on as many devices."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest
from localhost_processes import coordinator_address, finished_output

from wayfinder_jax.base.distributed import (
    ProcessSettings,
    heartbeat_timeout_s,
    initialize,
    process_block,
)


@pytest.mark.parametrize("count", [1, 2, 3, 5])
def test_process_blocks_cover_the_items_once_in_order_sizes_within_one(count):
    for n in range(0, 23):
        blocks = [process_block(n, i, count) for i in range(count)]
        items = [k for b in blocks for k in range(n)[b]]
        assert items == list(range(n))
        sizes = [b.stop - b.start for b in blocks]
        assert max(sizes) - min(sizes) <= 1 and sizes == sorted(sizes, reverse=True)


def test_process_block_by_hand():
    # 10 items over 3 processes: 4, 3, 3.
    assert [process_block(10, i, 3) for i in range(3)] == [slice(0, 4), slice(4, 7),
                                                            slice(7, 10)]


def test_settings_from_the_command_line_and_the_environment():
    assert ProcessSettings.from_environment(environ={}) == ProcessSettings()
    env = {"JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234", "JAX_NUM_PROCESSES": "4",
           "JAX_PROCESS_ID": "3"}
    assert ProcessSettings.from_environment(environ=env) == ProcessSettings("10.0.0.1:1234", 4, 3)
    # the command line wins over the environment
    given = ProcessSettings.from_environment("h:1", 2, 0, environ=env)
    assert given == ProcessSettings("h:1", 2, 0)
    assert ProcessSettings.from_environment(environ={"SLURM_NTASKS": "8"}).slurm
    assert not ProcessSettings.from_environment(environ={"SLURM_NTASKS": "1"}).slurm


@pytest.mark.parametrize("args, message", [
    (("h:1", None, None), "go together"),
    ((None, 2, 0), "go together"),
    (("h", 2, 0), "HOST:PORT"),
    (("h:x", 2, 0), "HOST:PORT"),
    (("h:1", 0, 0), "at least 1"),
    (("h:1", 2, 2), "0..1"),
    (("h:1", 2, -1), "0..1"),
])
def test_bad_settings_are_named(args, message):
    with pytest.raises(ValueError, match=message):
        ProcessSettings.from_environment(*args, environ={})


def test_a_garbled_variable_is_named():
    with pytest.raises(ValueError, match=r"\$JAX_NUM_PROCESSES='two'"):
        ProcessSettings.from_environment(environ={"JAX_COORDINATOR_ADDRESS": "h:1",
                                                  "JAX_NUM_PROCESSES": "two"})


def test_the_heartbeat_timeout_is_20_s_or_the_variable():
    assert heartbeat_timeout_s({}) == 20
    assert heartbeat_timeout_s({"WAYFINDER_HEARTBEAT_TIMEOUT_S": "45"}) == 45
    with pytest.raises(ValueError, match=r"\$WAYFINDER_HEARTBEAT_TIMEOUT_S='soon'"):
        heartbeat_timeout_s({"WAYFINDER_HEARTBEAT_TIMEOUT_S": "soon"})
    with pytest.raises(ValueError, match="at least 1 second"):
        heartbeat_timeout_s({"WAYFINDER_HEARTBEAT_TIMEOUT_S": "0"})


def test_one_process_starts_nothing():
    assert initialize(ProcessSettings()) is False
    assert initialize(ProcessSettings("127.0.0.1:1", 1, 0)) is False


def test_devices_flag_is_checked_before_any_work(capsys):
    from wayfinder_jax.base.devices import use_cpu_devices
    from wayfinder_jax.cli import build_parser

    with pytest.raises(SystemExit) as stop:
        build_parser().parse_args(["maps", "--devices", "0"])
    assert stop.value.code == 2 and "--devices" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--devices 0"):
        use_cpu_devices(0)


# One user's script: random actions in 8 envs of `mini` for 30 steps, the envs split over the
# global `DATA` axis; each env draws from its own key, so the split changes nothing but the
# order of the final sum. Prints the sum of rewards and observations, and this process's
# share of the envs.
ROLLOUT = textwrap.dedent("""
    import json, sys
    import jax, jax.numpy as jnp, numpy as np
    from jax.sharding import NamedSharding, PartitionSpec as P
    from wayfinder_jax.base.devices import DATA, data_mesh, use_cpu_devices
    from wayfinder_jax.base.distributed import ProcessSettings, initialize, process_block

    coordinator, processes, index, local_devices = sys.argv[1:5]
    use_cpu_devices(int(local_devices))
    if coordinator != "-":
        initialize(ProcessSettings(coordinator, int(processes), int(index)))
    from wayfinder_jax import WayFinderEnv, load_grid, make_paths
    grid = load_grid("mini", "cpu", show_progress=False)
    paths = make_paths("mini", "all", 4, levels=range(2, 5), show_progress=False)
    params = WayFinderEnv.make_params(grid, paths.to_pathset(grid))
    env = WayFinderEnv(params)

    def rollout(keys, params):
        _, states = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
        def body(carry, t):
            states, acc = carry
            ks = jax.vmap(lambda k: jax.random.split(jax.random.fold_in(k, t)))(keys)
            actions = jax.vmap(lambda k: jax.random.randint(k, (), 0, 20))(ks[:, 0])
            obs, states, reward, *_ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                ks[:, 1], states, actions, params)
            acc = acc + obs.depth.sum(dtype=jnp.float32) + obs.vector.sum() + reward.sum()
            return (states, acc), None
        (_, acc), _ = jax.lax.scan(body, (states, jnp.zeros((), jnp.float32)), jnp.arange(30))
        return acc

    mesh = data_mesh(jax.devices())
    every = jax.jit(jax.shard_map(lambda k, p: jax.lax.psum(rollout(k, p), DATA), mesh=mesh,
                                  in_specs=(P(DATA), P()), out_specs=P(), check_vma=False))
    keys = np.asarray(jax.random.key_data(jax.random.split(jax.random.key(7), 8)))
    mine = process_block(8, jax.process_index(), jax.process_count())
    keys = jax.make_array_from_process_local_data(NamedSharding(mesh, P(DATA)), keys[mine])
    params = jax.device_put(params, NamedSharding(mesh, P()))
    total = every(keys, params)
    print(json.dumps({"total": float(total), "devices": jax.device_count(),
                      "processes": jax.process_count(), "envs": [mine.start, mine.stop]}))
""")


def _run_rollout(*argv):
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    return subprocess.Popen([sys.executable, "-c", ROLLOUT, *map(str, argv)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _result(process) -> dict:
    return json.loads(finished_output(process, "a rollout process").strip().splitlines()[-1])


@pytest.mark.slow  # three processes start JAX: the several-process tests run in the whole suite
def test_two_localhost_processes_step_the_envs_of_one_process_on_two_devices(mini_grid):
    coordinator = coordinator_address()
    workers = [_run_rollout(coordinator, 2, i, 1) for i in range(2)]
    reference = _result(_run_rollout("-", 1, 0, 2))
    results = [_result(w) for w in workers]
    assert reference["devices"] == 2 and reference["processes"] == 1
    assert [r["envs"] for r in results] == [[0, 4], [4, 8]]
    for r in results:  # both see the global sum, equal to one process on as many devices
        assert r["devices"] == 2 and r["processes"] == 2
        assert r["total"] == pytest.approx(reference["total"], rel=1e-6)
    assert reference["total"] != 0.0
