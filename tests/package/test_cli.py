"""Smoke tests of the real entry points: `wayfinder maps | cache build | cache verify |
paths | demo`."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from wayfinder_jax.cli import main
from wayfinder_jax.closedloop.eval_dir import read_summary
from wayfinder_jax.experiments.demo import run_demo


def test_maps_lists_the_manifest(capsys):
    assert main(["maps", "--json"]) == 0
    entries = json.loads(capsys.readouterr().out)
    assert set(entries) == {"blocks", "city", "coastline", "mini", "neighborhood",
                            "neighborhood-s24", "neighborhood-s101", "neighborhood-s102",
                            "neighborhood-s103", "neighborhood-s104", "neighborhood-s105",
                            "neighborhood-s106", "neighborhood-s107", "neighborhood-s108"}
    assert entries["mini"]["size"] == [41, 41]
    assert entries["neighborhood-s24"]["role"] == "reporting layout"
    assert entries["neighborhood-s104"]["role"] == "validation layout"


def test_cache_build_and_paths_summary(capsys):
    assert main(["cache", "build", "--map", "mini", "--preset", "cpu"]) == 0
    assert "6384 states" in capsys.readouterr().out
    assert main(["paths", "--map", "neighborhood"]) == 0
    out = capsys.readouterr().out
    assert "neighborhood-test.npz" in out and "1110 paths" in out


def test_cache_verify_names_the_corrupt_file_and_exits_non_zero(mini_cache_copy, capsys):
    """An edit in place that kept the file's size and mtime passes a load; not this."""
    assert main(["cache", "verify"]) == 0
    out, err = capsys.readouterr()
    assert "1 grid cache(s) intact" in out and "verify grid caches [####" in err
    depth = mini_cache_copy / "depth.npy"
    before = depth.stat()
    with open(depth, "r+b") as f:
        f.seek(-100, 2)
        byte = f.read(1)
        f.seek(-100, 2)
        f.write(bytes([byte[0] ^ 0xFF]))
    os.utime(depth, ns=(before.st_atime_ns, before.st_mtime_ns))
    assert main(["cache", "verify", "--map", "mini"]) == 2
    err = capsys.readouterr().err
    assert f"{depth} fails its CRC-32 check (corrupt)" in err
    assert main(["cache", "verify", "--map", "city"]) == 0
    assert "no grid caches of city" in capsys.readouterr().out


def test_bad_input_is_a_clear_error(capsys):
    assert main(["cache", "build", "--map", "atlantis"]) == 2
    assert "unknown map 'atlantis'" in capsys.readouterr().err
    assert main(["cache", "build", "--map", "mini", "--region", "0", "0", "99", "99"]) == 2
    assert "not inside the map bounds" in capsys.readouterr().err


@pytest.mark.slow
def test_demo_on_a_small_crop(tmp_path):
    result = run_demo(tmp_path, region=(-120, -20, -81, 19), per_level=2, seed=0, max_level=6,
                      show_progress=False)
    m = result.maps["neighborhood"]
    low, wf = m.low_level_summary, m.summary
    assert low.episodes == wf.episodes == 2 * 5
    assert low.buckets["<=4"].n == 6 and wf.buckets["<=4"].n == 6
    episodes = [json.loads(line) for line in (tmp_path / "episodes.jsonl").open()]
    success = np.array([e["success"] for e in episodes])
    low_success = np.array([e["low_level_success"] for e in episodes])
    assert wf.success.value == success.mean() and low.success.value == low_success.mean()
    assert wf.recovery.count == int((success & ~low_success).sum())
    assert wf.success.goals == len({tuple(e["goal"]) for e in episodes})
    for name in ("figures/trajectories_neighborhood.png", "depth_examples.png", "paths.npz"):
        assert (tmp_path / name).stat().st_size > 0
    assert list((tmp_path / "figures").glob("state_map_neighborhood_episode*_query*.png"))
    assert read_summary(tmp_path).maps["neighborhood"] == wf
    # the demo is an ordinary run: the same command resumes it, and flies nothing again
    assert main(["eval", "--map", "neighborhood", "--high-level", "planner", "--paths",
                 str(tmp_path / "paths.npz"), "--out", str(tmp_path), "--quiet",
                 "--no-figures"]) == 0
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 10



