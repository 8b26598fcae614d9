"""`wayfinder eval --high-level ...` end to end on `mini`: files, resume, replay, errors."""

from __future__ import annotations

import dataclasses
import json

import pytest

from wayfinder_jax.cli import main
from wayfinder_jax.closedloop.eval_dir import read_summary
from wayfinder_jax.closedloop.metrics import summarize_low_level
from wayfinder_jax.paths.generate import make_paths
from wayfinder_jax.world.maps import load_map


@pytest.fixture(scope="module")
def paths_file(mini_paths_file):
    return mini_paths_file


def eval_args(paths_file, out, *extra):
    return ["eval", "--map", "mini", "--paths", str(paths_file), "--split", "all",
            "--out", str(out), "--store", str(out.parent / "low.jsonl"), "--quiet", "--json",
            *extra]


def lines(path):
    return [json.loads(s) for s in path.read_text().splitlines()]


@pytest.mark.slow
def test_planner_run_writes_resumes_and_refuses_another_config(paths_file, tmp_path, capsys):
    out = tmp_path / "run"
    record = tmp_path / "answers.jsonl"
    assert main(eval_args(paths_file, out, "--high-level", "planner", "--limit", "12",
                          "--record", str(record))) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["episodes"] == 12 and summary["high_level"] == "planner"
    assert {"format", "success", "wall_s", "recovery", "failed_recovery"} <= set(summary)
    first = lines(out / "episodes.jsonl")
    assert len(first) == 12 and len({r["path"] for r in first}) == 12
    assert all(r["map"] == "mini" and "low_level_success" in r for r in first)
    sha = load_map("mini").sha256()  # what each episode was flown on: map content, region
    assert all(r["map_sha256"] == sha and r["region"] == [-20, -20, 20, 20] for r in first)
    for name in ("config.json", "summary.json", "tables.md", "table4.csv"):
        assert (out / name).exists(), name
    assert list((out / "figures").glob("trajectories_mini.png"))
    ok = sum(r["success"] for r in first) / 12
    assert summary["success"]["rate"] == pytest.approx(ok) and summary["success"]["n"] == 12

    # a torn last line (a crash mid-write) is dropped and that episode flown again
    text = (out / "episodes.jsonl").read_text().splitlines(keepends=True)
    (out / "episodes.jsonl").write_text("".join(text[:-1]) + text[-1][:40])
    with pytest.warns(UserWarning, match="torn last line"):
        assert main(eval_args(paths_file, out, "--high-level", "planner", "--limit", "20",
                              "--record", str(record))) == 0
    assert "(11 resumed)" in capsys.readouterr().out
    again = lines(out / "episodes.jsonl")
    assert len(again) == 20 and len({r["path"] for r in again}) == 20
    by_path = {r["path"]: r for r in again}
    assert all(by_path[r["path"]]["trajectory"] == r["trajectory"] for r in first)

    assert main(eval_args(paths_file, out, "--high-level", "planner", "--limit", "20",
                          "--max-queries", "3")) == 2
    assert "different configuration (differs in wayfinder)" in capsys.readouterr().err

    # the recorded answers replay the same episodes without the planner
    replay_out = tmp_path / "replay"
    assert main(eval_args(paths_file, replay_out, "--high-level", "replay", "--recording",
                          str(record), "--limit", "20")) == 0
    replayed = {r["path"]: r for r in lines(replay_out / "episodes.jsonl")}
    assert replayed.keys() == by_path.keys()
    for key, r in replayed.items():
        assert r["trajectory"] == by_path[key]["trajectory"]
        assert [q["answer"] for q in r["queries"]] == [q["answer"] for q in
                                                        by_path[key]["queries"]]


@pytest.mark.slow
def test_dead_server_stops_with_a_clear_error_and_keeps_episodes(paths_file, tmp_path, capsys):
    out = tmp_path / "dead"
    rc = main(eval_args(paths_file, out, "--high-level", "ollama", "--url",
                        "http://127.0.0.1:9", "--timeout", "2", "--limit", "20",
                        "--no-check"))
    err = capsys.readouterr().err
    assert rc == 1
    assert "the high-level client failed" in err and "run the same command again" in err
    saved = lines(out / "episodes.jsonl") if (out / "episodes.jsonl").exists() else []
    assert f"{len(saved)} finished episodes are saved in {out / 'episodes.jsonl'}" in err
    assert all(not r["queries"] for r in saved)  # only episodes that never needed the model


def test_subset_without_a_high_level_is_refused(paths_file, tmp_path, capsys):
    assert main(eval_args(paths_file, tmp_path / "x", "--subset", "low-level-failures")) == 2
    assert "needs a high level" in capsys.readouterr().err


