"""Whether this process is a child forked after JAX started in its parent (JAX deadlocks
there).

`import wayfinder_jax` installs the fork hook, so the answer holds in the child of any
process that imported any part of the package, whichever module builds an env in the child;
the hook reads JAX's own state at the fork (has it created its backends?), not which of our
modules were imported. A parent that never imported `wayfinder_jax` has no hook: its
forked children are not recognised."""

from __future__ import annotations

import os
import sys

_forked_after_jax = False
_installed = False


def _jax_started() -> bool:
    """Whether JAX has created its backends in this process; read without JAX's lock (a
    thread of the parent may have held it at the fork), and True when this JAX keeps them
    elsewhere (the safe side)."""
    bridge = sys.modules.get("jax._src.xla_bridge")
    if bridge is None:
        return False
    backends = getattr(bridge, "_backends", None)
    return True if backends is None else bool(backends)


def _note_fork() -> None:
    global _forked_after_jax
    _forked_after_jax = _jax_started()


def forked_after_jax() -> bool:
    """True in a process forked after JAX started in its parent."""
    return _forked_after_jax


def install() -> None:
    """Run `_note_fork` in every child forked from now on (once; POSIX only)."""
    global _installed
    if not _installed and hasattr(os, "register_at_fork"):
        os.register_at_fork(after_in_child=_note_fork)
        _installed = True
