"""Smoke tests of the real entry points: `wayfinder maps | cache build | paths | demo`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wayfinder_jax.cli import main
from wayfinder_jax.demo import run_demo


def test_maps_lists_the_manifest(capsys):
    assert main(["maps", "--json"]) == 0
    entries = json.loads(capsys.readouterr().out)
    assert set(entries) == {"blocks", "city", "coastline", "mini", "neighborhood"}
    assert entries["mini"]["size"] == [41, 41]


def test_cache_build_and_paths_summary(capsys):
    assert main(["cache", "build", "--map", "mini", "--preset", "cpu"]) == 0
    assert "6384 states" in capsys.readouterr().out
    assert main(["paths", "--map", "neighborhood"]) == 0
    out = capsys.readouterr().out
    assert "neighborhood-test.npz" in out and "1110 paths" in out


def test_bad_input_is_a_clear_error(capsys):
    assert main(["cache", "build", "--map", "atlantis"]) == 2
    assert "unknown map 'atlantis'" in capsys.readouterr().err
    assert main(["cache", "build", "--map", "mini", "--region", "0", "0", "99", "99"]) == 2
    assert "not inside the map bounds" in capsys.readouterr().err


@pytest.mark.slow
def test_demo_on_a_small_crop(tmp_path):
    summary = run_demo(tmp_path, region=(-120, -40, -81, -1), per_level=2, seed=0, max_level=6)
    assert summary["episodes"] == 2 * 5
    for result in summary["policies"].values():
        assert 0.0 <= result["success_rate"] <= 1.0
        assert result["buckets"]["<=4"]["episodes"] == 6
    assert (tmp_path / "trajectories.png").stat().st_size > 0
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    assert np.isfinite(summary["fly_s"])
