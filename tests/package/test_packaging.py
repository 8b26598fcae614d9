"""Packaging: where the reference maps are found (checkout vs installed package), the
read-only guard on the installed copy, that a built wheel carries maps, path sets and the
policy, that the test extra pulls no torch, and that the declared floors are the tested ones."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest
from packaging.version import Version

import wayfinder_jax
import wayfinder_jax.paths.committed as paths_mod
from wayfinder_jax.paths.committed import write_committed_sets
from wayfinder_jax.world import maps
from wayfinder_jax.world.generate import write_reference_maps

REPO = Path(wayfinder_jax.__file__).resolve().parents[1]


def make_checkout(root: Path) -> Path:
    """A minimal checkout layout under `root`; returns its package folder."""
    (root / "wayfinder_jax").mkdir(parents=True)
    (root / "reference_maps" / "paths").mkdir(parents=True)
    (root / "pyproject.toml").write_text("[project]\nname = 'wayfinder-jax'\n")
    return root / "wayfinder_jax"


def make_installed(site: Path) -> Path:
    """An installed layout: `site/wayfinder_jax/_reference_maps/` beside other packages."""
    (site / "wayfinder_jax" / "_reference_maps" / "paths").mkdir(parents=True)
    (site / "numpy").mkdir()
    return site / "wayfinder_jax"


def test_checkout_uses_the_repository_reference_maps(tmp_path):
    package = make_checkout(tmp_path / "repo")
    assert maps.resolve_reference_dir(package) == (tmp_path / "repo" / "reference_maps", False)


def test_installed_package_uses_its_packaged_copy(tmp_path):
    package = make_installed(tmp_path / "venv" / "lib" / "site-packages")
    assert maps.resolve_reference_dir(package) == (package / "_reference_maps", True)


def test_a_reference_maps_folder_without_pyproject_is_not_a_checkout(tmp_path):
    site = tmp_path / "site-packages"
    package = make_installed(site)
    (site / "reference_maps").mkdir()  # e.g. some other distribution's data folder
    assert maps.resolve_reference_dir(package) == (package / "_reference_maps", True)


def test_this_checkout_resolves_to_its_tracked_reference_maps():
    assert maps.REFERENCE_DIR == REPO / "reference_maps"
    assert maps.REFERENCE_READ_ONLY is False
    assert (maps.REFERENCE_DIR / maps.MANIFEST).is_file()
    assert paths_mod.PATHS_DIR == REPO / "reference_maps" / "paths"


def test_check_writable_refuses_the_packaged_copy_only(tmp_path):
    packaged = make_installed(tmp_path / "site") / "_reference_maps"
    with pytest.raises(ValueError, match=r"`wayfinder maps --generate` would write into .*"
                                         r"_reference_maps, the read-only copy"):
        maps.check_writable(packaged, "wayfinder maps --generate", reference_dir=packaged,
                            read_only=True)
    with pytest.raises(ValueError, match="read-only copy"):
        maps.check_writable(packaged / "paths", "wayfinder paths --write-reference",
                            reference_dir=packaged, read_only=True)
    maps.check_writable(tmp_path / "elsewhere", "x", reference_dir=packaged, read_only=True)
    maps.check_writable(packaged, "x", reference_dir=packaged, read_only=False)


@pytest.fixture
def installed_layout(tmp_path, monkeypatch):
    """Pretend this process runs from an installed package under `tmp_path`."""
    packaged = make_installed(tmp_path / "site") / "_reference_maps"
    monkeypatch.setattr(maps, "REFERENCE_DIR", packaged)
    monkeypatch.setattr(maps, "REFERENCE_READ_ONLY", True)
    monkeypatch.setattr(paths_mod, "PATHS_DIR", packaged / "paths")
    return packaged


def test_generating_into_the_installed_copy_fails_before_writing(installed_layout, tmp_path):
    with pytest.raises(ValueError, match="run it from a checkout of the repository"):
        write_reference_maps(installed_layout, tmp_path / "png", names=["mini"])
    with pytest.raises(ValueError, match="`wayfinder paths --write-reference` would write"):
        write_committed_sets(["neighborhood"], show_progress=False)
    assert not (tmp_path / "png").exists()
    assert list(installed_layout.rglob("*")) == [installed_layout / "paths"]


def test_missing_packaged_maps_name_the_folder(installed_layout):
    with pytest.raises(ValueError, match=r"no reference maps: .*_reference_maps/manifest.json "
                                         r"\(the read-only copy installed with the package\)"):
        maps.load_map("mini")


@pytest.mark.slow
def test_built_wheel_carries_maps_path_sets_and_policy(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                    str(tmp_path), str(REPO)], check=True, timeout=120)
    (wheel,) = tmp_path.glob("wayfinder_jax-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    source = REPO / "reference_maps"
    expected = {f"wayfinder_jax/_reference_maps/{f.relative_to(source).as_posix()}"
                for pattern in ("manifest.json", "*.npz", "paths/*.npz")
                for f in source.glob(pattern)}
    assert {"wayfinder_jax/_reference_maps/manifest.json",
            "wayfinder_jax/_reference_maps/mini.npz",
            "wayfinder_jax/_reference_maps/paths/neighborhood-test.npz"} <= expected
    assert expected <= names
    assert "wayfinder_jax/data/policy.msgpack" in names
    assert {f"wayfinder_jax/experiments/report_assets/{name}"
            for name in ("index.html", "report.js", "report.css")} <= names
    assert not any(n.startswith("reference_maps/") for n in names)  # only inside the package


def _project() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())["project"]


def _name(requirement: str) -> str:
    return re.split(r"[<>=!~\[;\s]", requirement, maxsplit=1)[0].lower()


def test_the_test_extra_pulls_no_torch_and_ci_runs_the_readme_command_last():
    assert {_name(r) for r in _project()["optional-dependencies"]["test"]}.isdisjoint(
        {"torch", "stable-baselines3", "stable_baselines3"})
    readme = (REPO / "README.md").read_text().splitlines()
    command = next(line for line in readme if "python -m pytest" in line)
    command = re.sub(r"\s+#.*$", "", command)
    ci = [line for line in (REPO / ".ci" / "run").read_text().splitlines()
          if line.strip() and not line.startswith("#")]
    assert ci[-1] == command == ("python -m pip install -e '.[test]' && "
                                 "python -m pytest -q -n 2 --dist worksteal")
    assert any("sb3" in line and "torch==" in line and "+cpu" in line for line in ci[:-1])


def test_declared_floors_are_the_tested_ones_the_docs_list():
    """docs/ecosystem.md's table of tested floors (bench/version_floor.py) names every lower
    bound of the dependencies and of each extra but `test`, and no other."""
    project = _project()
    extras = [r for extra, reqs in project["optional-dependencies"].items() if extra != "test"
              for r in reqs]
    declared = {match[1].lower(): Version(match[2]) for req in [*project["dependencies"], *extras]
                if (match := re.match(r"([A-Za-z0-9._-]+)>=([^,;\s]+)", req))}
    docs = (REPO / "docs" / "ecosystem.md").read_text()
    table = docs.split("# Tested versions", 1)[1]
    listed = {row[0]: Version(row[1]) for row in (
        [cell.strip() for cell in line.strip("|").split("|")]
        for line in table.splitlines() if line.startswith("| ")) if row[0] != "package"}
    assert declared == listed
    assert set(declared) >= {"jax", "flax", "optax", "gymnasium", "gymnax", "stable-baselines3"}
