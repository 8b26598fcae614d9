"""Fixtures for the high-level input tests."""

import pytest

from wayfinder_jax.base.config import PRESETS


@pytest.fixture(scope="session")
def cpu_camera():
    return PRESETS["cpu"].camera


@pytest.fixture(scope="session")
def paper_camera():
    return PRESETS["paper"].camera
