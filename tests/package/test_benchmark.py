"""WayFinder-Bench 1.0: the pinned splits, results files, validation and paired comparison."""

import gzip
import json

import pytest

from wayfinder_jax.base.intervals import clustered_ci95, wilson
from wayfinder_jax.cli import main
from wayfinder_jax.experiments import benchmark as bench

# A stand-in split for neighborhood: 6 paths on 3 goals (the real one is checked below).
KEYS = {"0,0,0->5,5": 2, "1,0,0->5,5": 3, "0,1,0->7,7": 2, "1,1,0->7,7": 4,
        "2,2,0->9,9": 2, "3,2,0->9,9": 5}
SPLIT = {"neighborhood": KEYS}
N = bench.SPLITS["neighborhood"]


def _rows(successes):
    return [{"map": "neighborhood", "key": k, "success": bool(s), "steps": 3, "queries": 0,
             "low_level_success": None} for k, s in zip(KEYS, successes, strict=True)]


def _header():
    return {"label": "test", "high_level": "none", "low_level": "dqn", "policy_sha256": "ab",
            "preset": "cpu", "command": "wayfinder eval ...", "commit": "c0", "machine": "m",
            "date": "2026-12-25",
            "maps": {"neighborhood": {"split": "test", "map_sha256": N.map_sha256,
                                      "paths_sha256": N.paths_sha256}}}


def _write(tmp_path, rows, name="r.jsonl.gz"):
    return bench.write_results(tmp_path / name, _header(), rows)


def test_the_committed_splits_are_the_pinned_ones():
    from wayfinder_jax.paths.committed import load_paths

    for name, split in bench.SPLITS.items():
        records = load_paths(name, "test")
        assert records.meta["map_sha256"] == split.map_sha256
        assert records.content_sha256() == split.paths_sha256
        assert len(records) == split.episodes == len(bench.split_keys(name))


def test_a_results_file_round_trips_and_validates(tmp_path):
    success = [1, 1, 0, 0, 1, 0]
    path = _write(tmp_path, _rows(success))
    assert path.read_bytes() == _write(tmp_path, _rows(success), "again.jsonl.gz").read_bytes()
    table = bench.validate(bench.read_results(path), SPLIT)
    s = table["neighborhood"]
    goals = ["5,5", "5,5", "7,7", "7,7", "9,9", "9,9"]
    assert (s["episodes"], s["goals"], s["success_rate"]) == (6, 3, 0.5)
    assert s["success_ci95"] == clustered_ci95(success, goals)
    assert s["success_ci95_wilson"] == list(wilson(3, 6))
    assert "| neighborhood | 6 | 3 | 50.00% [12.53, 87.47] |" in bench.format_table(table)


def test_validation_names_each_missing_duplicated_or_foreign_path(tmp_path):
    rows = _rows([1] * 6)
    rows = rows[1:] + [rows[1], {**rows[2], "key": "9,9,0->1,1"}]
    path = _write(tmp_path, rows)
    with pytest.raises(bench.ResultsError) as err:
        bench.validate(bench.read_results(path), SPLIT)
    lines = str(err.value).splitlines()[1:]
    assert sorted(lines) == sorted(["neighborhood: path 1,0,0->5,5 appears twice",
                                    "neighborhood: path '9,9,0->1,1' is not in the split",
                                    "neighborhood: path 0,0,0->5,5 is missing"])


