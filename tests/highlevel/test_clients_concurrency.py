"""query_many ordering, bounded concurrency, errors as values; the `llm check` command."""

from __future__ import annotations

import argparse
import json
import os
import signal
import threading
import time
from collections.abc import Callable

import numpy as np
import pytest
from fake_llm_server import FakeLLMServer, Fault, default_answer, make_png

from wayfinder_jax.cli import llm as llm_cli
from wayfinder_jax.cli import main
from wayfinder_jax.highlevel import concurrency
from wayfinder_jax.highlevel.concurrency import query_many
from wayfinder_jax.highlevel.http_common import cancel_all
from wayfinder_jax.highlevel.llm import (
    LLMCancelled,
    LLMError,
    LLMHTTPError,
    LLMResponse,
    LLMUnsupported,
    QueryContext,
)
from wayfinder_jax.highlevel.ollama import OllamaClient
from wayfinder_jax.highlevel.planner import PlannerClient

FAST = dict(timeout_s=2.0, connect_timeout_s=1.0, max_retries=1, backoff_s=0.01)
QUICK = dict(connect_timeout_s=0.5, max_retries=2, backoff_s=0.01, backoff_max_s=0.05,
             retry_after_max_s=0.1)
MODEL = "gemma3:27b"
PNG = make_png(16, 16, seed=3)
FAILSAFE_S = 120.0
"""Bounds the waits of the cancellation tests, which never reach it when the code works: a
bug shows as a failure instead of a hang. Their queries' deadline (600 s) is longer, so
the deadline never ends a held query first."""


@pytest.fixture
def server():
    with FakeLLMServer() as srv:
        yield srv


def act_once(ready: Callable[[], bool], act: Callable[[], None],
             unblock: Callable[[], None]) -> threading.Event:
    """In a thread: wait for `ready()` (a blocking wait, False when it gave up), then
    `act()`. Set the returned event when the test has seen the act take effect; if it did
    not (or `ready()` gave up), `unblock()` lets the test fail instead of hanging."""
    seen = threading.Event()

    def run():
        if ready():
            act()
            if seen.wait(FAILSAFE_S):
                return
        unblock()

    threading.Thread(target=run, daemon=True).start()
    return seen


def ctrl_c() -> None:
    os.kill(os.getpid(), signal.SIGINT)  # a real Ctrl-C: the signal, to the process


class HeldClient:
    """A client whose every query waits until the test sets `release` (no network)."""

    model = "held"

    def __init__(self):
        self.release = threading.Event()
        self.started: list[str] = []  # prompts, in the order their queries began
        self._changed = threading.Condition()

    def query(self, prompt, image_png, *, context=None):
        with self._changed:
            self.started.append(prompt)
            self._changed.notify_all()
        self.release.wait()
        return LLMResponse(text=prompt, model=self.model, latency_s=0.0)

    def wait_started(self, n: int) -> bool:
        with self._changed:
            return self._changed.wait_for(lambda: len(self.started) >= n, FAILSAFE_S)


def test_order_and_bounded_concurrency(server):
    """16 requests, at most 8 in flight: the server holds each until it holds 8 at once, gives
    a 9th half a second to arrive (a correct query_many sends none: passing never depends on
    that time), then answers them all; the answers come back in request order. (A timed
    version, 16 answers of 0.1 s within 0.2-1 s, failed on two loaded cores.)"""
    release, seen = threading.Event(), []
    server.push(*[Fault("hold", release=release)] * 16)
    client = OllamaClient(server.url, MODEL, timeout_s=600, connect_timeout_s=60,
                          max_retries=0)
    reqs = [(f"prompt {i}", make_png(8, 8, i)) for i in range(16)]

    def look_then_answer():
        seen.append(server.wait_for(lambda: server.held > 8, 0.5))
        seen.append(server.count("/api/chat"))
        release.set()

    eight = act_once(lambda: server.wait_for(lambda: server.held == 8, FAILSAFE_S),
                     look_then_answer, release.set)
    out = query_many(client, reqs, max_in_flight=8)
    eight.set()
    assert seen == [False, 8]  # 8 in flight at once, and no more
    assert [r.text for r in out] == [default_answer(p) for p, _ in reqs]


