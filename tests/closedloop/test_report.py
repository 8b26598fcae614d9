"""`wayfinder report`'s data without a browser: categories, chunks, prompts, tables, the
files written, and the errors of a directory that is not a run."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re

import pytest
from episode_factory import query, record, write_run_dir

from wayfinder_jax.cli import main
from wayfinder_jax.experiments import report, report_data
from wayfinder_jax.experiments.report import report_size, write_report
from wayfinder_jax.world.maps import load_map


def read_js(path, call: str) -> list:
    """The arguments of the one `WF.<call>(...)` a data file makes."""
    text = path.read_text()
    assert text.startswith(f"WF.{call}(") and text.endswith(");\n")
    return json.loads(f"[{text[len(call) + 4:-3]}]")


def mini_episode(path, success, ll_success, queries=(), optimal=4, **over):
    """An episode on the whole `mini` map (so the report can draw its top view)."""
    return record(path, success, 9, ll_success, 9, optimal=optimal, queries=list(queries),
                  map="mini", map_sha256=load_map("mini").sha256(), region=[-20, -20, 20, 20],
                  start=[0, 0, 90], goal=[3, 4], trajectory=[[0, 0, 90], [0, 4, 90], [3, 4, 0]],
                  events=[[1, "trigger"]], waypoints=[[3, 4]], **over)


def test_each_episode_is_in_its_outcome_filters():
    tags = report_data.episode_tags
    assert tags(record("a", True, 5, True, 5)) == ["reached"]
    assert tags(record("b", True, 5, False, 20)) == ["reached", "recovered"]
    assert tags(record("c", False, 20, True, 5)) == ["failed", "failed recovery"]
    assert tags(record("d", False, 20, False, 20)) == ["failed"]
    assert tags(record("e", True, 5, None, None)) == ["reached"]  # low level not flown
    assert [report_data.bucket_of(n) for n in (1, 4, 5, 13, 14, 99)] == [
        "<=4", "<=4", "5-13", "5-13", ">=14", ">=14"]


def test_chunks_and_list_order():
    assert [len(c) for c in report_data.chunks(list(range(250)), 100)] == [100, 100, 50]
    assert report_data.chunks([], 100) == []
    with pytest.raises(ValueError, match="chunk size must be >= 1"):
        report_data.chunks([1], 0)
    records = [record(p, True, 5, True, 5, index=i) for p, i in (("b", 2), ("a", 2), ("c", 0))]
    assert [r.path for r in report_data.ordered(records)] == ["c", "a", "b"]


@pytest.mark.parametrize("prompts, head, tail", [
    (["You are at (1, 2). Go.", "You are at (10, 2). Go."], "You are at (1", ", 2). Go."),
    (["same", "same"], "same", ""),
    (["aXa", "aa"], "a", "a"),  # head and tail never overlap in the shortest prompt
    (["abc", "xyz"], "", ""),
    ([], "", ""),
])
def test_prompt_frame_keeps_every_prompt(prompts, head, tail):
    assert report_data.prompt_frame(prompts) == (head, tail)
    for p in prompts:
        asked = dataclasses.replace(query("accepted", 0.1, 0.0), prompt=p)
        middle = report_data.query_entry(asked, (head, tail), None)["prompt"]
        assert head + middle + tail == p


def test_tables_print_every_rate_with_its_goal_clustered_interval():
    """Low level 5 of 12 on one goal: no between-goal variance, so Wilson's interval at 12
    (5/12 -> [19.33, 68.05]). WayFinder 3 of 4 on goals (1 of 2) and (2 of 2): p = 0.75,
    residuals 1 - 1.5 = -0.5 and 0.5, variance 2 x 0.5 / 16 = 0.0625 over binomial
    0.046875: effective n 3; Wilson at (0.75, 3): z^2 / n = 1.28049, centre (0.75 + 0.64024)
    / 2.28049 = 0.60963, half 1.96 / 2.28049 x sqrt(0.0625 + 0.10671) = 0.35354 ->
    [25.61, 96.32]."""
    from wayfinder_jax.closedloop.metrics import (
        MapSummary,
        Rate,
        RunSummary,
        SummaryRow,
        accounting,
    )

    low = MapSummary(12, success=Rate(((5, 12),)))
    wayfinder = MapSummary(4, success=Rate(((1, 2), (2, 2))), recovery=Rate(()),
                           latency_p50_s=1.234, queries=2345,
                           buckets={"<=4": Rate(((1, 2), (2, 2)))})
    summary = RunSummary("gemma3:27b", "dqn", {"mini": wayfinder}, (
        SummaryRow("none", "mini", None, None, low),
        SummaryRow("gemma3:27b", "mini", "partial", "I", wayfinder)), 1.0, {}, accounting([]))
    results, buckets = report_data.result_tables(summary)
    columns = results["columns"]
    low, wayfinder = (dict(zip(columns, row, strict=True)) for row in results["rows"])
    assert low["success"] == "41.67% [19.33, 68.05]" and low["observed"] == "-"
    assert wayfinder["success"] == "75.00% [25.61, 96.32]" and wayfinder["recovery"] == "-"
    assert wayfinder["goals"] == "2" and low["recovery"] == "-"
    assert wayfinder["episodes"] == "4" and wayfinder["queries"] == "2,345"
    assert wayfinder["latency p50"] == "1.23 s"
    assert buckets["rows"] == [["mini", "<=4", "4", "75.00% [25.61, 96.32]"]]
    assert "goal-clustered" in results["note"] and "goal-clustered" in buckets["note"]


def test_accounting_of_any_shape_becomes_tables():
    accounting = {
        "per_model": {"gemma3:27b": {"queries": 20000, "errors": 3, "wall_s": 3600.5},
                      "gemma3:4b": {"queries": 10, "retries": 1}},
        "per_server": [{"server": "http://a:11434", "latency_p50_s": 0.25}],
        "total": {"queries": 20010, "error_rate": 0.25, "error_rate_ci95": [0.2, 0.3],
                  "by_map": {"mini": {"queries": 5}}},
    }
    tables = {t["title"]: t for t in report_data.tables_of("Accounting", accounting)}
    per_model = tables["Accounting: per_model"]
    assert per_model["columns"] == ["", "queries", "errors", "wall_s", "retries"]
    assert per_model["rows"] == [["gemma3:27b", "20,000", "3", "3,600.50", "-"],
                                 ["gemma3:4b", "10", "-", "-", "1"]]
    assert tables["Accounting: per_server"]["rows"] == [["1", "http://a:11434", "0.25"]]
    assert tables["Accounting: total"]["rows"] == [["queries", "20,010"],
                                                   ["error_rate", "25.00% [20.00, 30.00]"]]
    assert tables["Accounting: total: by_map"]["rows"] == [["mini", "5"]]
    assert report_data.tables_of("x", 3)[0]["rows"] == [["3"]]


@pytest.fixture
def run_dir(tmp_path):
    """A `mini` run: 5 episodes of every outcome; one query whose state map was kept, one
    whose was not, one text-only; 4 chunks of 2 episodes with `CHUNK_EPISODES` at 2."""
    png = b"any bytes: the report links to state maps, it does not read them"
    kept_sha = hashlib.sha256(png).hexdigest()
    asked = [query("accepted", 1.5, 0.1, prompt=10, completion=20, image_sha256=kept_sha,
                   answer="[WAYPOINT]: (3, 4)", waypoint=[3, 4], server="http://a",
                   retries=1, server_errors=[["http://b", "LLMConnectionError: refused"]]),
             query("parse_error", 0.5, 0.1, reason="no [WAYPOINT] tag", image_sha256="f" * 64,
                   answer="I do not know"),
             query("rejected", None, 0.1, reason="occupied", reask=True, waypoint=[1.0, 1.0])]
    records = [mini_episode("p0", True, True, index=0),
               mini_episode("p1", True, False, asked, index=1),
               mini_episode("p2", False, True, index=2, optimal=14),
               mini_episode("p3", False, False, index=3),
               mini_episode("p4", True, True, index=4, optimal=7)]
    run = write_run_dir(tmp_path / "run", records)
    (run / "state_maps").mkdir()
    (run / "state_maps" / f"{kept_sha}.png").write_bytes(png)
    return run


def test_report_files_and_data(run_dir, monkeypatch):
    monkeypatch.setattr(report, "CHUNK_EPISODES", 2)
    index_html = write_report(run_dir)
    site = run_dir / "report"
    assert index_html == site / "index.html"
    for name in ("index.html", "report.js", "report.css", "data/topview_mini_0.png"):
        assert (site / name).stat().st_size > 0, name
    (index,) = read_js(site / "data" / "index.js", "index")
    assert index["counts"] == {"episodes": 5, "successes": 3, "queries": 3, "maps": 1}
    assert index["state_maps"] == "../state_maps/" and index["label"] == "gemma3:27b"
    (mini,) = index["maps"]
    assert mini["chunks"] == [f"data/episodes_mini_{k}.js" for k in range(3)]
    assert mini["regions"] == [{"region": [-20, -20, 20, 20], "image": "data/topview_mini_0.png",
                                "note": None}]
    listing = mini["list"]
    assert listing["path"] == ["p0", "p1", "p2", "p3", "p4"]
    assert listing["tags"] == [["reached"], ["reached", "recovered"], ["failed", "failed recovery"],
                               ["failed"], ["reached"]]
    assert listing["bucket"] == ["<=4", "<=4", ">=14", "<=4", "5-13"]
    assert listing["queries"] == [0, 3, 0, 0, 0]
    slug, k, episodes = read_js(site / "data" / "episodes_mini_0.js", "chunk")
    assert (slug, k, [e["position"] for e in episodes]) == ("mini", 0, [0, 1])
    queries = episodes[1]["queries"]
    assert [q["state_map"] for q in queries] == ["kept", "missing", "none"]
    assert [q["decision"] for q in queries] == ["accepted", "parse_error", "rejected"]
    assert queries[0]["server_errors"] == [["http://b", "LLMConnectionError: refused"]]
    assert queries[2]["reask"] is True
    assert read_js(site / "data" / "episodes_mini_2.js", "chunk")[2][0]["path"] == "p4"
    assert report_size(site) >= sum(f.stat().st_size for f in site.rglob("*") if f.is_file())


def test_a_run_without_state_maps_and_on_a_map_that_changed(run_dir, tmp_path):
    import shutil

    shutil.rmtree(run_dir / "state_maps")
    records = [record("q0", True, 5, True, 5, queries=[query(
        "accepted", 1.0, 0.1, image_sha256="e" * 64)])]  # neighborhood, map sha256 "aaa..."
    other = write_run_dir(tmp_path / "other", records)
    for run in (run_dir, other):
        write_report(run, tmp_path / f"{run.name}-report")
    (index,) = read_js(tmp_path / "run-report" / "data" / "index.js", "index")
    assert index["state_maps"] is None
    chunk = read_js(tmp_path / "run-report" / "data" / "episodes_mini_0.js", "chunk")[2]
    assert [q["state_map"] for q in chunk[1]["queries"]] == ["missing", "missing", "none"]
    (index,) = read_js(tmp_path / "other-report" / "data" / "index.js", "index")
    (region,) = index["maps"][0]["regions"]
    assert region["image"] is None and "has changed since the run" in region["note"]
    assert not list((tmp_path / "other-report" / "data").glob("*.png"))


def test_rebuilding_replaces_a_report_and_nothing_else(run_dir, tmp_path, capsys):
    out = tmp_path / "site"
    assert main(["report", str(run_dir), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith(f"wrote {out / 'index.html'} (") and "MB on disk, built in" in printed
    assert main(["report", str(run_dir), "--out", str(out)]) == 0  # its own report: replaced
    (index,) = read_js(out / "data" / "index.js", "index")
    assert index["state_maps"] == "../run/state_maps/"  # linked back to the run, not copied
    keep = tmp_path / "notes"
    keep.mkdir()
    (keep / "mine.txt").write_text("keep me")
    assert main(["report", str(run_dir), "--out", str(keep)]) == 2
    assert "holds files that are not a wayfinder report" in capsys.readouterr().err
    assert (keep / "mine.txt").read_text() == "keep me"
    assert not list(tmp_path.glob(".*tmp-*"))  # no staging folder left behind


@pytest.mark.parametrize("make, message", [
    (lambda d: d.write_text("x"), "is not a directory"),
    (lambda d: d.mkdir(), "is not an eval run directory: it holds no config.json"),
    (lambda d: (d.mkdir(), (d / "config.json").write_text("{}")), "holds no summary.json"),
    (lambda d: (d.mkdir(), (d / "config.json").write_text("[1]")), "not a run configuration"),
])
def test_a_directory_that_is_not_a_run_is_one_line(tmp_path, capsys, make, message):
    make(tmp_path / "run")
    assert main(["report", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_a_malformed_episodes_file_names_its_line(run_dir, capsys):
    lines = (run_dir / "episodes.jsonl").read_text().splitlines(keepends=True)
    (run_dir / "episodes.jsonl").write_text(lines[0] + '{"version": 3}\n' + "".join(lines[1:]))
    assert main(["report", str(run_dir)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "episodes.jsonl: line 2 is valid JSON but not an episode" in err[0]
    assert not (run_dir / "report").exists()


@pytest.mark.parametrize("layout", ["eval run", "web project"])
def test_a_folder_holding_data_index_js_is_never_replaced(run_dir, tmp_path, capsys, layout):
    """Only a folder holding exactly the files of a report's manifest is replaced: an eval
    run written to RUN/report, or a web project with its own data/index.js, is kept whole."""
    if layout == "eval run":
        out = run_dir / "report"
        files = {"config.json": "{}", "episodes.jsonl": "", "state_maps/x.png": "png",
                 "data/index.js": "WF.index({});\n"}
        argv = ["report", str(run_dir)]
    else:
        out = tmp_path / "web"
        files = {"src/app.js": "app()", "README": "mine", "data/index.js": "export {}"}
        argv = ["report", str(run_dir), "--out", str(out)]
    for name, text in files.items():
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text(text)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{out} holds files that are not a wayfinder report" in err[0], err
    assert {str(p.relative_to(out)): p.read_text() for p in out.rglob("*") if p.is_file()} == files


def test_a_report_edited_since_it_was_written_is_kept(run_dir, capsys):
    """A report whose files no longer match its manifest (one edited, one added) is not
    replaced; an untouched one is."""
    index = write_report(run_dir)
    write_report(run_dir)  # its own untouched report: replaced
    site = index.parent
    (site / "report.css").write_text("my own style")
    assert main(["report", str(run_dir)]) == 2
    assert "report.css" in capsys.readouterr().err
    assert (site / "report.css").read_text() == "my own style"
    fresh = write_report(run_dir, site.with_name("new") / "deep" / "fresh").parent
    assert fresh.is_dir()  # its parents made
    (fresh / "data" / "mine.js").write_text("keep")
    with pytest.raises(ValueError, match="data/mine.js is not one of its files"):
        write_report(run_dir, fresh)
    assert (fresh / "data" / "mine.js").read_text() == "keep"


def test_the_report_counts_only_the_episodes_eval_keeps(run_dir, capsys):
    """Episodes flown on another version of a map, which eval sets aside (`RunLog.
    keep_map_version`), are left out of the report's counts and lists as of its tables."""
    lines = (run_dir / "episodes.jsonl").read_text()
    stale = [dataclasses.replace(mini_episode(f"old{k}", False, False, index=10 + k),
                                 map_sha256="0" * 64) for k in range(6)]
    (run_dir / "episodes.jsonl").write_text(
        "".join(json.dumps(r.to_json()) + "\n" for r in stale) + lines)
    with pytest.warns(UserWarning, match="6 episodes of map 'mini' were flown on another "
                                         "version of it .* the report leaves them out"):
        write_report(run_dir)
    (index,) = read_js(run_dir / "report" / "data" / "index.js", "index")
    assert index["counts"]["episodes"] == 5 and index["counts"]["successes"] == 3
    (mini,) = index["maps"]
    assert mini["episodes"] == 5 and mini["list"]["path"] == ["p0", "p1", "p2", "p3", "p4"]
    assert mini["regions"][0]["note"] is None  # drawn: the kept version is the map's


