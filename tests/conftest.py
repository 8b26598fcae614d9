"""Shared fixtures: a private cache directory and the `mini` grid cache, built once."""

from __future__ import annotations

import os
import tempfile

import pytest

# Set before any test imports the cache directory helper.
os.environ.setdefault("WAYFINDER_CACHE", tempfile.mkdtemp(prefix="wayfinder-test-cache-"))


@pytest.fixture(scope="session")
def mini_map():
    from wayfinder_jax import load_map

    return load_map("mini")


@pytest.fixture(scope="session")
def mini_grid(mini_map):
    from wayfinder_jax import load_grid

    return load_grid(mini_map, "cpu", show_progress=False)


@pytest.fixture(scope="session")
def mini_paths_file(tmp_path_factory, mini_grid):
    """A whole-map `mini` path set of 12 paths per level, levels 2-6 (60 paths)."""
    from wayfinder_jax import make_paths

    path = tmp_path_factory.mktemp("mini-paths") / "mini_all.npz"
    make_paths("mini", "all", 12, levels=range(2, 7), show_progress=False).save(path)
    return path
