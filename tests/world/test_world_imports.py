"""`wayfinder_jax/world/` imports nothing above it: only world/ itself and the low-level
shared modules below every layer. Imports are read with `ast` (every `import` and
`from ... import`, at any depth, including function-local and TYPE_CHECKING ones)."""

from __future__ import annotations

import ast
from pathlib import Path

import wayfinder_jax

PACKAGE = Path(wayfinder_jax.__file__).resolve().parent
WORLD = PACKAGE / "world"
ALLOWED = {
    "wayfinder_jax.cachedir",  # the user cache directory (grid caches)
    "wayfinder_jax.config",  # constants every layer shares (actions, camera, presets)
    "wayfinder_jax.devices",  # sharding the cache build over CPU devices
    "wayfinder_jax.npzfile",  # .npz member headers read before inflating (map loading)
    "wayfinder_jax.progress",  # progress bars (cache build)
    "wayfinder_jax.rundir",  # write_atomic (the cache's verified stamps)
}
"""What world/ may import from outside itself: what it imports today, all below it."""


def _absolute(node: ast.ImportFrom, module: Path) -> str:
    """The absolute module a `from` import names (relative ones resolved against `module`)."""
    if node.level == 0:
        return node.module or ""
    parts = list(module.relative_to(PACKAGE.parent).with_suffix("").parts)
    base = parts[:len(parts) - node.level]
    return ".".join(base + ([node.module] if node.module else []))


def imported_modules(path: Path, source: str | None = None) -> set[str]:
    """Every module the file `path` (or `source` as if it were there) imports (for
    `from m import a`: `m`, and `m.a` when that is a module of the package, so
    `from wayfinder_jax import paths` counts as the paths one)."""
    found = set()
    source = path.read_text() if source is None else source
    for node in ast.walk(ast.parse(source, str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            module = _absolute(node, path)
            found.add(module)
            for alias in node.names:
                sub = PACKAGE.parent.joinpath(*f"{module}.{alias.name}".split("."))
                if sub.with_suffix(".py").exists() or (sub / "__init__.py").exists():
                    found.add(f"{module}.{alias.name}")
    return found


def outside_world(path: Path, source: str | None = None) -> set[str]:
    """The wayfinder_jax modules outside world/ that `path` imports and may not."""
    return {m for m in imported_modules(path, source)
            if (m == "wayfinder_jax" or m.startswith("wayfinder_jax."))
            and not (m == "wayfinder_jax.world" or m.startswith("wayfinder_jax.world."))
            and m not in ALLOWED}


def test_world_imports_nothing_above_it():
    modules = sorted(WORLD.rglob("*.py"))
    assert len(modules) >= 10  # the walk found the package
    bad = {str(p.relative_to(PACKAGE)): sorted(outside_world(p)) for p in modules}
    assert {k: v for k, v in bad.items() if v} == {}


def test_the_check_sees_every_kind_of_import():
    """Plain, from, function-local, TYPE_CHECKING, relative and package-attribute imports of
    modules above world/ are all caught; the allowed ones pass."""
    source = (
        "from typing import TYPE_CHECKING\n"
        "import wayfinder_jax.env\n"
        "from wayfinder_jax.config import NUM_HEADINGS\n"
        "from ..agent import evaluate\n"
        "from wayfinder_jax import paths\n"
        "if TYPE_CHECKING:\n"
        "    from wayfinder_jax.paths.records import PathRecords\n"
        "def f():\n"
        "    from wayfinder_jax.intervals import ci95\n")
    assert outside_world(WORLD / "probe.py", source) == {
        "wayfinder_jax.env", "wayfinder_jax.agent", "wayfinder_jax.agent.evaluate",
        "wayfinder_jax", "wayfinder_jax.paths", "wayfinder_jax.paths.records",
        "wayfinder_jax.intervals"}