def edit_episode(run, line: int, **fields):
    """Set `fields` of line `line` (0-based) of a run's episodes.jsonl (a query's fields as
    `query_<name>`, on its first query)."""
    path = run / "episodes.jsonl"
    rows = [json.loads(x) for x in path.read_text().splitlines()]
    for name, value in fields.items():
        if name.startswith("query_"):
            rows[line]["queries"][0][name[6:]] = value
        else:
            rows[line][name] = value
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def edit_summary(run, edit):
    path = run / "summary.json"
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


@pytest.mark.parametrize("edit, message", [
    (lambda run: edit_episode(run, 0, optimal=-1), "episodes.jsonl: .*path 'p0'.*optimal = -1"),
    (lambda run: edit_episode(run, 1, query_prompt=5), "episodes.jsonl: .*path 'p1'.*prompt = 5"),
    (lambda run: edit_episode(run, 2, final_distance=float("nan")),
     "episodes.jsonl: .*path 'p2'.*final_distance = nan"),
    (lambda run: edit_summary(run, lambda s: s.update(maps=[1, 2])),
     r"summary.json: maps = \[1, 2\] is not an object"),
    (lambda run: edit_summary(run, lambda s: s["maps"]["mini"].update(buckets=[1])),
     r"summary.json: maps.mini.buckets = \[1\] is not an object"),
    (lambda run: edit_summary(run, lambda s: s["rows"][0]["summary"].update(spl="abc")),
     r"summary.json: rows\[0\].summary.spl = 'abc' is not a number"),
    (lambda run: edit_summary(run, lambda s: s["rows"][0]["summary"]["success"].update(
        per_goal=[[2, 1]])), r"summary.json: rows\[0\].summary.success.per_goal\[0\] = "
                             r"\[2, 1\] is not \[count, n\]"),
    (lambda run: edit_summary(run, lambda s: s.update(label=float("inf"))),
     "summary.json: label = inf is not a string"),
    (lambda run: edit_summary(run, lambda s: s["accounting"]["total"].update(
        wall_s=float("nan"))), r"summary.json: accounting.total.wall_s = nan is not a finite"),
    (lambda run: (run / "config.json").write_text('{"wayfinder": {"multiplier": NaN}}'),
     "config.json: wayfinder.multiplier = nan is not a finite number"),
])
def test_a_one_field_edit_is_one_line_naming_file_and_field(run_dir, capsys, edit, message):
    edit(run_dir)
    assert main(["report", str(run_dir)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(message, err[0]), err
    assert not (run_dir / "report").exists()
