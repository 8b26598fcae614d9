"""Hard edges (issue 19): every query bounded, every input checked at the boundary.

Each case failed on the code before the fix; the misbehaving server is the loopback fake of
tests/highlevel with its `trickle`, `huge` and `raw` faults.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.experimental import checkify

sys.path.insert(0, str(Path(__file__).resolve().parent / "highlevel"))

from fake_llm_server import FakeLLMServer, Fault, make_png  # noqa: E402

from wayfinder_jax import WayFinderEnv  # noqa: E402
from wayfinder_jax.agent.policy import load_policy, save_policy  # noqa: E402
from wayfinder_jax.cli import main  # noqa: E402
from wayfinder_jax.closedloop.runlog import RunLog  # noqa: E402
from wayfinder_jax.highlevel.llm import (  # noqa: E402
    LLMBadResponse,
    LLMTimeout,
)
from wayfinder_jax.highlevel.ollama import OllamaClient  # noqa: E402
from wayfinder_jax.highlevel.openai_compat import OpenAIClient  # noqa: E402
from wayfinder_jax.highlevel.raytrace import empty_map, raytrace_update  # noqa: E402
from wayfinder_jax.highlevel.recording import RecordingClient, ReplayClient  # noqa: E402
from wayfinder_jax.paths import COLUMNS, PathRecords, make_paths  # noqa: E402
from wayfinder_jax.world.grid import load_grid, remove_dead_builds  # noqa: E402
from wayfinder_jax.world.maps import load_map, path_slug  # noqa: E402

PNG = make_png(16, 16, seed=3)
MODEL = "gemma3:27b"
QUICK = dict(connect_timeout_s=0.5, max_retries=2, backoff_s=0.01, backoff_max_s=0.05,
             retry_after_max_s=0.1)


@pytest.fixture
def server():
    with FakeLLMServer() as srv:
        yield srv


# ---------------------------------------------------------------- 1. one deadline per query

@pytest.mark.parametrize("cls", [OllamaClient, OpenAIClient])
def test_a_trickling_server_is_cut_at_the_deadline_and_not_retried(server, cls):
    server.push(Fault("trickle", interval_s=0.05))  # ~200 bytes: 10 s in all
    client = cls(server.url, MODEL, timeout_s=0.8, **QUICK)
    t0 = time.monotonic()
    with pytest.raises(LLMTimeout, match="within 0.8 s"):
        client.query("x", PNG)
    assert 0.75 <= time.monotonic() - t0 < 1.5
    assert server.count("/api/chat") + server.count("/v1/chat/completions") == 1


# ---------------------------------------------------------------- 5. answers capped, sanitised

def test_an_oversized_answer_is_cut_and_reported(server):
    server.push(Fault("huge", size=50_000))
    client = OllamaClient(server.url, MODEL, timeout_s=5, max_response_bytes=10_000, **QUICK)
    with pytest.raises(LLMBadResponse, match=r"over max_response_bytes \(10,000 bytes\)"):
        client.query("x", PNG)
    assert "[WAYPOINT]" in client.query("x", PNG).text  # the default cap is 1 MiB


@pytest.mark.parametrize("counts", [b"NaN", b"1e999", b"-3", b'"12"', b"true"])
def test_odd_token_counts_become_none(server, counts):
    server.push(Fault("raw", body=b'{"model": "m", "message": {"content": "[WAYPOINT]: (1, 2)"},'
                      b' "done": true, "prompt_eval_count": ' + counts +
                      b', "eval_count": ' + counts + b"}"))
    resp = OllamaClient(server.url, MODEL, timeout_s=5, **QUICK).query("x", PNG)
    assert resp.text == "[WAYPOINT]: (1, 2)"
    assert resp.prompt_tokens is None and resp.completion_tokens is None


@pytest.mark.parametrize("body, content_type, message", [
    (b"[" * 200_000, "application/json", "nested too deeply"),
    (b"<html><body>502 Bad Gateway</body></html>", "text/html", "malformed JSON"),
    (b"{}", "application/json", "has no message.content"),
])
def test_garbage_with_http_200_is_a_clear_client_error(server, body, content_type, message):
    server.push(Fault("raw", body=body, content_type=content_type))
    with pytest.raises(LLMBadResponse, match=message):
        OllamaClient(server.url, MODEL, timeout_s=5, **QUICK).query("x", PNG)


def test_a_lone_surrogate_answer_is_recorded_losslessly(server, tmp_path):
    server.push(Fault("raw", body=b'{"model": "m", "message": {"content": "[WAYPOINT]: (1, 2)'
                      b' \\ud800"}, "done": true}'))
    path = tmp_path / "rec.jsonl"
    client = RecordingClient(OllamaClient(server.url, MODEL, timeout_s=5, **QUICK), path)
    live = client.query("x", PNG)
    assert live.text.endswith("\ud800")
    replayed = ReplayClient(path).query("x", PNG)
    assert replayed.text == live.text


# ---------------------------------------------------------------- the command line

def eval_argv(paths_file, out, *extra):
    return ["eval", "--map", "mini", "--paths", str(paths_file), "--split", "all",
            "--out", str(out), "--store", str(out.parent / "low.jsonl"), "--quiet",
            "--no-figures", *extra]


def test_http_200_garbage_shows_as_client_errors_on_the_console(server, mini_paths_file,
                                                                 tmp_path, capsys):
    server.push(*[Fault("raw", body=b"{}")] * 200)
    rc = main(eval_argv(mini_paths_file, tmp_path / "run", "--high-level", "ollama",
                        "--url", server.url, "--timeout", "5", "--limit", "12"))
    out = capsys.readouterr().out
    assert rc == 0, out
    errors = json.loads((tmp_path / "run" / "summary.json").read_text())
    line = next(s for s in out.splitlines() if "client errors" in s)
    assert f"{errors['maps']['mini']['client_errors']} client errors" in line
    assert errors["maps"]["mini"]["client_errors"] > 0


# ---------------------------------------------------------------- 2, 7, 9. map files and names

def _write_map(path: Path, name: str, lo, hi, terrain, origin=(-7, -7)) -> Path:
    np.savez_compressed(path, lo=lo, hi=hi, terrain=terrain, origin=np.asarray(origin),
                        name=np.asarray(name))
    return path


@pytest.fixture(scope="module")
def small_world(mini_map):
    """A 15 x 15 m crop of `mini` (a tiny cache), arrays only."""
    sl = (slice(13, 28), slice(13, 28))
    return mini_map.lo[sl], mini_map.hi[sl], mini_map.terrain[sl]


def test_a_hostile_map_name_stays_inside_the_cache(small_world, tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("WAYFINDER_CACHE", str(cache))
    file = _write_map(tmp_path / "evil.npz", "../../x/pwn", *small_world)
    world = load_map(file)
    assert world.name == "../../x/pwn" and path_slug(world.name) == "x-pwn"
    grid = load_grid(world, "cpu", show_progress=False)
    assert grid.path.resolve().is_relative_to(cache.resolve())
    assert not (tmp_path / "x").exists() and not (cache.parent.parent / "x").exists()


@pytest.mark.parametrize("name, message", [
    ("a" * 5000, r"5000 characters\) must be 1-200 printable"),
    ("bad\x00name", "printable"),
])
def test_an_unusable_map_name_is_one_clear_error(small_world, tmp_path, name, message):
    with pytest.raises(ValueError, match=message):
        load_map(_write_map(tmp_path / "m.npz", name, *small_world))


def test_a_map_is_checked_before_it_is_inflated(tmp_path):
    big = np.zeros((8192, 8192, 2), np.float32)  # 512 MB of zeros, ~0.5 MB compressed
    np.savez_compressed(tmp_path / "bomb.npz", lo=big, hi=big,
                        terrain=np.zeros((8, 8), np.uint8))
    del big
    with pytest.raises(ValueError, match=r"shape \(8192, 8192, 2\); a map side may be at most"):
        load_map(tmp_path / "bomb.npz")
    forged = tmp_path / "forged.npz"  # a header claiming (100000, 100000, 4)
    header = io.BytesIO()
    np.lib.format.write_array_header_2_0(header, {"descr": "<f4", "fortran_order": False,
                                                  "shape": (100_000, 100_000, 4)})
    with zipfile.ZipFile(forged, "w") as z:
        z.writestr("lo.npy", b"\x93NUMPY\x02\x00" + header.getvalue()[8:])
        z.writestr("hi.npy", b"\x93NUMPY\x02\x00" + header.getvalue()[8:])
    with pytest.raises(ValueError, match="a map side may be at most 4096"):
        load_map(forged)
    (tmp_path / "garbage.npz").write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(ValueError, match="not a readable .npz map"):
        load_map(tmp_path / "garbage.npz")


def test_dead_build_temp_dirs_are_removed(tmp_path):
    dead = tmp_path / "mini-cpu-x.tmp999999999"
    dead.mkdir()
    (dead / "depth.npy").write_bytes(b"x" * 1000)
    alive = tmp_path / f"mini-cpu-y.tmp{os.getpid()}"
    alive.mkdir()
    assert remove_dead_builds(tmp_path) == [dead]
    assert not dead.exists() and alive.exists()


def test_a_cache_meta_of_the_wrong_structure_is_rebuilt(small_world, tmp_path, monkeypatch):
    monkeypatch.setenv("WAYFINDER_CACHE", str(tmp_path / "cache"))
    world = load_map(_write_map(tmp_path / "small.npz", "small", *small_world))
    grid = load_grid(world, "cpu", show_progress=False)
    (grid.path / "meta.json").write_text("[]")
    with pytest.warns(UserWarning, match="meta.json is not a cache description"):
        again = load_grid(world, "cpu", show_progress=False)
    assert np.array_equal(again.depth, grid.depth)
    assert json.loads((grid.path / "meta.json").read_text())["num_states"] == grid.num_states


# ---------------------------------------------------------------- path sets

def test_path_set_files_are_checked(tmp_path, mini_paths_file):
    good = PathRecords.load(mini_paths_file)
    cols = {k: getattr(good, k) for k in COLUMNS}
    np.savez(tmp_path / "ragged.npz", **{**cols, "goal_x": cols["goal_x"][:-1]},
             meta=np.asarray(json.dumps(good.meta)))
    with pytest.raises(ValueError, match="columns differ in length"):
        PathRecords.load(tmp_path / "ragged.npz")
    np.savez(tmp_path / "zero.npz", **{**cols, "optimal": np.zeros_like(cols["optimal"])},
             meta=np.asarray(json.dumps(good.meta)))
    with pytest.raises(ValueError, match="optimal action counts must be >= 1"):
        PathRecords.load(tmp_path / "zero.npz")


def test_generated_path_sets_hold_no_duplicates():
    # goals drawn with replacement: a tiny pool makes repeated goals certain
    records = make_paths("mini", "all", 30, levels=range(2, 4), seed=5, goals_per_batch=2,
                         show_progress=False)
    keys = list(zip(records.start_x, records.start_y, records.start_heading, records.goal_x,
                    records.goal_y, strict=True))
    assert len(keys) == 60 and len(set(keys)) == 60
    assert records.meta["goals"] < 60  # goals do repeat


def test_paths_levels_must_be_ordered(capsys):
    assert main(["paths", "--map", "mini", "--split", "all", "--levels", "5", "2"]) == 2
    assert "--levels 5 2: need 1 <= MIN <= MAX" in capsys.readouterr().err


# ---------------------------------------------------------------- 6, 10. policies, depth, actions

@pytest.mark.parametrize("change, message", [
    (lambda p, c: (jax.tree_util.tree_map(lambda x: np.full_like(x, np.nan), p), c),
     "NaN or infinite"),
    (lambda p, c: (jax.tree_util.tree_map(lambda x: np.asarray(x).astype(np.int32), p), c),
     "dtype int32"),
    (lambda p, c: (p, {**c, "goal_frame": "bogus"}), "goal_frame must be one of"),
    (lambda p, c: (p, {**c, "feature_dim": "256"}), "feature_dim must be an integer"),
])
def test_a_bad_policy_file_is_refused_at_load(tmp_path, change, message):
    shipped = load_policy()
    params, config = change(jax.device_get(shipped.params), shipped.config)
    save_policy(tmp_path / "bad.msgpack", params, config)
    with pytest.raises(ValueError, match=message):
        load_policy(tmp_path / "bad.msgpack")


def test_garbage_depth_leaves_the_map_unknown():
    depth = np.full((36, 64), 30.0, np.float32)
    depth[:, 20:30] = np.nan
    depth[:, 40:45] = -5.0
    depth[:, 50:52] = np.inf
    out = np.asarray(raytrace_update(empty_map((81, 81)), depth, (0.0, 0.0, 0.0), "cpu",
                                     origin=(-40, -40)))
    clean = depth.copy()
    clean[:, 20:52] = 30.0
    ref = np.asarray(raytrace_update(empty_map((81, 81)), clean, (0.0, 0.0, 0.0), "cpu",
                                     origin=(-40, -40)))
    assert (out != -1).sum() < (ref != -1).sum()  # the garbage columns added nothing
    assert ((out != -1) <= (ref != -1)).all()     # and changed nothing the clean ones saw
    assert (out[out != -1] == ref[out != -1]).all()
    all_nan = np.asarray(raytrace_update(empty_map((81, 81)), np.full((36, 64), np.nan),
                                         (0.0, 0.0, 0.0), "cpu", origin=(-40, -40)))
    assert (all_nan == -1).all()


def test_out_of_range_actions_under_jit_are_caught_by_checkify(mini_grid):
    paths = make_paths("mini", "all", 2, levels=range(2, 5), show_progress=False)
    env = WayFinderEnv.from_grid(mini_grid, paths.to_pathset(mini_grid))
    _, state = env.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="action 20 is out of range"):
        env.step(jax.random.PRNGKey(1), state, 20)
    checked = jax.jit(checkify.checkify(env.step, errors=checkify.index_checks))
    err, _ = checked(jax.random.PRNGKey(1), state, jnp.int32(3))
    assert err.get() is None
    for action in (20, 10**6, -21):
        err, _ = checked(jax.random.PRNGKey(1), state, jnp.int32(action))
        assert "out-of-bounds indexing" in err.get()


# ---------------------------------------------------------------- 4, 7, 12. the command line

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


def test_a_train_override_of_the_wrong_type_is_one_line(capsys):
    assert main(["train", "--map", "mini", "--set", 'num_envs="x"']) == 2
    assert "field 'num_envs' must be an integer, got 'x'" in capsys.readouterr().err


def _fake_run_dir(path: Path, config: dict) -> Path:
    from flax import serialization

    from wayfinder_jax.agent.runner import CHECKPOINT_FORMAT

    path.mkdir()
    (path / "config.json").write_text(json.dumps(config))
    (path / "state.msgpack").write_bytes(serialization.msgpack_serialize(
        {"format": CHECKPOINT_FORMAT, "config": json.dumps(config), "state": {}}))
    return path


def test_resume_refuses_an_edited_config_before_any_work(tmp_path, capsys):
    from wayfinder_jax.agent.config import TrainConfig

    trained = TrainConfig(map="mini").to_json()
    run = _fake_run_dir(tmp_path / "run", trained)
    (run / "config.json").write_text(json.dumps({**trained, "learning_rate": 0.1}))
    assert main(["train", "--resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert "differs from the one its checkpoint was trained with" in err
    assert "'learning_rate': (0.0001, 0.1)" in err
    (run / "config.json").write_text("[]")
    assert main(["train", "--resume", str(run)]) == 2
    assert "config.json holds a list, not a TrainConfig" in capsys.readouterr().err
    (run / "config.json").write_text(json.dumps(trained))
    (run / "state.msgpack").write_bytes(b"\x85truncated")
    assert main(["train", "--resume", str(run)]) == 2
    assert "is not a readable checkpoint" in capsys.readouterr().err


def test_map_and_paths_must_agree(mini_paths_file, tmp_path, capsys):
    rc = main(["eval", "--map", "neighborhood", "--paths", str(mini_paths_file), "--split",
               "all", "--store", str(tmp_path / "low.jsonl"), "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "was made for map 'mini'" in err and "not for --map neighborhood" in err


def test_eval_on_your_own_map(small_world, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("WAYFINDER_CACHE", str(tmp_path / "cache"))
    file = _write_map(tmp_path / "own.npz", "my own/map", *small_world)
    paths = tmp_path / "set.npz"
    assert main(["paths", "--map", str(file), "--split", "all", "--per-level", "3",
                 "--levels", "2", "3", "--out", str(paths)]) == 0
    capsys.readouterr()
    assert main(["eval", "--map", str(file), "--paths", str(paths), "--split", "all",
                 "--store", str(tmp_path / "low.jsonl"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["episodes"] == 6 and "my own/map" in summary["maps"]
    assert main(["eval", "--map", str(file), "--split", "test"]) == 2
    assert "make one with `wayfinder paths" in capsys.readouterr().err


def test_run_directory_inputs_are_checked(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ValueError, match="is a file, not a directory"):
        RunLog(tmp_path / "afile", {})
    run = tmp_path / "run"
    run.mkdir()
    (run / "episodes.jsonl").write_text("[]\n")
    with pytest.raises(ValueError, match="line 1 is valid JSON but not an episode"):
        RunLog(run, {})
    (run / "episodes.jsonl").unlink()
    (run / "config.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="holds a list, not a run configuration"):
        RunLog(run, {})


def test_a_second_writer_is_refused_until_the_first_dies(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    code = ("import sys, time; from pathlib import Path; "
            "from wayfinder_jax.rundir import lock_run_dir; "
            f"lock_run_dir(Path({str(run)!r})); print('held', flush=True); time.sleep(60)")
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(ValueError, match=f"is being written by pid {holder.pid}"):
            RunLog(run, {"a": 1})
    finally:
        holder.kill()  # kill -9: the kernel drops the lock
        holder.wait()
    RunLog(run, {"a": 1})


def test_client_inputs_are_checked_before_the_low_level_phase(mini_paths_file, tmp_path,
                                                               capsys):
    rc = main(eval_argv(mini_paths_file, tmp_path / "r", "--high-level", "planner",
                        "--record", str(tmp_path)))
    assert rc == 2 and "--record" in capsys.readouterr().err
    t0 = time.monotonic()
    rc = main(eval_argv(mini_paths_file, tmp_path / "d", "--high-level", "ollama",
                        "--url", "http://127.0.0.1:9", "--timeout", "2"))
    err = capsys.readouterr().err
    assert rc == 2 and "the ollama server is not ready" in err and "--no-check" in err
    assert time.monotonic() - t0 < 10 and not (tmp_path / "low.jsonl").exists()


@pytest.mark.parametrize("extra, message", [
    (["--map", "nowhere"], "--map nowhere: not a reference map"),
    (["--map", "mini", "--paths", "missing.npz"], "--paths missing.npz is not a file"),
    (["--map", "mini", "--map", "blocks", "--paths", __file__], "give a single --map"),
    (["--map", "mini", "--high-level", "planner", "--ablation", "IX"], "--ablation IX"),
    (["--map", "mini", "--high-level", "replay"], "needs --recording FILE"),
    (["--map", "mini", "--out", __file__], "is a file, not a directory"),
    (["--map", "mini", "--policy", "missing.msgpack"], "--policy missing.msgpack is not"),
])
def test_eval_options_are_checked_as_a_whole_before_any_work(extra, message, capsys):
    t0 = time.monotonic()
    assert main(["eval", *extra]) == 2
    assert message in capsys.readouterr().err and time.monotonic() - t0 < 5