def test_errors_are_values():
    with FakeLLMServer() as srv:
        client = OllamaClient(srv.url, MODEL, **{**FAST, "max_retries": 0})
        srv.push(Fault("status", status=400, message="bad"))
        out = query_many(client, [("a", None)] + [("b", None)] * 3, max_in_flight=1)
    assert isinstance(out[0], LLMHTTPError) and out[0].status == 400
    assert all(isinstance(r, LLMResponse) for r in out[1:])


def test_non_llm_exceptions_are_wrapped():
    class Broken:
        model = "broken"

        def query(self, prompt, image_png, *, context=None):
            if prompt == "boom":
                raise RuntimeError("kaput")
            return LLMResponse(text=prompt, model="broken", latency_s=0.0)

    out = query_many(Broken(), [("ok", None), ("boom", None), {"prompt": "fine"}],
                     max_in_flight=3)
    assert out[0].text == "ok" and out[2].text == "fine"
    assert isinstance(out[1], LLMError) and "kaput" in str(out[1])
    assert isinstance(out[1].__cause__, RuntimeError)
    assert query_many(Broken(), [], 4) == []
    with pytest.raises(ValueError):
        query_many(Broken(), [("x", None)], 0)


def test_cancel_all_ends_waiting_queries_at_once(server):
    release = threading.Event()
    server.push(*[Fault("hold", release=release)] * 3)
    client = OllamaClient(server.url, MODEL, timeout_s=600, **QUICK)
    cancelled = act_once(lambda: server.wait_for(lambda: server.held == 3, FAILSAFE_S),
                         cancel_all, release.set)
    try:
        answers = query_many(client, [("a", PNG), ("b", PNG), ("c", PNG)], max_in_flight=3)
        cancelled.set()
        assert not release.is_set()  # it returned while the server still held all three
    finally:
        release.set()
    assert all(isinstance(a, LLMCancelled) for a in answers)
    assert "[WAYPOINT]" in client.query("after", PNG).text  # later queries run normally


def test_ctrl_c_in_query_many_returns_at_once(server, sigint_raises):
    """A real Ctrl-C, sent once the server holds both queries: query_many raises it while
    the server still holds them (so it waited for neither), and cancels them: both
    connections closed while held, every thread the call started ended. No clock."""
    release = threading.Event()
    server.push(*[Fault("hold", release=release)] * 2)
    client = OllamaClient(server.url, MODEL, timeout_s=600, **QUICK)
    before = set(threading.enumerate())
    interrupted = act_once(lambda: server.wait_for(lambda: server.held == 2, FAILSAFE_S),
                           ctrl_c, release.set)
    try:
        with pytest.raises(KeyboardInterrupt):
            query_many(client, [("a", PNG), ("b", PNG)], max_in_flight=2)
        interrupted.set()
        assert not release.is_set()  # raised while both queries were held
        assert server.wait_for(lambda: server.hung_up == 2, FAILSAFE_S)  # both cancelled
        started = [t for t in threading.enumerate() if t not in before]
        for t in started:  # pool workers, exchange threads, the server's handlers, act_once
            t.join(FAILSAFE_S)
        assert [t.name for t in started if t.is_alive()] == []
    finally:
        release.set()
    assert server.count("/api/chat") == 2
    assert "[WAYPOINT]" in client.query("after", PNG).text  # later queries run normally