@pytest.mark.slow
def test_tables_merge_runs(paths_file, tmp_path, capsys):
    for observed in ("partial", "full"):
        assert main(eval_args(paths_file, tmp_path / observed, "--high-level", "planner",
                              "--limit", "6", "--observed", observed, "--no-figures")) == 0
    capsys.readouterr()
    assert main(["tables", str(tmp_path / "partial"), str(tmp_path / "full"), "--out",
                 str(tmp_path / "tables")]) == 0
    text = (tmp_path / "tables" / "tables.md").read_text()
    for title in ("Navigation accuracy, fully observed map", "Recovery rate, fully observed map",
                  "Failed recovery rate, fully observed map",
                  "Recovery rate, partially observed map"):
        assert f"**{title}**" in text
    table1 = text.split("**Navigation accuracy, fully observed map**")[1].split("**")[0]
    assert table1.count("| none |") == 1 and table1.count("| planner |") == 1
    assert (tmp_path / "tables" / "table1.csv").exists()
    assert main(["tables", str(tmp_path / "missing")]) == 2

    # a summary.json of format 1 is refused with its remedy, and the remedy works: the same
    # command resumes the finished run, flies nothing and writes format 2
    written = (tmp_path / "full" / "summary.json").read_text()
    (tmp_path / "full" / "summary.json").write_text('{"rows": [], "maps": {}}')
    capsys.readouterr()
    assert main(["tables", str(tmp_path / "full"), "--out", str(tmp_path / "tables")]) == 2
    assert "summary format 1, not 2" in capsys.readouterr().err
    assert main(eval_args(paths_file, tmp_path / "full", "--high-level", "planner",
                          "--limit", "6", "--observed", "full", "--no-figures")) == 0
    assert "(6 resumed)" in capsys.readouterr().out
    again = json.loads((tmp_path / "full" / "summary.json").read_text())
    assert again["format"] == 2 and again["rows"] == json.loads(written)["rows"]


@pytest.mark.slow
def test_subset_of_low_level_failures(paths_file, tmp_path, capsys):
    out = tmp_path / "failures"
    assert main(eval_args(paths_file, out, "--high-level", "planner", "--limit", "12",
                          "--subset", "low-level-failures", "--no-figures")) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    episodes = lines(out / "episodes.jsonl")
    assert episodes and all(not r["low_level_success"] for r in episodes)
    low = [json.loads(s)["record"] for s in (tmp_path / "low.jsonl").read_text().splitlines()]
    assert len(episodes) == sum(not r["success"] for r in low)  # every failure, only those
    assert sorted(r["path"] for r in episodes) == sorted(r["path"] for r in low
                                                         if not r["success"])
    assert summary["success"] is None and summary["failed_recovery"] is None
    assert summary["recovery"]["rate"] == sum(r["success"] for r in episodes) / len(episodes)
    assert summary["maps"]["mini"]["success"] is None


@pytest.fixture()
def two_maps(monkeypatch, mini_grid):
    """`mini` and a second map `mini-b` (mini's grid with other paths), and `--map all`
    naming both, so runs over two maps take seconds."""
    from wayfinder_jax.envs.env import WayFinderEnv
    from wayfinder_jax.experiments import eval_options, evaluation
    from wayfinder_jax.world import maps

    sets = {name: make_paths("mini", "all", 4, levels=range(2, 7), seed=seed,
                             show_progress=False) for name, seed in (("mini", 5), ("mini-b", 6))}
    real_load_map = maps.load_map

    def load_split(args, name, preset):
        records = evaluation.fixed_subset(sets[name], args.limit)
        world = dataclasses.replace(real_load_map("mini"), name=name)
        return evaluation.LoadedSplit(world, records, mini_grid, WayFinderEnv.make_params(
            mini_grid, records.to_pathset(mini_grid)))

    monkeypatch.setattr(evaluation, "load_split", load_split)
    monkeypatch.setattr(eval_options, "LARGE_MAPS", ("mini", "mini-b"))
    real_names = maps.reference_names
    monkeypatch.setattr(maps, "reference_names", lambda: [*real_names(), "mini-b"])
    monkeypatch.setattr(maps, "load_map", lambda n: real_load_map("mini" if n == "mini-b" else n))
    return sets


def map_args(out, *maps, extra=()):
    return ["eval", *[a for m in maps for a in ("--map", m)], "--split", "all", "--out",
            str(out), "--store", str(out.parent / "low.jsonl"), "--quiet", "--no-figures",
            "--high-level", "planner", "--limit", "8", *extra]


