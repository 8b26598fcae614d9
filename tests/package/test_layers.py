"""The package's floors (docs/architecture.md's table): a module imports only from its own
floor or those below. Imports are read with `ast`: every `import` and `from ... import`, at
any depth (function-local, TYPE_CHECKING), relative ones resolved, and `from pkg import mod`
counted as the module `pkg.mod`."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import wayfinder_jax

PACKAGE = Path(wayfinder_jax.__file__).resolve().parent
ARCHITECTURE = PACKAGE.parent / "docs" / "architecture.md"
FLOOR_LINE = re.compile(r"^    (\d)      ((?:\S+(?:/|\.py) ?)+)")


def floors_of(text: str) -> dict[str, int]:
    """{a package folder ("agent/") or a root file ("gymnax.py"): its floor} from the table."""
    floors = {}
    for line in text.splitlines():
        if match := FLOOR_LINE.match(line):
            for name in match[2].split():
                floors[name] = int(match[1])
    return floors


FLOORS = floors_of(ARCHITECTURE.read_text())


def _place(path: Path) -> str:
    """The table's name for a module file: its top package folder, or the root file."""
    rel = path.relative_to(PACKAGE)
    return rel.parts[0] + "/" if len(rel.parts) > 1 else rel.name


def floor_of_module(module: str) -> int:
    """The floor of a dotted `wayfinder_jax...` module name."""
    parts = module.split(".")[1:]
    if not parts:
        return FLOORS["__init__.py"]
    return FLOORS[parts[0] + "/" if (PACKAGE / parts[0]).is_dir() else parts[0] + ".py"]


def _absolute(node: ast.ImportFrom, path: Path) -> str:
    """The absolute module a `from` import names (relative ones resolved against `path`)."""
    if node.level == 0:
        return node.module or ""
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    base = parts[:len(parts) - node.level]
    return ".".join(base + ([node.module] if node.module else []))


def imported_modules(path: Path, source: str | None = None) -> set[str]:
    """Every wayfinder_jax module the file `path` (or `source` as if it were there) imports."""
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
    return {m for m in found if m == "wayfinder_jax" or m.startswith("wayfinder_jax.")}


def climbs(path: Path, source: str | None = None) -> set[str]:
    """The modules `path` imports from a floor above its own."""
    own = FLOORS[_place(path)]
    return {m for m in imported_modules(path, source) if floor_of_module(m) > own}


def test_the_table_places_every_module():
    modules = sorted(PACKAGE.rglob("*.py"))
    assert len(modules) > 80  # the walk found the package
    assert [str(p.relative_to(PACKAGE)) for p in modules if _place(p) not in FLOORS] == []
    assert sorted(set(FLOORS.values())) == list(range(1, 9))


def test_no_module_imports_from_a_higher_floor():
    bad = {str(p.relative_to(PACKAGE)): sorted(climbs(p)) for p in sorted(PACKAGE.rglob("*.py"))}
    assert {k: v for k, v in bad.items() if v} == {}


def test_no_library_module_imports_the_cli():
    users = [str(p.relative_to(PACKAGE)) for p in sorted(PACKAGE.rglob("*.py"))
             if _place(p) != "cli/"
             and any(m.startswith("wayfinder_jax.cli") for m in imported_modules(p))]
    assert users == []


def test_the_check_sees_every_kind_of_import():
    """Plain, from, function-local, TYPE_CHECKING, relative and package-attribute imports of
    higher floors are all caught in a probe placed in world/ (floor 2); base/ passes."""
    source = (
        "from typing import TYPE_CHECKING\n"
        "import wayfinder_jax.envs.env\n"
        "from wayfinder_jax.base.config import NUM_HEADINGS\n"
        "from ..closedloop import evaluate\n"
        "from wayfinder_jax import paths\n"
        "from wayfinder_jax import load_map\n"
        "if TYPE_CHECKING:\n"
        "    from wayfinder_jax.agent.policy import Policy\n"
        "def f():\n"
        "    from wayfinder_jax.experiments.demo import run_demo\n")
    assert climbs(PACKAGE / "world" / "probe.py", source) == {
        "wayfinder_jax.envs.env", "wayfinder_jax.closedloop", "wayfinder_jax.closedloop.evaluate",
        "wayfinder_jax", "wayfinder_jax.paths", "wayfinder_jax.agent.policy",
        "wayfinder_jax.experiments.demo"}


def test_the_table_parser_reads_a_hand_written_table():
    table = ("    floor  packages    what\n"
             "    2      world/ b.py       maps\n"
             "                            more words\n"
             "    1      base/             config\n")
    assert floors_of(table) == {"world/": 2, "b.py": 2, "base/": 1}
