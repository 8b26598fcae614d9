"""The user cache directory for large generated data (depth caches, training paths)."""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """`$WAYFINDER_CACHE`, else `$XDG_CACHE_HOME/wayfinder-jax`, else `~/.cache/wayfinder-jax`."""
    if os.environ.get("WAYFINDER_CACHE"):
        root = Path(os.environ["WAYFINDER_CACHE"])
    else:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        root = Path(base) / "wayfinder-jax"
    if root.exists() and not root.is_dir():
        raise ValueError(f"the cache directory {root} is a file; point WAYFINDER_CACHE at a "
                         f"directory")
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"the cache directory {root} cannot be created ({err.strerror}); "
                         f"point WAYFINDER_CACHE at a writable directory") from err
    return root