@pytest.mark.slow
def test_a_run_made_map_by_map_equals_one_made_with_all(two_maps, tmp_path, capsys):
    by_map = tmp_path / "by-map"
    assert main(map_args(by_map, "mini")) == 0
    assert main(map_args(by_map, "mini-b")) == 0
    assert main(map_args(tmp_path / "all", "all")) == 0
    summary = json.loads((by_map / "summary.json").read_text())
    assert sorted(summary["maps"]) == ["mini", "mini-b"]
    assert [(r["label"], r["map"]) for r in summary["rows"]] == [
        ("none", "mini"), ("planner", "mini"), ("none", "mini-b"), ("planner", "mini-b")]
    assert "| MLLM model | mini | mini-b |" in (by_map / "tables.md").read_text()
    low = [json.loads(x) for x in (by_map / "low_level_episodes.jsonl").read_text().splitlines()]
    assert [r["map"] for r in low] == ["mini"] * 8 + ["mini-b"] * 8
    assert {r["high_level"] for r in low} == {"none"} and not any(r["queries"] for r in low)
    n = read_summary(by_map).rows[0].summary
    mini = low[:8]
    assert n == summarize_low_level([r["path"] for r in mini], [r["success"] for r in mini])
    assert (n.episodes, n.success.count, n.success.n) == (8, sum(r["success"] for r in mini), 8)
    assert n.recovery is None and n.buckets == {}
    capsys.readouterr()
    for run in ("by-map", "all"):
        assert main(["tables", str(tmp_path / run), "--out", str(tmp_path / f"t-{run}")]) == 0
    made = [(tmp_path / f"t-{run}" / "tables.md").read_text() for run in ("by-map", "all")]
    assert made[0] == made[1] and "| (I) WayFinder (default settings) |" in made[0]
    assert made[0] == (tmp_path / "all" / "tables.md").read_text()
    row_i = [s for s in made[0].splitlines() if s.startswith("| (I) WayFinder")][0]
    assert row_i.endswith(" | 1.00 |")  # relative to itself by construction


@pytest.mark.slow
def test_ablation_suite_runs_what_applies_and_resumes(two_maps, tmp_path, capsys):
    args = ["ablations", "--map", "all", "--split", "all", "--out", str(tmp_path / "suite"),
            "--store", str(tmp_path / "low.jsonl"), "--quiet", "--no-figures", "--limit", "4"]
    assert main(args) == 0
    suite = tmp_path / "suite"
    assert sorted(p.name for p in suite.iterdir() if p.is_dir()) == [
        "I-full", "I-partial", "VIII-full"]
    text = (suite / "tables.md").read_text()
    for title in ("Navigation accuracy, fully observed map", "Recovery rate, partially "
                  "observed map", "Ablation: recovery rate and relative path length"):
        assert f"**{title}" in text
    t5 = text.split("**Ablation")[1]
    assert [s.split(" | ")[0] for s in t5.splitlines() if s.startswith("| (")] == [
        "| (I) WayFinder (default settings)", "| (II) Using a smaller model",
        "| (III) Using a smaller model", "| (IV) No Coordinates in Language",
        "| (V) No Waypoint History", "| (VI) No Visual Component", "| (VII) No Path History",
        "| (VIII) Ground Truth Occupancy Grid"]
    assert "| (V) No Waypoint History | n/a | n/a |" in t5
    assert "the planner reads no prompt or image" in t5
    config = json.loads((suite / "VIII-full" / "config.json").read_text())
    assert config["wayfinder"]["ablation"] == "VIII" and config["wayfinder"]["reject_repeats"]
    capsys.readouterr()
    assert main(args) == 0
    assert capsys.readouterr().out.count("(4 resumed)") == 6  # 3 runs x 2 maps
    assert (suite / "tables.md").read_text() == text


@pytest.mark.slow
def test_repeat_rule_is_a_recorded_switch(paths_file, tmp_path, capsys):
    import argparse

    import numpy as np

    from wayfinder_jax.cli.eval import register
    from wayfinder_jax.closedloop.driver import decide
    from wayfinder_jax.experiments.eval_options import EvalOptions
    from wayfinder_jax.experiments.evaluation import default_out
    from wayfinder_jax.highlevel.llm import LLMResponse, QueryContext

    ctx = QueryContext(global_map=np.zeros((21, 21), np.int8), origin=(-10, -10), pose=(0, 0, 0),
                       goal=(9, 9), attempted=((6.0, 0.0),))
    answer = LLMResponse("[WAYPOINT]: (7, 2)", "m", 0.1)  # 2.24 m from (6, 0), 7.28 m away
    assert decide(answer, ctx, False)["reason"] == "within 4 m of an earlier waypoint"
    assert decide(answer, ctx, False, reject_repeats=False) == {
        "decision": "accepted", "waypoint": [7, 2], "reason": None}

    sub = argparse.ArgumentParser().add_subparsers()
    register(sub)
    parsed = sub.choices["eval"].parse_args(["--map", "mini", "--high-level", "planner",
                                             "--no-reject-repeats"])
    assert not parsed.reject_repeats
    options = EvalOptions.from_args(parsed)
    assert not options.wayfinder.reject_repeats
    assert default_out(options, "planner").name == "planner-partial-I-test-repeats"

    out = tmp_path / "run"
    assert main(eval_args(paths_file, out, "--high-level", "planner", "--limit", "4",
                          "--no-figures", "--no-reject-repeats")) == 0
    assert json.loads((out / "config.json").read_text())["wayfinder"]["reject_repeats"] is False
    assert main(eval_args(paths_file, out, "--high-level", "planner", "--limit", "4",
                          "--no-figures")) == 2
    assert "differs in wayfinder" in capsys.readouterr().err


