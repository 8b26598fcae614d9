"""Register the `WayFinder-<map>` gymnax ids whenever gymnax is installed, without importing
gymnax (about 1-3 s) until the user does: a one-shot finder runs `wayfinder_jax.gymnax`
right after `gymnax` itself has been imported."""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys


class _AfterGymnax(importlib.abc.MetaPathFinder):
    """Finds `gymnax` through the other finders and registers once it has executed."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname != "gymnax":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec("gymnax")
        if spec is None or spec.loader is None:
            return spec
        exec_module = spec.loader.exec_module

        def exec_then_register(module):
            exec_module(module)
            importlib.import_module("wayfinder_jax.gymnax")

        spec.loader.exec_module = exec_then_register
        return spec


def install() -> None:
    """Register now if gymnax is imported, later if it is installed, never otherwise."""
    if "gymnax" in sys.modules:
        importlib.import_module("wayfinder_jax.gymnax")
    elif importlib.util.find_spec("gymnax") is not None and not any(
            isinstance(f, _AfterGymnax) for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterGymnax())
