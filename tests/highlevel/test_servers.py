"""`ServerPool`: several loopback servers of one model behind one client."""

from __future__ import annotations

import threading

import pytest
from fake_llm_server import FakeLLMServer, Fault, default_answer, make_png

from wayfinder_jax.highlevel.concurrency import query_many
from wayfinder_jax.highlevel.llm import LLMConnectionError, LLMTimeout
from wayfinder_jax.highlevel.ollama import OllamaClient
from wayfinder_jax.highlevel.servers import ServerPool

PNG = make_png()


class Clock:
    """A hand-moved monotonic clock for the back-off."""

    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def ollama(url, **kw):
    return OllamaClient(url, "gemma3:27b", max_retries=0, backoff_s=0.01,
                        connect_timeout_s=1.0, **{"timeout_s": 5.0, **kw})


@pytest.fixture
def servers():
    fakes = [FakeLLMServer(delay_s=0.05).start() for _ in range(3)]
    yield fakes
    for f in fakes:
        f.stop()


def chats(fake) -> int:
    return fake.count("/api/chat")


def test_queries_spread_over_the_servers_within_each_limit(servers):
    pool = ServerPool([ollama(s.url) for s in servers], max_in_flight_each=2)
    assert pool.capacity == 6
    prompts = [f"prompt {k}" for k in range(18)]
    answers = query_many(pool, [(p, PNG) for p in prompts], pool.capacity)
    assert [a.text for a in answers] == [default_answer(p) for p in prompts]
    assert sum(chats(s) for s in servers) == 18
    assert all(s.peak_in_flight <= 2 and chats(s) >= 3 for s in servers)
    assert {a.server for a in answers} == {s.url for s in servers}
    assert all(a.server_errors == () for a in answers)


def test_one_at_a_time_goes_round_the_servers(servers):
    """Least loaded, then fewest given so far, then the one listed first."""
    pool = ServerPool([ollama(s.url) for s in servers], max_in_flight_each=1)
    assert [pool.query(f"p{k}", PNG).server for k in range(4)] == [
        servers[0].url, servers[1].url, servers[2].url, servers[0].url]
    assert [chats(s) for s in servers] == [2, 1, 1]


def test_a_dead_server_is_backed_off_and_its_queries_move(servers):
    clock = Clock()
    pool = ServerPool([ollama(s.url) for s in servers], max_in_flight_each=1,
                      backoff_s=10.0, clock=clock)
    dead = servers[0].url
    servers[0].stop()
    first = pool.query("a", PNG)
    assert first.text == default_answer("a") and first.server == servers[1].url
    assert len(first.server_errors) == 1 and first.server_errors[0][0] == dead
    assert "LLMConnectionError" in first.server_errors[0][1]
    state = pool.server_states()[0]
    assert state["failures"] == 1 and state["backed_off_s"] == 10.0
    clock.now += 5.0  # still backed off: not tried
    assert pool.query("b", PNG).server_errors == ()
    clock.now += 6.0  # back off over: tried again, fails again, backed off twice as long
    assert pool.query("c", PNG).server_errors[0][0] == dead
    assert pool.server_states()[0] == {"url": dead, "in_flight": 0, "failures": 2,
                                       "backed_off_s": 20.0}


def test_a_server_answering_garbage_or_another_model_is_failed_over_and_backed_off():
    clock = Clock()
    garbage, other, good = FakeLLMServer(), FakeLLMServer(serves="gemma3:4b"), FakeLLMServer()
    garbage.push(*[Fault("raw", body=b"{}")] * 10)
    fakes = [garbage.start(), other.start(), good.start()]
    try:
        pool = ServerPool([ollama(s.url) for s in fakes], max_in_flight_each=1,
                          backoff_s=10.0, clock=clock)
        first = pool.query("a", PNG)
        assert (first.server, first.model, first.text) == (good.url, "gemma3:27b",
                                                           default_answer("a"))
        assert [(url, e.split(":")[0]) for url, e in first.server_errors] == [
            (garbage.url, "LLMBadResponse"), (other.url, "LLMWrongModel")]
        assert [s["failures"] for s in pool.server_states()] == [1, 1, 0]
        assert pool.query("b", PNG).server_errors == ()  # both backed off: not asked
        assert [chats(s) for s in fakes] == [1, 1, 2]
    finally:
        for f in fakes:
            f.stop()


def test_a_stalled_server_times_out_and_the_next_answers(servers):
    release = threading.Event()
    servers[0].push(Fault("hold", release=release))
    pool = ServerPool([ollama(s.url, timeout_s=0.5) for s in servers], max_in_flight_each=1)
    try:
        resp = pool.query("stall", PNG)
    finally:
        release.set()
    assert resp.server == servers[1].url and resp.text == default_answer("stall")
    assert "LLMTimeout" in resp.server_errors[0][1]
    assert resp.latency_s >= 0.5  # the answer's wall time covers the wait on the stalled one


def test_every_server_failing_raises_the_last_error_naming_them_all(servers):
    urls = [s.url for s in servers]
    for s in servers:
        s.stop()
    pool = ServerPool([ollama(u) for u in urls], max_in_flight_each=1)
    with pytest.raises(LLMConnectionError) as info:
        pool.query("x", PNG)
    assert [url for url, _ in info.value.server_errors] == urls
    assert urls[2] in str(info.value)


def test_a_timeout_after_every_server_is_a_timeout():
    with FakeLLMServer() as one:
        release = threading.Event()
        one.push(Fault("hold", release=release))
        pool = ServerPool([ollama(one.url, timeout_s=0.3)], max_in_flight_each=1)
        try:
            with pytest.raises(LLMTimeout):
                pool.query("x", PNG)
        finally:
            release.set()


def test_a_pool_is_one_model_with_one_set_of_options():
    with pytest.raises(ValueError, match="one model with one set of options"):
        ServerPool([ollama("http://127.0.0.1:1"),
                    OllamaClient("http://127.0.0.1:2", "gemma3:4b")], 1)
    with pytest.raises(ValueError, match="listed twice"):
        ServerPool([ollama("http://127.0.0.1:1"), ollama("http://127.0.0.1:1")], 1)
    with pytest.raises(ValueError, match="at least one server"):
        ServerPool([], 1)


def test_one_server_with_other_credentials_or_spelling_is_listed_twice():
    from wayfinder_jax.highlevel.openai_compat import OpenAIClient

    for a, b in [("http://sk-A@127.0.0.1:1", "http://sk-B@127.0.0.1:1"),
                 ("http://u:p@127.0.0.1:1", "http://127.0.0.1:1/"),
                 ("http://LOCALHOST", "http://localhost:80")]:
        with pytest.raises(ValueError, match="listed twice") as info:
            ServerPool([ollama(a), ollama(b)], 1)
        assert "sk-" not in str(info.value)
    with pytest.raises(ValueError, match="listed twice"):
        ServerPool([OpenAIClient("http://127.0.0.1:1", "m"),
                    OpenAIClient("http://127.0.0.1:1/v1", "m")], 1)
    assert ServerPool([ollama("http://127.0.0.1:1"), ollama("http://127.0.0.1:1/b")], 1)
