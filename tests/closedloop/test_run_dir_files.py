"""A run directory's own files, garbled, and outputs that are files: one line each."""

import pytest
from episode_factory import record

from wayfinder_jax.cli import main
from wayfinder_jax.closedloop.eval_dir import RunLog, add_low_level, read_low_level
from wayfinder_jax.closedloop.records import EpisodeRecord


def test_a_garbled_low_level_file_names_itself_and_an_old_one_is_refused(tmp_path):
    low = tmp_path / "low_level_episodes.jsonl"
    low.write_text('[1, 2]\n{"version": 3}\n')
    with pytest.raises(ValueError, match=r"low_level_episodes.jsonl: line 1 is valid JSON but "
                                         r"not a low-level episode record"):
        read_low_level(tmp_path)
    low.unlink()
    first = record("0,0,0->5,5", True, 4, None, None)
    add_low_level(tmp_path, "neighborhood", [first])
    # a later command's records replace the same path's, and those of another map version
    again = [record("0,0,0->5,5", False, 9, None, None),
             record("1,0,0->5,5", True, 6, None, None)]
    add_low_level(tmp_path, "neighborhood", again)
    assert read_low_level(tmp_path) == again
    other = record("2,0,0->5,5", True, 6, None, None, map_sha256="b" * 64)
    add_low_level(tmp_path, "neighborhood", [other])
    assert read_low_level(tmp_path) == [other]
    assert all(isinstance(r, EpisodeRecord) for r in read_low_level(tmp_path))
    (tmp_path / "low_level.json").write_text('{"mini": {"p": true}}')
    for read in (read_low_level, lambda d: RunLog(d, {})):
        with pytest.raises(ValueError, match=r"low_level.json holds the low-level outcomes of "
                                             r"an older wayfinder .* delete it and rerun"):
            read(tmp_path)


@pytest.mark.parametrize("argv", [
    ["train", "--map", "mini", "--out", "FILE"],
    ["tables", "RUN", "--out", "FILE"],
    ["demo", "--out", "FILE"],
    ["eval", "--map", "mini", "--store", "DIR"],
])
def test_outputs_that_cannot_be_written_are_one_line(tmp_path, capsys, argv):
    (tmp_path / "FILE").write_text("x")
    (tmp_path / "DIR").mkdir()
    argv = [str(tmp_path / a) if a in ("FILE", "DIR", "RUN") else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ("is a file" in err[0] or "is a directory" in err[0])


@pytest.mark.parametrize("flag, value", [("--window", "1000000000"), ("--timeout", "1e10"),
                                         ("--max-queries", "100000")])
def test_sizes_that_would_hang_are_refused_by_argparse(capsys, flag, value):
    with pytest.raises(SystemExit) as info:
        main(["eval", "--map", "mini", "--high-level", "planner", flag, value])
    assert info.value.code == 2
    assert f"argument {flag}: " in capsys.readouterr().err.strip().splitlines()[-1]


@pytest.mark.parametrize("text, match", [
    ("{broken", "summary.json is not JSON"),
    ('{"rows": [{"label": "none", "observed": null, "ablation": null, "summary": {}}]}',
     "it is summary format 1, not 2 (typed summaries, goal-clustered intervals); rerun the "
     "run's `wayfinder eval` command to rewrite it from episodes.jsonl"),
    ('{"format": 2, "label": "x", "low_level": "dqn", "maps": {}, "rows": [{"label": "none"}]}',
     "summary.json: rows[0].map is missing (the file was edited; rerun"),
    ('[1, 2]', "summary.json: it is not a JSON object")])
def test_tables_name_a_garbled_summary(tmp_path, capsys, text, match):
    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json").write_text(text)
    assert main(["tables", str(run), "--out", str(tmp_path / "t")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0] and "summary.json" in err[0]
