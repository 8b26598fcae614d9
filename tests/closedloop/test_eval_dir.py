"""Run-directory episodes: one count per episode, and only those of the map version flown."""

import json

import pytest
from episode_factory import record

from wayfinder_jax.closedloop.eval_dir import RunLog, load_episodes


def episode(path, success=True, map_name="mini", sha="a" * 64, region=(-20, -20, 20, 20)):
    return record(path, success, 4, True, 4, map=map_name, map_sha256=sha, region=list(region))


def write(path, records):
    path.write_text("".join(json.dumps(r.to_json()) + "\n" for r in records))


def test_a_repeated_episode_line_counts_once(tmp_path):
    file = tmp_path / "episodes.jsonl"
    records = [episode(f"p{i}", success=i % 2 == 0) for i in range(20)]
    write(file, records + [records[3]])  # a line appended twice (e.g. two writers)
    with pytest.warns(UserWarning, match=r"line 21 repeats the episode of line 4 .*p3"):
        got = load_episodes(file)
    assert got == records
    # the same path on another map version or region is another episode, not a repeat
    other = [episode("p3", sha="b" * 64), episode("p3", region=(0, 0, 10, 10))]
    write(file, records + other)
    assert len(load_episodes(file)) == 22
    assert other[1].key == ("mini", "a" * 64, (0, 0, 10, 10), "p3")


def test_episodes_of_another_map_version_are_set_aside(tmp_path):
    log_dir = tmp_path / "run"
    log = RunLog(log_dir, {"split": "test"})
    for i in range(4):
        log.append(episode(f"old{i}", sha="b" * 64))  # the map before a one-cell change
    log.append(episode("city-0", map_name="city", sha="c" * 64))
    log.append(episode("new0"))
    again = RunLog(log_dir, {"split": "test"})
    with pytest.warns(UserWarning, match=r"4 episodes of map 'mini' were flown on another "
                                         r"version.*bbbbbbbbbbbb.*now aaaaaaaaaaaa"):
        again.keep_map_version("mini", "a" * 64, [-20, -20, 20, 20])
    assert again.done_keys("mini") == {"new0"}
    assert [r.path for r in again.of_map("city")] == ["city-0"]  # other maps untouched
    assert len((log_dir / "episodes.jsonl").read_text().splitlines()) == 6  # nothing deleted
    with pytest.warns(UserWarning, match="5 episodes of map 'mini' .*or another region"):
        RunLog(log_dir, {"split": "test"}).keep_map_version("mini", "a" * 64, [0, 0, 9, 9])


def test_a_full_disk_keeps_the_episodes_before_it(tmp_path, monkeypatch):
    import builtins
    import errno

    log = RunLog(tmp_path / "run", {"split": "test"})
    log.append(episode("p0"))
    real_open = builtins.open

    def full_disk(file, mode="r", *args, **kwargs):
        if str(file).endswith("episodes.jsonl") and "a" in mode:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_open(file, mode, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", full_disk)
    with pytest.raises(ValueError, match=r"could not be written \(No space left on device\); "
                                         r"the 1 episodes before it are kept"):
        log.append(episode("p1"))
    monkeypatch.undo()
    assert [r.path for r in load_episodes(tmp_path / "run" / "episodes.jsonl")] == ["p0"]


def test_a_line_of_another_format_is_refused_with_its_number(tmp_path):
    file = tmp_path / "episodes.jsonl"
    good = episode("p0").to_json()
    old = {k: v for k, v in good.items() if k not in ("version", "goal", "start")}
    file.write_text(json.dumps(good) + "\n" + json.dumps(old) + "\n")
    with pytest.raises(ValueError, match=r"line 2 is valid JSON but not an episode record "
                                         r"\(record version None, this wayfinder reads "
                                         r"versions 2, 3"):
        load_episodes(file)
    bad_query = {**good, "queries": [{"decision": "maybe"}]}
    file.write_text(json.dumps(bad_query) + "\n")
    with pytest.raises(ValueError, match="line 1 .*a query must hold exactly"):
        load_episodes(file)


def test_records_survive_their_json_round_trip():
    from episode_factory import query

    rec = record("p0", True, 4, False, 9, queries=[query("rejected", 1.5, 0.1,
                                                         reason="out of bounds")])
    again = type(rec).from_json(json.loads(json.dumps(rec.to_json())))
    assert again == rec and again.queries[0].reason == "out of bounds"
    assert again.to_json()["version"] == 3


def test_a_version_2_line_reads_with_empty_server_fields():
    """Runs written before queries named their server (version 2) still resume."""
    from episode_factory import query

    rec = record("p0", True, 4, False, 9, queries=[query("accepted", 1.5, 0.1)])
    old = rec.to_json()
    old["version"] = 2
    for q in old["queries"]:
        for name in ("server", "retries", "server_errors"):
            del q[name]
    again = type(rec).from_json(json.loads(json.dumps(old)))
    assert again.queries[0].server is None and again.queries[0].retries == 0
    assert again.queries[0].server_errors == [] and again == rec
    old["version"] = 3  # a version-3 line must hold them
    with pytest.raises(ValueError, match="a query must hold exactly"):
        type(rec).from_json(old)


# ------------------------------------------------- checked inputs (from tests/test_hard_edges.py)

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
    import subprocess
    import sys

    run = tmp_path / "run"
    run.mkdir()
    code = ("import sys, time; from pathlib import Path; "
            "from wayfinder_jax.base.rundir import lock_run_dir; "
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


def test_a_run_resumes_with_other_transport_settings_only(tmp_path):
    """`max_in_flight` (how queries travel) may change on resume; what is flown may not."""
    from wayfinder_jax.closedloop.eval_dir import RunLog
    from wayfinder_jax.closedloop.settings import WayFinderConfig

    def config(**settings):
        return {"split": "test", "wayfinder": WayFinderConfig(**settings).to_json()}

    RunLog(tmp_path / "run", config(max_in_flight=4))
    RunLog(tmp_path / "run", config(max_in_flight=16))
    with pytest.raises(ValueError, match=r"different configuration \(differs in wayfinder\)"):
        RunLog(tmp_path / "run", config(max_in_flight=16, window=5))
    stored = json.loads((tmp_path / "run" / "config.json").read_text())
    assert "max_in_flight" not in stored["wayfinder"] and stored["wayfinder"]["window"] == 8


def test_the_lock_file_holds_no_url_token(tmp_path, monkeypatch):
    import sys

    monkeypatch.setattr(sys, "argv", ["wayfinder", "eval", "--url", "http://sk-TOKEN@h:1",
                                      "--url", "http://me:PW@h:2"])
    RunLog(tmp_path / "run", {})
    held = (tmp_path / "run" / "run.lock").read_text()
    assert "http://***@h:1" in held and "http://me:***@h:2" in held
    assert "sk-TOKEN" not in held and "PW" not in held
