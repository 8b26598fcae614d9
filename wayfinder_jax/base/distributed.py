"""Several processes as one JAX program (`jax.distributed`), and each process's share of a job.

    settings = ProcessSettings.from_environment(coordinator=None, num_processes=None,
                                                process_id=None)
    started = initialize(settings)        # before any JAX computation; False: one process
    mine = process_block(len(paths))      # this process's contiguous slice of the work
    if is_writer(): ...                   # process 0 writes the run directory, no one else
    todo = broadcast_json(todo)           # process 0's decision, on every process
    every = gather_json(my_results)       # each process's results, in process order

Settings come from the command line (`--coordinator HOST:PORT --num-processes N
--process-id I`) or from what `jax.distributed.initialize()` reads by itself: the
`JAX_COORDINATOR_ADDRESS` / `JAX_NUM_PROCESSES` / `JAX_PROCESS_ID` variables or a SLURM
allocation of more than one task (`SLURM_NTASKS`). Nothing set: one process, nothing started.
On CPU the collectives go over gloo (`jax_cpu_collectives_implementation`); on GPUs JAX picks
NCCL itself.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import jax
import numpy as np

INIT_TIMEOUT_S = 120  # how long a process waits for the others to join (jax's default: 300)
HEARTBEAT_TIMEOUT_S = 20  # a process silent this long is dead, and the others stop (jax: 100)
HEARTBEAT_VARIABLE = "WAYFINDER_HEARTBEAT_TIMEOUT_S"  # another value, in whole seconds


@dataclass(frozen=True)
class ProcessSettings:
    """Where the coordinator listens and who this process is; all None: one process."""

    coordinator: str | None = None
    num_processes: int | None = None
    process_id: int | None = None
    slurm: bool = False  # a SLURM allocation of several tasks names the rest

    @classmethod
    def from_environment(cls, coordinator=None, num_processes=None, process_id=None,
                         environ=None) -> ProcessSettings:
        """The command line's values, else the `JAX_*` variables; checked (ValueError)."""
        environ = os.environ if environ is None else environ
        coordinator = coordinator or environ.get("JAX_COORDINATOR_ADDRESS") or None
        if num_processes is None and environ.get("JAX_NUM_PROCESSES"):
            num_processes = _int_variable(environ, "JAX_NUM_PROCESSES")
        if process_id is None and environ.get("JAX_PROCESS_ID"):
            process_id = _int_variable(environ, "JAX_PROCESS_ID")
        if _slurm_tasks(environ) > 1 and None in (coordinator, num_processes, process_id):
            return cls(slurm=True)  # jax reads the allocation (and any JAX_* set) itself
        settings = cls(coordinator, num_processes, process_id)
        settings.check()
        return settings

    def check(self) -> None:
        given = [v is not None for v in (self.coordinator, self.num_processes, self.process_id)]
        if any(given) and not all(given):
            raise ValueError("--coordinator, --num-processes and --process-id go together "
                             f"(got coordinator={self.coordinator!r}, "
                             f"num_processes={self.num_processes}, "
                             f"process_id={self.process_id})")
        if self.coordinator is not None:
            host, _, port = self.coordinator.rpartition(":")
            if not host or not port.isdigit():
                raise ValueError(f"--coordinator {self.coordinator!r}: expected HOST:PORT")
            if self.num_processes < 1:
                raise ValueError(f"--num-processes {self.num_processes}: at least 1")
            if not 0 <= self.process_id < self.num_processes:
                raise ValueError(f"--process-id {self.process_id}: must be in "
                                 f"0..{self.num_processes - 1}")

    @property
    def explicit(self) -> bool:
        return self.coordinator is not None


def _int_variable(environ, name: str) -> int:
    try:
        return int(environ[name])
    except ValueError:
        raise ValueError(f"${name}={environ[name]!r} is not a whole number") from None


def _slurm_tasks(environ) -> int:
    try:
        return int(environ.get("SLURM_NTASKS", "1"))
    except ValueError:
        return 1


def initialize(settings: ProcessSettings) -> bool:
    """Join the other processes (blocks until all have joined, at most INIT_TIMEOUT_S);
    False when there is nothing to join. Call before the first JAX computation."""
    if not (settings.slurm or settings.explicit) or settings.num_processes == 1:
        return False
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    timeouts = {"initialization_timeout": INIT_TIMEOUT_S,
                "heartbeat_timeout_seconds": heartbeat_timeout_s(os.environ)}
    if settings.explicit:
        jax.distributed.initialize(settings.coordinator, settings.num_processes,
                                   settings.process_id, **timeouts)
    else:  # SLURM: jax reads the allocation itself
        jax.distributed.initialize(**timeouts)
    return True


def heartbeat_timeout_s(environ) -> int:
    """The seconds a silent process is waited for before the others stop:
    `$WAYFINDER_HEARTBEAT_TIMEOUT_S` when set (a whole number >= 1), else
    HEARTBEAT_TIMEOUT_S."""
    if HEARTBEAT_VARIABLE not in environ:
        return HEARTBEAT_TIMEOUT_S
    value = _int_variable(environ, HEARTBEAT_VARIABLE)
    if value < 1:
        raise ValueError(f"${HEARTBEAT_VARIABLE}={value}: at least 1 second")
    return value


def process_block(n: int, index: int | None = None, count: int | None = None) -> slice:
    """This process's contiguous share of `n` items: the first `n % count` processes take
    one more, so the blocks of processes 0..count-1 cover 0..n-1 in order, once each."""
    index = jax.process_index() if index is None else index
    count = jax.process_count() if count is None else count
    size, extra = divmod(n, count)
    start = index * size + min(index, extra)
    return slice(start, start + size + (index < extra))


def is_writer() -> bool:
    """Whether this process writes files (process 0; the only one without jax.distributed)."""
    return jax.process_index() == 0


def broadcast_json(value):
    """Process 0's JSON-able `value`, on every process (one process: `value` itself). Every
    process must call it at the same point."""
    if jax.process_count() == 1:
        return value
    from jax.experimental import multihost_utils

    data = _encoded(value) if is_writer() else np.zeros(0, np.uint8)
    size = int(np.asarray(multihost_utils.broadcast_one_to_all(
        np.array([data.size], np.int32)))[0])
    buffer = np.zeros(size, np.uint8)
    buffer[:data.size] = data
    return _decoded(np.asarray(multihost_utils.broadcast_one_to_all(buffer)))


def gather_json(value) -> list:
    """Every process's JSON-able `value`, in process order, on every process (one process:
    `[value]`). Every process must call it at the same point."""
    if jax.process_count() == 1:
        return [value]
    from jax.experimental import multihost_utils

    data = _encoded(value)
    sizes = np.asarray(multihost_utils.process_allgather(
        np.array([data.size], np.int32))).reshape(-1)
    buffer = np.zeros(int(sizes.max()), np.uint8)
    buffer[:data.size] = data
    every = np.asarray(multihost_utils.process_allgather(buffer))
    return [_decoded(every[i, :size]) for i, size in enumerate(sizes)]


def _encoded(value) -> np.ndarray:
    return np.frombuffer(json.dumps(value).encode(), np.uint8)


def _decoded(data: np.ndarray):
    return json.loads(bytes(data).decode())
