"""`wayfinder eval` over several model servers, and its query budget, on `mini`."""

from __future__ import annotations

import json
import threading

import pytest
from fake_llm_server import FakeLLMServer

from wayfinder_jax.cli import main
from wayfinder_jax.cli.eval import BUDGET_EXIT, STALLED_EXIT

DELIVERY = {"server", "retries", "server_errors", "latency_s", "overhead_s"}
"""Query fields that say how an answer was delivered, not what it was."""


def args(paths_file, out, *extra):
    return ["eval", "--map", "mini", "--paths", str(paths_file), "--split", "all",
            "--out", str(out), "--store", str(out.parent / "low.jsonl"), "--quiet",
            "--no-figures", "--timeout", "5", *extra]


def outcomes(out) -> list[dict]:
    """Each episode of a run as flown, without how its answers were delivered."""
    episodes = [json.loads(s) for s in (out / "episodes.jsonl").read_text().splitlines()]
    for e in episodes:
        e["queries"] = [{k: v for k, v in q.items() if k not in DELIVERY} for q in e["queries"]]
    return sorted(episodes, key=lambda e: e["index"])


class KillAfter:
    """An answer function that stops its own server after `n` answers (a replica dying
    mid-run: later connections are refused). With `exactly`, the queries already in flight
    past the n-th get no answer either (their connection is dropped), so exactly `n` answers
    leave the server however slowly the machine runs."""

    def __init__(self, n: int, exactly: bool = False):
        self.n, self.seen, self.server, self.exactly = n, 0, None, exactly
        self.lock = threading.Lock()

    def __call__(self, prompt: str) -> str:
        from fake_llm_server import default_answer

        with self.lock:
            self.seen += 1
            if self.seen == self.n:
                threading.Thread(target=self.server.stop, daemon=True).start()
            if self.exactly and self.seen > self.n:
                self.seen -= 1
                raise ConnectionAbortedError("the replica died before answering")
        return default_answer(prompt)


@pytest.mark.slow
def test_four_servers_one_killed_one_garbage_one_of_another_model_give_one_servers_outcomes(
        mini_paths_file, tmp_path, capsys):
    """Replicas that die, answer HTTP 200 garbage or serve another model are failed over,
    backed off and named; the outcomes are one good server's; a URL token is never shown."""
    from fake_llm_server import Fault

    with FakeLLMServer() as one:
        assert main(args(mini_paths_file, tmp_path / "one", "--high-level", "ollama",
                         "--limit", "30", "--url", one.url)) == 0
    kill = KillAfter(3)
    fakes = [FakeLLMServer(delay_s=0.01), FakeLLMServer(answer=kill, delay_s=0.01),
             FakeLLMServer(delay_s=0.01), FakeLLMServer(delay_s=0.01, serves="gemma3:4b")]
    kill.server = fakes[1]
    fakes[2].push(*[Fault("raw", body=b'{"model": "gemma3:27b"}')] * 1000)
    for f in fakes:
        f.start()
    urls = [f.url for f in fakes]
    given = [urls[0].replace("http://", "http://sk-TOKEN-1@"), *urls[1:]]
    try:
        rc = main(args(mini_paths_file, tmp_path / "four", "--high-level", "ollama",
                       "--limit", "30", "--max-in-flight", "2",
                       *[a for u in given for a in ("--url", u)]))
    finally:
        for f in fakes:
            f.stop()
    printed = capsys.readouterr()
    assert rc == 0, printed
    four = outcomes(tmp_path / "four")
    assert four == outcomes(tmp_path / "one") and len(four) == 30  # nothing lost
    assert all(q["decision"] != "client_error" and q["model"] == "gemma3:27b"
               for e in four for q in e["queries"])
    acc = json.loads((tmp_path / "four" / "summary.json").read_text())["accounting"]
    assert list(acc["per_model"]) == ["gemma3:27b"]
    served = acc["per_server"]
    shown = [given[0].replace("sk-TOKEN-1", "***"), *urls[1:]]
    assert sorted(served) == sorted(shown)
    assert served[urls[1]]["queries"] == kill.seen >= 3 and served[urls[1]]["errors"] >= 1
    for bad in urls[2:]:
        assert served[bad]["queries"] == 0 and served[bad]["errors"] >= 1
        assert f"server {bad}: 0 queries answered, {served[bad]['errors']} errors" in printed.out
    assert sum(s["queries"] for s in served.values()) == acc["total"]["queries"]
    assert acc["total"]["server_errors"] == sum(s["errors"] for s in served.values())
    assert (f"server {urls[1]}: {kill.seen} queries answered, {served[urls[1]]['errors']} "
            f"errors") in printed.out
    assert f"server {shown[0]}: " in printed.out
    stored = [p for p in (tmp_path / "four").rglob("*") if p.is_file()]
    assert any(p.name == "run.lock" for p in stored) and any(p.suffix == ".html" for p in stored)
    assert all(b"sk-TOKEN" not in p.read_bytes() for p in stored)
    assert "sk-TOKEN" not in printed.out + printed.err


