"""Shared fixtures: a private cache directory, the `mini` grid cache built once, a small map
file; and the loopback model server (tests/highlevel/fake_llm_server.py) on the import path
of every area's tests.

The whole session keeps XLA's compiled programs in the private cache, as the `wayfinder`
command does (`use_compilation_cache`; in the private cache every program, however quick
its compile): a program met again under other argument shapes that it does not read (a
closed loop over another path set, the same pool of slots) is loaded, not compiled again,
whichever test compiled it first. Nothing else changes: a
cached program is the one the compiler builds.
"""

from __future__ import annotations

import atexit
import os
import shutil
import signal
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

# Set before any test imports the cache directory helper. The process that makes the folder
# (pytest's own, which xdist's workers and the tests' subprocesses inherit it from) removes it
# at exit: a run leaves nothing in the temp folder, and a cache the caller named is kept.
_TEST_CACHE = os.environ.get("WAYFINDER_TEST_CACHE")  # the folder pytest's own process made
if "WAYFINDER_CACHE" not in os.environ:
    _TEST_CACHE = tempfile.mkdtemp(prefix="wayfinder-test-cache-")
    os.environ["WAYFINDER_TEST_CACHE"] = _TEST_CACHE
    os.environ["WAYFINDER_CACHE"] = _TEST_CACHE
    # SB3's logger makes a dated folder in the temp folder unless told where.
    os.environ.setdefault("SB3_LOGDIR", os.path.join(_TEST_CACHE, "sb3"))
    atexit.register(shutil.rmtree, _TEST_CACHE, ignore_errors=True)
# Helper modules sit beside the tests that use them (pytest puts a test file's folder on the
# path); `fake_llm_server` is the one that tests of several areas import.
sys.path.insert(0, str(Path(__file__).resolve().parent / "highlevel"))

from wayfinder_jax.base.cachedir import use_compilation_cache  # noqa: E402  (after the cache dir)

use_compilation_cache()
if os.environ["WAYFINDER_CACHE"] == _TEST_CACHE:
    import jax

    # Every program is kept, not only those over `cachedir.COMPILE_CACHE_MIN_S`: the suite
    # compiles the same small programs in both workers and in many tests (fresh closures of
    # one function), and reading one back is cheaper than compiling it again (7:47 -> 6:58
    # for the suite, two quiet cores). A cache the caller named keeps the usual rule.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


@pytest.fixture(scope="session")
def mini_map():
    from wayfinder_jax import load_map

    return load_map("mini")


@pytest.fixture(scope="session")
def mini_grid(mini_map):
    from wayfinder_jax import load_grid

    return load_grid(mini_map, "cpu", show_progress=False)


@pytest.fixture
def mini_cache_copy(mini_grid, tmp_path, monkeypatch):
    """A copy of the `mini` grid cache in a private WAYFINDER_CACHE: the copy's folder (for
    tests that corrupt a cache)."""
    copy = tmp_path / "cache" / "grids" / mini_grid.path.name
    shutil.copytree(mini_grid.path, copy)
    monkeypatch.setenv("WAYFINDER_CACHE", str(tmp_path / "cache"))
    return copy


@pytest.fixture(scope="session")
def mini_paths_file(tmp_path_factory, mini_grid):
    """A whole-map `mini` path set of 12 paths per level, levels 2-6 (60 paths)."""
    from wayfinder_jax import make_paths

    path = tmp_path_factory.mktemp("mini-paths") / "mini_all.npz"
    make_paths("mini", "all", 12, levels=range(2, 7), show_progress=False).save(path)
    return path


@pytest.fixture(scope="session")
def small_world(mini_map):
    """A 15 x 15 m crop of `mini` (a tiny cache): (lo, hi, terrain) arrays."""
    sl = (slice(13, 28), slice(13, 28))
    return mini_map.lo[sl], mini_map.hi[sl], mini_map.terrain[sl]


@pytest.fixture
def write_small_map(small_world):
    """`write(path, name)`: `small_world` saved as a map file called `name`; returns path."""

    def write(path: Path, name: str, origin=(-7, -7)) -> Path:
        lo, hi, terrain = small_world
        np.savez_compressed(path, lo=lo, hi=hi, terrain=terrain, origin=np.asarray(origin),
                            name=np.asarray(name))
        return path

    return write


@pytest.fixture
def sigint_raises():
    """Ctrl-C raises KeyboardInterrupt during the test. Not a given: a shell without job
    control starts `python -m pytest ... &` with SIGINT ignored (POSIX), and the earlier
    Ctrl-C test, run that way, failed with DID NOT RAISE."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)
