"""Lazy public names for a package `__init__` (PEP 562): import a name's module on first use."""

from __future__ import annotations

import importlib


def lazy_exports(package: str, namespace: dict, exports: dict[str, str]):
    """`(__getattr__, __dir__)` for the package whose globals are `namespace`; `exports` maps
    each public name to the module that defines it. A name, once imported, is cached in the
    namespace, so later lookups skip `__getattr__`."""

    def __getattr__(name: str):
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(exports[name]), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__
