"""The package imports its public names on first use: light imports stay light."""

from __future__ import annotations

import subprocess
import sys

import pytest

import wayfinder_jax
import wayfinder_jax.agent


def _modules_after(code: str) -> set[str]:
    code += "\nimport sys\nprint(' '.join(sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True).stdout
    return set(out.split())


def test_light_imports_do_not_start_jax():
    assert "jax" not in _modules_after("import wayfinder_jax.base.config")
    assert "jax" not in _modules_after("import wayfinder_jax")
    loaded = _modules_after("from wayfinder_jax.cli import build_parser\nbuild_parser()")
    assert "jax" not in loaded and "optax" not in loaded
    assert "jax" in _modules_after("from wayfinder_jax import WayFinderEnv")


@pytest.mark.parametrize("package", [wayfinder_jax, wayfinder_jax.agent])
def test_every_public_name_resolves_and_unknown_names_raise(package):
    for name in package.__all__:
        assert getattr(package, name) is not None
        assert name in dir(package)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        package.nope  # noqa: B018
    from wayfinder_jax.envs.env import WayFinderEnv

    assert wayfinder_jax.WayFinderEnv is WayFinderEnv
