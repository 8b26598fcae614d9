"""Hard edges (issue 19): every query bounded, every input checked at the boundary.

Each case failed on the code before the fix; the misbehaving server is the loopback fake of
tests/highlevel with its `trickle`, `huge` and `raw` faults.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "highlevel"))

from fake_llm_server import FakeLLMServer, Fault, make_png  # noqa: E402

from wayfinder_jax.cli import main  # noqa: E402
from wayfinder_jax.highlevel.concurrency import query_many  # noqa: E402
from wayfinder_jax.highlevel.http_common import cancel_all  # noqa: E402
from wayfinder_jax.highlevel.llm import (  # noqa: E402
    LLMBadResponse,
    LLMCancelled,
    LLMTimeout,
)
from wayfinder_jax.highlevel.ollama import OllamaClient  # noqa: E402
from wayfinder_jax.highlevel.openai_compat import OpenAIClient  # noqa: E402
from wayfinder_jax.highlevel.recording import RecordingClient, ReplayClient  # noqa: E402
from wayfinder_jax.paths import make_paths  # noqa: E402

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


def test_cancel_all_ends_waiting_queries_at_once(server):
    server.push(*[Fault("trickle", interval_s=0.05)] * 3)
    client = OllamaClient(server.url, MODEL, timeout_s=30, **QUICK)
    threading.Timer(0.3, cancel_all).start()
    t0 = time.monotonic()
    answers = query_many(client, [("a", PNG), ("b", PNG), ("c", PNG)], max_in_flight=3)
    assert time.monotonic() - t0 < 1.0
    assert all(isinstance(a, LLMCancelled) for a in answers)
    assert "[WAYPOINT]" in client.query("after", PNG).text  # later queries run normally


def test_ctrl_c_in_query_many_returns_at_once(server):
    server.push(*[Fault("trickle", interval_s=0.05)] * 2)
    client = OllamaClient(server.url, MODEL, timeout_s=30, **QUICK)
    threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT)).start()  # a real Ctrl-C
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        query_many(client, [("a", PNG), ("b", PNG)], max_in_flight=2)
    assert time.monotonic() - t0 < 1.0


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

@pytest.fixture(scope="module")
def mini_paths_file(tmp_path_factory, mini_grid):
    path = tmp_path_factory.mktemp("paths") / "mini_all.npz"
    make_paths("mini", "all", 12, levels=range(2, 7), show_progress=False).save(path)
    return path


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