def test_validation_refuses_edited_summaries_hashes_and_values(tmp_path):
    path = _write(tmp_path, _rows([1, 0, 1, 0, 1, 0]))
    lines = gzip.decompress(path.read_bytes()).decode().splitlines()
    head = json.loads(lines[0])
    head["maps"]["neighborhood"]["success_rate"] = 0.6
    head["maps"]["neighborhood"]["paths_sha256"] = "0" * 64
    row = json.loads(lines[1])
    row["steps"] = 17  # over ceil(8 x 2)
    edited = tmp_path / "edited.jsonl"
    edited.write_text("\n".join([json.dumps(head), json.dumps(row)] + lines[2:]) + "\n")
    with pytest.raises(bench.ResultsError) as err:
        bench.validate(bench.read_results(edited), SPLIT)
    text = str(err.value)
    assert "paths_sha256 '000" in text and "steps 17 is not a whole number in [0, 16]" in text
    head["maps"]["neighborhood"]["paths_sha256"] = N.paths_sha256
    row["steps"] = 3
    edited.write_text("\n".join([json.dumps(head), json.dumps(row)] + lines[2:]) + "\n")
    with pytest.raises(bench.ResultsError, match="header's success_rate differ"):
        bench.validate(bench.read_results(edited), SPLIT)
    edited.write_text("not json\n")
    with pytest.raises(bench.ResultsError, match=r"edited.jsonl:1: not JSON"):
        bench.read_results(edited)


def test_compare_gives_the_paired_difference_on_the_same_paths(tmp_path):
    a = bench.read_results(_write(tmp_path, _rows([1, 0, 0, 1, 0, 1]), "a.jsonl.gz"))
    b = bench.read_results(_write(tmp_path, _rows([0, 0, 0, 0, 1, 0]), "b.jsonl.gz"))
    d = bench.compare(a, b)["neighborhood"]
    # the hand case of tests/package/test_intervals.py: +1/3, se 1/6, t(0.975, 2) = 4.302653
    assert d["mean"] == pytest.approx(1 / 3) and d["goals"] == 3
    assert d["hi"] == pytest.approx(1 / 3 + 4.302653 / 6, abs=1e-5)
    assert "A - B +33.33 points [-38.38, +105.04]" in bench.format_comparison({"nh": d})
    assert "no difference shown" in bench.format_comparison({"nh": d})
    # seeds on a side are averaged per path: B and B' average to 0.5 on paths 1 and 5
    b2 = bench.read_results(_write(tmp_path, _rows([1, 0, 0, 0, 0, 0]), "b2.jsonl.gz"))
    two = bench.compare(a, [b, b2])["neighborhood"]
    assert two["b_rate"] == pytest.approx((1 / 6 + 1 / 6) / 2)
    assert two["mean"] == pytest.approx(0.5 - 1 / 6)
    short = bench.read_results(_write(tmp_path, _rows([1] * 6)[:5], "c.jsonl.gz"))
    with pytest.raises(bench.ResultsError, match="fly different paths"):
        bench.compare(a, short)


def test_cli_compare_prints_each_map(tmp_path, capsys):
    a = _write(tmp_path, _rows([1, 0, 0, 1, 0, 1]), "a.jsonl.gz")
    b = _write(tmp_path, _rows([0, 0, 0, 0, 1, 0]), "b.jsonl.gz")
    assert main(["results", "compare", str(a), "--against", str(b)]) == 0
    out = capsys.readouterr().out
    assert "neighborhood: A 50.00%, B 16.67%, A - B +33.33 points" in out


def test_cli_validate_exits_1_with_one_line_per_problem(tmp_path, capsys):
    rows = _rows([1] * 6)[:5]
    path = _write(tmp_path, rows)
    assert main(["results", "validate", str(path)]) == 1
    lines = capsys.readouterr().err.splitlines()
    # against the real split: our 5 paths are foreign and its 1,110 are missing
    assert lines[0].endswith("is not a valid WayFinder-Bench 1.0 result:")
    assert lines[1] == "neighborhood: path '0,0,0->5,5' is not in the split"
    assert lines[-1] == f"... and {1115 - bench.MAX_PROBLEM_LINES} more"
    assert len(lines) == bench.MAX_PROBLEM_LINES + 2


