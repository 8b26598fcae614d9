"""The user cache directory for large generated data (depth caches, training paths, compiled
programs)."""

from __future__ import annotations

import glob
import os
import sys
import warnings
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
    folder = cache_dir() / "jax"
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", COMPILE_CACHE_MIN_S)
    _repair_unreadable_entries(folder)
    return folder


UNREADABLE_ENTRY = "Error reading persistent compilation cache entry for '"
"""How JAX's warning for a cache entry it cannot read begins (`_cache_read` in
jax/_src/compiler.py; then `{module name}': {error}`). JAX compiles the program again but
never replaces the entry (its cache skips a key that exists), so without a repair every
later command warns and compiles again."""


def _repair_unreadable_entries(folder: Path) -> None:
    """From now on, JAX's warning for an unreadable entry in `folder` becomes a repair: the
    program's entries there that fail to read are removed (JAX then keeps the program it
    compiles) and one line says so; any other warning is shown as before."""
    previous = warnings.showwarning

    def showwarning(message, category, filename, lineno, file=None, line=None):
        text = str(message)
        removed = (remove_unreadable_entries(folder, text[len(UNREADABLE_ENTRY):].split("'")[0])
                   if text.startswith(UNREADABLE_ENTRY) else [])
        if not removed:
            previous(message, category, filename, lineno, file, line)
            return
        what = "an unreadable compiled program" if len(removed) == 1 else \
            f"{len(removed)} unreadable compiled programs"
        print(f"wayfinder: removed {what} from JAX's cache (it is compiled and kept again): "
              f"{', '.join(map(str, removed))}", file=sys.stderr)

    warnings.showwarning = showwarning


def remove_unreadable_entries(folder: Path, module: str) -> list[Path]:
    """Remove the entries of the program `module` in JAX's cache `folder`
    (`<module>-<sha256>-cache`) that fail to read as JAX reads them (decompress, split off
    the compile time); the removed paths. Nothing else in `folder` is touched."""
    try:
        from jax._src.compilation_cache import decompress_executable, extract_executable_and_time
    except ImportError:  # a JAX that reads its entries elsewhere: nothing is shown broken
        return []
    removed = []
    for entry in folder.glob(f"{glob.escape(module)}-{'[0-9a-f]' * 64}-cache"):
        try:
            extract_executable_and_time(decompress_executable(entry.read_bytes()))
        except OSError:
            continue  # unreadable to us too, but not shown to be broken: left alone
        except Exception:  # zstd and zlib raise their own error types
            entry.unlink(missing_ok=True)
            removed.append(entry)
    return removed