PINNED_FLAGS = ("--high-level", "planner", "--limit", "3", "--no-figures", "--no-report")


def test_a_run_pins_its_path_set_by_content(paths_file, tmp_path, capsys):
    import numpy as np

    from wayfinder_jax.paths.records import PathRecords

    file = tmp_path / "set.npz"
    whole = PathRecords.load(paths_file)
    whole.save(file)
    out = tmp_path / "run"
    assert main(eval_args(file, out, *PINNED_FLAGS)) == 0
    whole.take(np.arange(0, len(whole), 2)).save(file)  # another set under the same name
    capsys.readouterr()
    assert main(eval_args(file, out, *PINNED_FLAGS)) == 2
    assert "differs in paths_sha256" in capsys.readouterr().err
    assert len(lines(out / "episodes.jsonl")) == 3  # nothing lost, nothing mixed in
    sha = json.loads((out / "config.json").read_text())["paths_sha256"]
    assert len(sha) == 64 and int(sha, 16) >= 0


def test_a_run_on_a_path_set_file_says_it_flew_that_file(paths_file, tmp_path):
    out = tmp_path / "run"
    assert main(eval_args(paths_file, out, *PINNED_FLAGS)) == 0
    assert json.loads((out / "config.json").read_text())["split"] == str(paths_file)
    assert {e["split"] for e in lines(out / "episodes.jsonl")} == {str(paths_file)}


# ---------------------------------------------------------------- inputs checked before any work
# (moved from tests/test_hard_edges.py; their imports are local, so the file's head is as it was)

def console_eval_args(paths_file, out, *extra):
    return ["eval", "--map", "mini", "--paths", str(paths_file), "--split", "all",
            "--out", str(out), "--store", str(out.parent / "low.jsonl"), "--quiet",
            "--no-figures", *extra]


@pytest.mark.slow
def test_http_200_garbage_shows_as_client_errors_on_the_console(mini_paths_file, tmp_path,
                                                                 capsys):
    from fake_llm_server import FakeLLMServer, Fault

    with FakeLLMServer() as server:
        server.push(*[Fault("raw", body=b"{}")] * 200)
        rc = main(console_eval_args(mini_paths_file, tmp_path / "run", "--high-level",
                                    "ollama", "--url", server.url, "--timeout", "5",
                                    "--limit", "12"))
    out = capsys.readouterr().out
    assert rc == 0, out
    errors = json.loads((tmp_path / "run" / "summary.json").read_text())
    line = next(s for s in out.splitlines() if "client errors" in s)
    assert f"{errors['maps']['mini']['client_errors']} client errors" in line
    assert errors["maps"]["mini"]["client_errors"] > 0


def test_map_and_paths_must_agree(mini_paths_file, tmp_path, capsys):
    rc = main(["eval", "--map", "neighborhood", "--paths", str(mini_paths_file), "--split",
               "all", "--store", str(tmp_path / "low.jsonl"), "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "was made for map 'mini'" in err and "not for --map neighborhood" in err


@pytest.mark.slow
def test_eval_on_your_own_map(write_small_map, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("WAYFINDER_CACHE", str(tmp_path / "cache"))
    file = write_small_map(tmp_path / "own.npz", "my own/map")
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


def test_client_inputs_are_checked_before_the_low_level_phase(mini_paths_file, tmp_path,
                                                               capsys):
    import time

    rc = main(console_eval_args(mini_paths_file, tmp_path / "r", "--high-level", "planner",
                                "--record", str(tmp_path)))
    assert rc == 2 and "--record" in capsys.readouterr().err
    t0 = time.monotonic()
    rc = main(console_eval_args(mini_paths_file, tmp_path / "d", "--high-level", "ollama",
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
    import time

    t0 = time.monotonic()
    assert main(["eval", *extra]) == 2
    assert message in capsys.readouterr().err and time.monotonic() - t0 < 5
