"""The user cache directory for large generated data (depth caches, training paths, compiled
programs)."""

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


COMPILE_CACHE_MIN_S = 0.5
"""Programs whose compile took less are not kept (they cost little to compile again)."""


def use_compilation_cache() -> Path | None:
    """Keep XLA's compiled programs in `cache_dir()/jax` (JAX's persistent compilation
    cache), so a later command skips the compiles an earlier one paid for: a 1,000-path
    low-level eval on `neighborhood` goes from 7.7 s to 4.4-4.7 s (BENCHMARKS.md). The
    `wayfinder` command calls it before any JAX work; nothing changes when
    `JAX_COMPILATION_CACHE_DIR` (or `jax_compilation_cache_dir`) is already set. Returns the
    directory, or None when it left the setting alone. A cached program is the one the
    compiler would build, so results are bit-identical."""
    import jax

    if jax.config.jax_compilation_cache_dir:
        return None
    path = cache_dir() / "jax"
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", COMPILE_CACHE_MIN_S)
    return path
