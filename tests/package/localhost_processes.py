"""Bounded localhost processes for the tests of `jax.distributed` (test_devices.py,
test_processes.py): a free port for the coordinator, and a process's output once it ends."""

from __future__ import annotations

import socket
import subprocess

import pytest

TIMEOUT_S = 150
"""A bound, not a speed target: about 10-20 s a process on quiet cores, 30-60 s loaded."""


def coordinator_address() -> str:
    """`127.0.0.1:PORT` on a port free now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"127.0.0.1:{s.getsockname()[1]}"


def finished_output(process: subprocess.Popen, what: str, timeout: float = TIMEOUT_S) -> str:
    """`process`'s stdout once it has ended with status 0; the test fails (naming `what`
    and the end of its stderr) when it fails or runs past `timeout` seconds (then killed)."""
    try:
        out, err = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
        pytest.fail(f"{what} ran past {timeout} s:\n{err[-2000:]}")
    assert process.returncode == 0, err[-3000:]
    return out