# ---------------------------------------------------------------- values checked at the command
# line (moved from tests/test_hard_edges.py)

def test_paths_levels_must_be_ordered(capsys):
    assert main(["paths", "--map", "mini", "--split", "all", "--levels", "5", "2"]) == 2
    assert "--levels 5 2: need 1 <= MIN <= MAX" in capsys.readouterr().err


def _issue42_program(x):
    return x * 3.0 + 1.0


def test_an_unreadable_compiled_program_is_removed_with_one_line(tmp_path, monkeypatch,
                                                                 recwarn, capsys):
    """After a full disk JAX warned on every command and recompiled, never replacing the
    entry (its cache skips a key that exists); now the entry is removed and written again."""
    import jax
    from jax._src import compilation_cache  # JAX makes its cache object once

    from wayfinder_jax.base.cachedir import use_compilation_cache

    before = (jax.config.jax_compilation_cache_dir,
              jax.config.jax_persistent_cache_min_compile_time_secs)
    monkeypatch.setenv("WAYFINDER_CACHE", str(tmp_path))
    program, x = jax.jit(_issue42_program), np.float32(2.0)
    try:
        jax.config.update("jax_compilation_cache_dir", None)
        folder = use_compilation_cache()
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
        compilation_cache.reset_cache()
        program(x)
        (entry,) = folder.glob("jit__issue42_program-*-cache")
        entry.write_bytes(entry.read_bytes()[:20])  # what a full disk leaves
        jax.clear_caches()
        assert float(program(x)) == 7.0
        assert not [w for w in recwarn if "persistent compilation cache" in str(w.message)]
        err = capsys.readouterr().err
        assert err == (f"wayfinder: removed an unreadable compiled program from JAX's cache "
                       f"(it is compiled and kept again): {entry}\n")
        compilation_cache.decompress_executable(entry.read_bytes())  # whole again
        jax.clear_caches()
        program(x)
        assert capsys.readouterr().err == "" and not recwarn
    finally:
        jax.config.update("jax_compilation_cache_dir", before[0])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", before[1])
        compilation_cache.reset_cache()


@pytest.mark.parametrize("argv, message", [
    (["eval", "--map", "mini", "--limit", "0"], "argument --limit: 0 is not >= 1"),
    (["eval", "--map", "mini", "--limit", "-1"], "argument --limit: -1 is not >= 1"),
    (["eval", "--map", "mini", "--epsilon", "nan"], "argument --epsilon: 'nan' is not a finite"),
    (["eval", "--map", "mini", "--epsilon", "inf"], "argument --epsilon: 'inf' is not a finite"),
    (["eval", "--map", "mini", "--timeout", "inf"], "argument --timeout: 'inf' is not a finite"),
    (["eval", "--map", "mini", "--url", "127.0.0.1:11434"], "is not an http:// or https://"),
    (["llm", "check", "--backend", "ollama", "--model", "m", "--url",
      "http://user:secret@host:99999"], "'http://user:***@host:99999' is not a URL"),
    (["train", "--minutes", "nan"], "argument --minutes: 'nan' is not a finite number"),
    (["train", "--minutes", "0"], "argument --minutes: 0 is not > 0"),
])
def test_bad_values_stop_at_the_command_line(argv, message, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    err = capsys.readouterr().err
    assert info.value.code == 2 and message in err
    assert "Traceback" not in err and "secret" not in err


def test_the_command_keeps_compiled_programs_in_the_cache_dir(tmp_path, monkeypatch):
    """`use_compilation_cache` points JAX at cache_dir()/jax, and leaves a setting alone."""
    import jax

    from wayfinder_jax.base.cachedir import use_compilation_cache

    before = jax.config.jax_compilation_cache_dir
    monkeypatch.setenv("WAYFINDER_CACHE", str(tmp_path))
    try:
        jax.config.update("jax_compilation_cache_dir", None)
        assert use_compilation_cache() == tmp_path / "jax"
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "jax")
        jax.config.update("jax_compilation_cache_dir", "/elsewhere")
        assert use_compilation_cache() is None
        assert jax.config.jax_compilation_cache_dir == "/elsewhere"
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
