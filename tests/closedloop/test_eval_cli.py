"""`wayfinder eval --high-level ...` end to end on `mini`: files, resume, replay, errors."""

from __future__ import annotations

import json

import pytest

from wayfinder_jax.cli import main
from wayfinder_jax.paths import make_paths


@pytest.fixture(scope="module")
def paths_file(tmp_path_factory, mini_grid):
    path = tmp_path_factory.mktemp("paths") / "mini_all.npz"
    make_paths("mini", "all", 12, levels=range(2, 7), show_progress=False).save(path)
    return path


def eval_args(paths_file, out, *extra):
    return ["eval", "--map", "mini", "--paths", str(paths_file), "--split", "all",
            "--out", str(out), "--store", str(out.parent / "low.jsonl"), "--quiet", "--json",
            *extra]


def lines(path):
    return [json.loads(s) for s in path.read_text().splitlines()]


def test_planner_run_writes_resumes_and_refuses_another_config(paths_file, tmp_path, capsys):
    out = tmp_path / "run"
    record = tmp_path / "answers.jsonl"
    assert main(eval_args(paths_file, out, "--high-level", "planner", "--limit", "12",
                          "--record", str(record))) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["episodes"] == 12 and summary["high_level"] == "planner"
    assert {"success_rate", "wall_s", "recovery_rate", "failed_recovery_rate"} <= set(summary)
    first = lines(out / "episodes.jsonl")
    assert len(first) == 12 and len({r["path"] for r in first}) == 12
    assert all(r["map"] == "mini" and "low_level_success" in r for r in first)
    for name in ("config.json", "summary.json", "tables.md", "table4.csv"):
        assert (out / name).exists(), name
    assert list((out / "figures").glob("trajectories_mini.png"))
    ok = sum(r["success"] for r in first) / 12
    assert summary["success_rate"] == pytest.approx(ok)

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


def test_dead_server_stops_with_a_clear_error_and_keeps_episodes(paths_file, tmp_path, capsys):
    out = tmp_path / "dead"
    rc = main(eval_args(paths_file, out, "--high-level", "ollama", "--url",
                        "http://127.0.0.1:9", "--timeout", "2", "--limit", "20"))
    err = capsys.readouterr().err
    assert rc == 1
    assert "the high-level client failed" in err and "run the same command again" in err
    saved = lines(out / "episodes.jsonl") if (out / "episodes.jsonl").exists() else []
    assert all(not r["queries"] for r in saved)  # only episodes that never needed the model


def test_subset_without_a_high_level_is_refused(paths_file, tmp_path, capsys):
    assert main(eval_args(paths_file, tmp_path / "x", "--subset", "low-level-failures")) == 2
    assert "needs a high level" in capsys.readouterr().err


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


def test_subset_of_low_level_failures(paths_file, tmp_path, capsys):
    out = tmp_path / "failures"
    assert main(eval_args(paths_file, out, "--high-level", "planner", "--limit", "12",
                          "--subset", "low-level-failures", "--no-figures")) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    episodes = lines(out / "episodes.jsonl")
    assert episodes and all(not r["low_level_success"] for r in episodes)
    low = [json.loads(s) for s in (tmp_path / "low.jsonl").read_text().splitlines()]
    assert len(episodes) == sum(not r["success"] for r in low)  # every failure, only those
    assert summary["success_rate"] is None and summary["failed_recovery_rate"] is None
    assert summary["recovery_rate"] == sum(r["success"] for r in episodes) / len(episodes)