def _store_line(key, optimal, cache="c1", policy="p1", success=True):
    """A low-level store line (`evaluate.STORE_FORMAT`): the key fields and its record."""
    from wayfinder_jax.closedloop.evaluate import LOW_LEVEL_FIELDS, STORE_FORMAT
    from wayfinder_jax.closedloop.records import RECORD_VERSION

    record = {**LOW_LEVEL_FIELDS, "version": RECORD_VERSION, "map": "neighborhood",
              "map_sha256": N.map_sha256, "region": [-240, -240, 240, 240], "index": 0,
              "path": key, "start": [0, 0, 0], "goal": [0, 0], "optimal": optimal,
              "success": success, "steps": optimal, "final_distance": 0.0,
              "trajectory": [], "events": [], "queries": [], "waypoints": [],
              "multiplier": 8.0, "split": "test", "low_level": "dqn"}
    return {"format": STORE_FORMAT, "cache": cache, "limit": 8 * optimal, "policy": policy,
            "preset": "cpu", "record": record}


def test_rows_from_a_store_take_one_policy_on_one_cache_build(tmp_path):
    keys = bench.split_keys("neighborhood")
    lines = [_store_line(k, o, success=i % 3 > 0) for i, (k, o) in enumerate(keys.items())]
    lines.append(_store_line(next(iter(keys)), 2, policy="other"))  # another policy: ignored
    store = tmp_path / "store.jsonl"
    store.write_text("".join(json.dumps(line) + "\n" for line in lines))
    rows = bench.rows_from_store(store, "neighborhood", "p1", "cpu")
    assert len(rows) == 1110 and sum(r["success"] for r in rows) == 740
    assert {r["queries"] for r in rows} == {0} and {r["low_level_success"] for r in rows} == {None}
    mixed = [dict(line, cache="c2") if i % 2 else line for i, line in enumerate(lines)]
    store.write_text("".join(json.dumps(line) + "\n" for line in mixed))
    with pytest.raises(bench.ResultsError, match="2 builds of its cache"):
        bench.rows_from_store(store, "neighborhood", "p1", "cpu")
    store.write_text("".join(json.dumps(line) + "\n" for line in lines[:1000]))
    with pytest.raises(bench.ResultsError, match="110 of neighborhood's 1110 test paths"):
        bench.rows_from_store(store, "neighborhood", "p1", "cpu")


def test_export_parses_both_sources_and_keeps_its_command():
    from wayfinder_jax.cli import build_parser

    parser = build_parser()
    for source in (["--run", "runs/x"], ["--store", "s.jsonl", "--policy", "shipped"]):
        args = parser.parse_args(["results", "export", *source, "--map", "all", "--label", "l",
                                  "--out", "o.jsonl.gz"])
        assert callable(args.run)  # the subcommand, not shadowed by an option's value


def test_export_of_a_run_directory_names_the_runs_high_level(tmp_path, capsys):
    """`results export --run` takes the high level from the run's config.json (it once took
    the first table row's label, the low-level row "none", for a planner run)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "closedloop"))
    from episode_factory import record, write_run_dir

    keys = bench.split_keys("neighborhood")
    records = [record(k, i % 3 != 0, 5, i % 2 == 0, 5, optimal=keys[k],
                      map_sha256=N.map_sha256) for i, k in enumerate(keys)]
    run = write_run_dir(tmp_path / "run", records, label="none")  # the low-level row first
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, "high_level": "planner"}))
    out = tmp_path / "planner.jsonl.gz"
    assert main(["results", "export", "--run", str(run), "--map", "neighborhood",
                 "--label", "p", "--command", "wayfinder eval ...", "--out", str(out)]) == 0
    results = bench.read_results(out)
    header, rows = results.header, results.rows
    assert header["high_level"] == "planner" and header["low_level"] == "dqn"
    assert len(rows) == len(keys) and sum(r["success"] for r in rows) == sum(
        i % 3 != 0 for i in range(len(keys)))
    (run / "config.json").write_text("[]")
    assert main(["results", "export", "--run", str(run), "--map", "neighborhood", "--label",
                 "p", "--command", "c", "--out", str(tmp_path / "again.jsonl.gz")]) == 2
    assert "config.json: holds a list, not a run's configuration" in capsys.readouterr().err
    assert not (tmp_path / "again.jsonl.gz").exists()
