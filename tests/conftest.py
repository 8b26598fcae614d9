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