def test_ctrl_c_leaves_no_queued_request_to_start(monkeypatch, sigint_raises):
    """Four requests, two in flight, Ctrl-C once all four are submitted: the two queued ones
    never start. The check stands between the cancellation and the rest of the clean-up:
    when query_many calls `cancel_all`, the held queries are released (as the cancellation
    ends real ones) and the pool's workers must then end without taking another request."""
    client = HeldClient()
    submitted = threading.Semaphore(0)

    class Pool(concurrency.ThreadPoolExecutor):
        def submit(self, *args, **kwargs):
            future = super().submit(*args, **kwargs)
            submitted.release()
            return future

    def all_submitted_two_started():
        return all(submitted.acquire(timeout=FAILSAFE_S) for _ in range(4)) and \
            client.wait_started(2)

    before = set(threading.enumerate())
    real_cancel_all = concurrency.cancel_all

    def cancel_all_then_free_the_workers():
        real_cancel_all()
        client.release.set()
        for t in set(threading.enumerate()) - before:
            if t.name.startswith("llm"):
                t.join(FAILSAFE_S)

    monkeypatch.setattr(concurrency, "ThreadPoolExecutor", Pool)
    monkeypatch.setattr(concurrency, "cancel_all", cancel_all_then_free_the_workers)
    interrupted = act_once(all_submitted_two_started, ctrl_c, client.release.set)
    with pytest.raises(KeyboardInterrupt):
        query_many(client, [(p, None) for p in "abcd"], max_in_flight=2)
    interrupted.set()
    assert sorted(client.started) == ["a", "b"]


def test_planner_through_query_many():
    g = np.zeros((40, 40), np.int8)
    ctx = QueryContext(global_map=g, origin=(0, 0), pose=(1.0, 1.0, 0.0), goal=(38.0, 38.0))
    out = query_many(PlannerClient(), [("p", None, ctx), ("no context", None)], 2)
    assert "[WAYPOINT]" in out[0].text
    assert isinstance(out[1], LLMUnsupported)


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    parser = argparse.ArgumentParser(prog="wayfinder")
    sub = parser.add_subparsers(dest="command", required=True)
    llm_cli.register(sub)
    args = parser.parse_args(argv)
    rc = args.run(args)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.mark.parametrize("backend", ["ollama", "openai"])
def test_cli_check(capsys, backend):
    with FakeLLMServer() as srv:
        rc, out, _ = run_cli(["llm", "check", "--backend", backend, "--url", srv.url,
                              "--model", MODEL, "--timeout", "5", "--json"], capsys)
        assert srv.problems == []
    info = json.loads(out)
    assert rc == 0 and info["ok"] and info["vision"] is True
    assert info["latency_s"] >= 0 and info["prompt_tokens"] > 256
    if backend == "ollama":
        assert "vision" in info["capabilities"]


def test_cli_check_failures(capsys):
    with FakeLLMServer() as srv:
        rc, out, err = run_cli(["llm", "check", "--backend", "ollama", "--url", srv.url,
                                "--model", "missing:1b"], capsys)
        assert rc == 1 and "not found" in err and "ollama pull missing:1b" in err
        rc, out, err = run_cli(["llm", "check", "--backend", "ollama", "--url", srv.url,
                                "--model", "gemma3:1b"], capsys)
        assert rc == 1 and "lacks vision" in err
        rc, out, err = run_cli(["llm", "check", "--backend", "openai", "--url", srv.url,
                                "--model", "gemma3:1b", "--json"], capsys)
        assert rc == 1 and "LLMUnsupported" in json.loads(out)["error"]
        rc, out, _ = run_cli(["llm", "check", "--backend", "ollama", "--url", srv.url,
                              "--model", MODEL], capsys)
        assert rc == 0 and "latency_s" in out


def test_llm_check_ends_within_its_timeout_on_a_trickling_server(server, capsys):
    server.push(Fault("trickle", interval_s=0.05))
    t0 = time.monotonic()
    rc = main(["llm", "check", "--backend", "ollama", "--url", server.url, "--model", MODEL,
               "--timeout", "1", "--json"])
    assert rc == 1 and time.monotonic() - t0 < 3.0
    assert "LLMTimeout" in capsys.readouterr().out