@pytest.mark.slow
def test_a_query_budget_stops_cleanly_and_the_same_command_resumes(mini_paths_file, tmp_path,
                                                                  capsys):
    flags = ["--high-level", "planner", "--limit", "30"]
    whole = tmp_path / "whole"
    assert main(args(mini_paths_file, whole, *flags, "--no-report")) == 0
    assert not (whole / "report").exists() and "report:" not in capsys.readouterr().out
    asked = json.loads((whole / "summary.json").read_text())["accounting"]["total"]["queries"]
    assert asked > 6
    part = tmp_path / "part"
    assert main(args(mini_paths_file, part, *flags, "--max-queries-total", "6")) == BUDGET_EXIT
    err = capsys.readouterr().err
    assert "the query budget is reached" in err and "the same command resumes" in err
    summary = json.loads((part / "summary.json").read_text())
    assert summary["stopped"] and summary["accounting"]["total"]["queries"] <= 6
    saved = outcomes(part)
    assert saved and len(saved) < 30
    assert all(e in outcomes(whole) for e in saved)  # what was finished is as in a whole run
    assert main(args(mini_paths_file, part, *flags)) == 0  # resumed without a budget
    assert outcomes(part) == outcomes(whole)
    assert json.loads((part / "summary.json").read_text())["stopped"] is None
    index = part / "report" / "index.html"  # each eval writes the run's report
    assert index.is_file() and f"report: {index}" in capsys.readouterr().out


@pytest.mark.slow
def test_a_budget_that_finishes_nothing_says_so_and_every_answer_is_counted(mini_paths_file,
                                                                          tmp_path, capsys):
    out = tmp_path / "run"

    def command(budget: int) -> tuple[int, str, int]:
        """Exit status, stderr and the accounting's total after one command."""
        rc = main(args(mini_paths_file, out, "--high-level", "ollama", "--url", server.url,
                       "--limit", "30", "--no-report", "--max-queries-total", str(budget)))
        total = json.loads((out / "summary.json").read_text())["accounting"]["total"]
        return rc, capsys.readouterr().err, total["queries"]

    with FakeLLMServer() as server:
        rc, err, counted = command(6)  # the first command finishes the easy paths
        assert rc == BUDGET_EXIT and "the same command resumes" in err
        assert counted == server.count("/api/chat") == 6  # in-flight episodes' included
        done = len(outcomes(out))
        rc, err, counted = command(6)  # the rest need more than 6 queries to finish one
        assert rc == STALLED_EXIT and "the same command resumes" not in err
        assert "no episode finished, so the same command would stop here again" in err
        assert len(outcomes(out)) == done and counted == server.count("/api/chat") > 6
        enough = int(err.split("--max-queries-total ")[-1].split()[0])
        assert f"{enough} is sure to finish one ({30 - done} episodes in flight x " \
               f"--max-queries 10" in err
        assert command(enough)[0] in (0, BUDGET_EXIT) and len(outcomes(out)) > done


@pytest.mark.slow
def test_the_answers_of_episodes_a_dead_server_leaves_in_flight_are_kept(mini_paths_file,
                                                                        tmp_path, capsys):
    from wayfinder_jax.closedloop.eval_dir import RunLog

    kill = KillAfter(3, exactly=True)
    with FakeLLMServer(answer=kill) as server:
        kill.server = server
        rc = main(args(mini_paths_file, tmp_path / "run", "--high-level", "ollama", "--url",
                       server.url, "--limit", "30", "--no-report", "--timeout", "30"))
    assert rc == 1 and "the high-level client failed" in capsys.readouterr().err
    log = RunLog(tmp_path / "run", json.loads((tmp_path / "run" / "config.json").read_text()))
    assert log.abandoned and log.queries_asked == kill.seen == 3  # every answer is kept


def test_servers_file_is_read_and_checked(tmp_path, capsys):
    from wayfinder_jax.experiments.eval_options import read_servers

    good = tmp_path / "servers.txt"
    good.write_text("# replicas\nhttp://10.0.0.1:8000\n\nhttp://10.0.0.2:8000  # second\n")
    assert read_servers(str(good)) == ("http://10.0.0.1:8000", "http://10.0.0.2:8000")
    bad = tmp_path / "bad.txt"
    bad.write_text("http://10.0.0.1:8000\n10.0.0.2:8000\n")
    with pytest.raises(ValueError, match=r"bad.txt, line 2: .*not an http:// or https://"):
        read_servers(str(bad))
    assert main(["eval", "--map", "mini", "--high-level", "planner", "--url",
                 "http://10.0.0.1:1"]) == 2
    assert "--high-level planner asks none" in capsys.readouterr().err
    assert main(["eval", "--map", "mini", "--high-level", "ollama", "--servers", str(good),
                 "--url", "http://10.0.0.1:8000"]) == 2
    assert "a server is named twice" in capsys.readouterr().err


def test_one_server_with_two_tokens_is_named_twice_and_no_token_is_shown(capsys):
    assert main(["eval", "--map", "mini", "--high-level", "ollama", "--url",
                 "http://sk-AAAA@10.0.0.1:8000", "--url", "http://sk-BBBB@10.0.0.1:8000/"]) == 2
    err = capsys.readouterr().err
    assert "a server is named twice" in err and "sk-" not in err
