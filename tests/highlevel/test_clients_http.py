"""Live clients against a real HTTP server on loopback: wire format and every fault."""

from __future__ import annotations

import base64
import json
import time

import pytest
from fake_llm_server import FakeLLMServer, Fault, make_png

from wayfinder_jax.highlevel.http_common import RetryPolicy, parse_retry_after
from wayfinder_jax.highlevel.llm import (
    LLMBadResponse,
    LLMClient,
    LLMConnectionError,
    LLMCutOff,
    LLMError,
    LLMHTTPError,
    LLMTimeout,
    LLMUnsupported,
    LLMWrongModel,
)
from wayfinder_jax.highlevel.ollama import OllamaClient
from wayfinder_jax.highlevel.openai_compat import OpenAIClient

FAST = dict(timeout_s=0.3, connect_timeout_s=0.5, max_retries=2, backoff_s=0.01,
            backoff_max_s=0.05, retry_after_max_s=0.3)
QUICK = dict(connect_timeout_s=0.5, max_retries=2, backoff_s=0.01, backoff_max_s=0.05,
             retry_after_max_s=0.1)  # FAST's retries, with the deadline given per test
PNG = make_png(32, 32, seed=1)
MODEL = "gemma3:27b"


@pytest.fixture
def server():
    with FakeLLMServer() as srv:
        yield srv


def make(backend: str, url: str, model: str = MODEL, **kw):
    cls = OllamaClient if backend == "ollama" else OpenAIClient
    return cls(url, model, **{**FAST, **kw})


CHAT_PATH = {"ollama": "/api/chat", "openai": "/v1/chat/completions"}
BACKENDS = ["ollama", "openai"]


def test_ollama_wire_format(server):
    client = OllamaClient(server.url, MODEL, **FAST)
    assert isinstance(client, LLMClient)
    resp = client.query("Where to?", PNG)
    assert server.problems == []
    body = server.requests[-1]["body"]
    assert body["stream"] is False
    assert body["options"] == {"temperature": 0, "seed": 777, "num_ctx": 8192,
                               "num_predict": 512}
    msg = body["messages"][0]
    assert msg["role"] == "user" and msg["content"] == "Where to?"
    assert base64.b64decode(msg["images"][0], validate=True) == PNG
    assert "[WAYPOINT]" in resp.text and resp.model == MODEL
    assert resp.finish_reason == "stop"
    assert resp.prompt_tokens == 2 + 256 and resp.completion_tokens > 0
    assert resp.raw["total_duration"] == 1_000_000
    assert resp.latency_s > 0


def test_ollama_text_only_and_options_override(server):
    client = OllamaClient(server.url, MODEL, seed=5, num_ctx=None, num_predict=64, **FAST)
    client.query("plain", None)
    body = server.requests[-1]["body"]
    assert "images" not in body["messages"][0]
    assert body["options"] == {"temperature": 0, "seed": 5, "num_predict": 64}
    assert server.problems == []


def test_openai_wire_format_and_key_from_env(monkeypatch):
    monkeypatch.setenv("WF_TEST_KEY", "sk-secret-123")
    with FakeLLMServer(api_key="sk-secret-123") as srv:
        client = OpenAIClient(srv.url + "/v1/", MODEL, api_key_env="WF_TEST_KEY", **FAST)
        resp = client.query("Where to?", PNG)
        assert srv.problems == []
        req = srv.requests[-1]
        assert req["headers"]["Authorization"] == "Bearer sk-secret-123"
        body = req["body"]
        assert body["temperature"] == 0 and body["seed"] == 777 and body["max_tokens"] == 512
        text, image = body["messages"][0]["content"]
        assert text == {"type": "text", "text": "Where to?"}
        url = image["image_url"]["url"]
        assert url.startswith("data:image/png;base64,")
        assert base64.b64decode(url.split(",", 1)[1]) == PNG
        assert resp.prompt_tokens == 2 + 256 and resp.finish_reason == "stop"
        assert "sk-secret" not in repr(client) and "api_key=set" in repr(client)
        assert "sk-secret" not in repr(client.__dict__.get("_http"))
        # without the key the server refuses, and the error does not echo any key
        monkeypatch.delenv("WF_TEST_KEY")
        bare = OpenAIClient(srv.url, MODEL, api_key_env="WF_TEST_KEY", **FAST)
        with pytest.raises(LLMHTTPError) as info:
            bare.query("x", None)
        assert info.value.status == 401


@pytest.mark.parametrize("key", ["sk-abc\r\n", "sk-a\nX-Evil: 1", "sk-\x7f"])
def test_an_api_key_with_control_characters_is_refused_unechoed(monkeypatch, key):
    monkeypatch.setenv("WF_TEST_KEY", key)
    with pytest.raises(ValueError, match=r"from \$WF_TEST_KEY holds control characters") as info:
        OpenAIClient("http://127.0.0.1:9", MODEL, api_key_env="WF_TEST_KEY")
    assert "sk-" not in str(info.value)
    with pytest.raises(ValueError, match="from api_key= holds control") as info:
        OpenAIClient("http://127.0.0.1:9", MODEL, api_key=key)
    assert "sk-" not in str(info.value)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("kind", ["redirect", "badgzip"])
def test_an_unreadable_reply_is_a_bad_response(server, backend, kind):
    """requests' TooManyRedirects / ContentDecodingError once escaped the client: a bad
    answer must stay an LLMError the loop records and goes on after."""
    server.push(*[Fault(kind)] * (40 if kind == "redirect" else 1))
    with pytest.raises(LLMBadResponse, match="could not be read"):
        make(backend, server.url).query("x", PNG)


@pytest.mark.parametrize("backend", BACKENDS)
def test_an_unsendable_request_is_a_connection_error(backend):
    client = make(backend, "http://[::1")  # not a URL requests can send to
    with pytest.raises(LLMError):
        client.query("x", None)


def test_a_non_string_text_part_is_a_bad_response(server):
    body = json.dumps({"choices": [{"message": {"content": [{"type": "text", "text": 5}]},
                                    "finish_reason": "stop"}]}).encode()
    server.push(Fault("raw", body=body))
    with pytest.raises(LLMBadResponse, match="text of type int"):
        make("openai", server.url).query("x", None)


@pytest.mark.parametrize("timeout", [1e10, float("nan"), 0.0, -1.0])
def test_absurd_timeouts_are_refused_at_construction(timeout):
    with pytest.raises(ValueError, match=r"timeout_s must be in \(0, 86400\]"):
        OllamaClient("http://127.0.0.1:9", MODEL, timeout_s=timeout)


@pytest.mark.slow
def test_an_abandoned_exchange_ends_its_thread_and_socket(server):
    """After 10 timed-out queries to a trickling server, 10 threads and sockets were still
    alive 25 s later (issue 25); now each is shut down at its deadline."""
    import threading

    server.push(*[Fault("trickle", interval_s=0.05)] * 10)
    client = make("ollama", server.url, timeout_s=0.3, max_retries=0)
    for _ in range(10):
        with pytest.raises(LLMTimeout):
            client.query("x", None)
    deadline = time.monotonic() + 1.0
    alive = lambda: [t for t in threading.enumerate() if t.name == "wayfinder-http"]
    while alive() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert alive() == []


def test_openai_token_param_for_vllm(server):
    client = OpenAIClient(server.url, MODEL, token_param="max_completion_tokens",
                          max_tokens=99, **FAST)
    client.query("x", PNG)
    body = server.requests[-1]["body"]
    assert body["max_completion_tokens"] == 99 and "max_tokens" not in body


@pytest.mark.parametrize("backend", BACKENDS)
def test_slow_reply_times_out_without_retry(server, backend):
    server.push(Fault("slow", delay_s=1.0))
    client = make(backend, server.url)
    t0 = time.perf_counter()
    with pytest.raises(LLMTimeout):
        client.query("x", PNG)
    assert time.perf_counter() - t0 < 0.9
    assert server.count(CHAT_PATH[backend]) == 1


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("status", [503, 429, 502, 504])
def test_retry_after_then_success(server, backend, status):
    server.push(Fault("status", status=status, retry_after="0.15"))
    # a deadline that two loaded cores cannot miss: 0.3 s (FAST) left 0.15 s for two exchanges
    client = make(backend, server.url, timeout_s=5.0)
    t0 = time.perf_counter()
    resp = client.query("x", PNG)
    elapsed = time.perf_counter() - t0
    assert "[WAYPOINT]" in resp.text
    assert server.count(CHAT_PATH[backend]) == 2
    assert 0.14 <= elapsed < 5.0
    assert resp.latency_s >= 0.14


@pytest.mark.parametrize("backend", BACKENDS)
def test_retries_are_bounded(server, backend):
    server.push(*[Fault("status", status=503)] * 5)
    client = make(backend, server.url)
    with pytest.raises(LLMHTTPError) as info:
        client.query("x", PNG)
    assert info.value.status == 503
    assert server.count(CHAT_PATH[backend]) == FAST["max_retries"] + 1


def test_retry_after_is_capped(server):
    server.push(Fault("status", status=503, retry_after="3600"))
    client = OllamaClient(server.url, MODEL, **{**FAST, "timeout_s": 2.0})
    t0 = time.perf_counter()
    client.query("x", PNG)
    assert time.perf_counter() - t0 < 1.0


def test_a_wait_past_the_deadline_is_not_taken(server):
    server.push(Fault("status", status=503, retry_after="5"))
    client = OllamaClient(server.url, MODEL, **{**FAST, "timeout_s": 1.0,
                                                "retry_after_max_s": 5.0})
    t0 = time.perf_counter()
    with pytest.raises(LLMHTTPError) as info:
        client.query("x", PNG)
    assert info.value.status == 503 and time.perf_counter() - t0 < 0.5
    assert server.count("/api/chat") == 1


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("status", [500, 400, 401, 403])
def test_no_retry_on_client_errors_and_plain_500(server, backend, status):
    server.push(Fault("status", status=status, message="something broke"))
    client = make(backend, server.url)
    with pytest.raises(LLMHTTPError) as info:
        client.query("x", PNG)
    assert info.value.status == status
    assert "something broke" in str(info.value) and "something broke" in info.value.body
    assert server.count(CHAT_PATH[backend]) == 1


def test_transient_500_is_retried(server):
    server.push(Fault("status", status=500, message="llama runner process has "
                      "unexpectedly stopped"))
    assert OllamaClient(server.url, MODEL, **FAST).query("x", PNG).text
    assert server.count("/api/chat") == 2


@pytest.mark.parametrize("backend", BACKENDS)
def test_model_not_found(server, backend):
    client = make(backend, server.url, model="nope:1b")
    with pytest.raises(LLMHTTPError) as info:
        client.query("x", PNG)
    assert info.value.status == 404 and "nope:1b" in str(info.value)
    assert server.count(CHAT_PATH[backend]) == 1


@pytest.mark.parametrize("backend", BACKENDS)
def test_reset_connection_is_retried(server, backend):
    server.push(Fault("reset"))
    resp = make(backend, server.url).query("x", PNG)
    assert "[WAYPOINT]" in resp.text
    assert server.count(CHAT_PATH[backend]) == 2


@pytest.mark.parametrize("backend", BACKENDS)
def test_persistent_reset_gives_connection_error(server, backend):
    server.push(*[Fault("reset")] * 5)
    t0 = time.perf_counter()
    with pytest.raises(LLMConnectionError):
        make(backend, server.url).query("x", PNG)
    assert time.perf_counter() - t0 < 2.0
    assert server.count(CHAT_PATH[backend]) == FAST["max_retries"] + 1


def test_connection_refused_is_bounded():
    with FakeLLMServer() as srv:
        url = srv.url
    t0 = time.perf_counter()
    with pytest.raises(LLMConnectionError):
        OllamaClient(url, MODEL, **FAST).query("x", PNG)
    assert time.perf_counter() - t0 < 2.0


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("kind", ["malformed", "empty"])
def test_bad_success_bodies(server, backend, kind):
    server.push(Fault(kind))
    with pytest.raises(LLMBadResponse):
        make(backend, server.url).query("x", PNG)
    assert server.count(CHAT_PATH[backend]) == 1


@pytest.mark.parametrize("backend", BACKENDS)
def test_cut_off_answer_carries_partial_response(server, backend):
    server.push(Fault("cutoff"))
    with pytest.raises(LLMCutOff) as info:
        make(backend, server.url, **({"num_predict": 16} if backend == "ollama"
                                      else {"max_tokens": 16})).query("x", PNG)
    partial = info.value.response
    assert partial.finish_reason == "length" and partial.completion_tokens == 16
    assert partial.text and "[WAYPOINT]" not in partial.text
    assert isinstance(info.value, LLMError)


@pytest.mark.parametrize("backend", BACKENDS)
def test_model_without_vision_is_unsupported(server, backend):
    with pytest.raises(LLMUnsupported):
        make(backend, server.url, model="gemma3:1b").query("x", PNG)
    assert server.count(CHAT_PATH[backend]) == 1
    # text-only still works on that model
    assert make(backend, server.url, model="gemma3:1b").query("x", None).text


def test_unsupported_image_as_http_500_not_retried(server):
    server.push(Fault("unsupported", status=500))
    with pytest.raises(LLMUnsupported) as info:
        OpenAIClient(server.url, MODEL, **FAST).query("x", PNG)
    assert info.value.status == 500
    assert server.count("/v1/chat/completions") == 1


def test_ollama_check(server):
    info = OllamaClient(server.url, MODEL, **FAST).check()
    assert info["vision"] is True and "vision" in info["capabilities"]
    assert info["family"] == "gemma3" and info["context_length"] == 131072
    assert server.requests[-1]["path"] == "/api/show"
    assert server.requests[-1]["body"] == {"model": MODEL}
    with pytest.raises(LLMUnsupported, match="lacks vision"):
        OllamaClient(server.url, "gemma3:1b", **FAST).check()
    with pytest.raises(LLMHTTPError, match="ollama pull nope") as err:
        OllamaClient(server.url, "nope", **FAST).check()
    assert err.value.status == 404


def test_openai_check(server):
    info = OpenAIClient(server.url, MODEL, **FAST).check()
    assert info["model"] == MODEL and info["vision"] is None
    with pytest.raises(LLMHTTPError, match="not served") as err:
        OpenAIClient(server.url, "nope", **FAST).check()
    assert err.value.status == 404


def test_retry_after_parsing():
    assert parse_retry_after("2") == 2.0
    assert parse_retry_after("0.5") == 0.5
    assert parse_retry_after(None) is None and parse_retry_after("soon") is None
    assert parse_retry_after("Thu, 01 Jan 2026 00:00:10 GMT", now=1767225600.0) == 10.0
    p = RetryPolicy(backoff_s=0.5, backoff_max_s=4.0, retry_after_max_s=10.0)
    assert [p.delay(a) for a in range(5)] == [0.5, 1.0, 2.0, 4.0, 4.0]
    assert p.delay(0, 7.0) == 7.0 and p.delay(0, 99.0) == 10.0 and p.delay(3, 0.1) == 4.0


def test_each_query_has_its_own_connection(server):
    """An exchange abandoned at its deadline can never leave a half-read reply on a
    connection the next query would reuse."""
    client = OllamaClient(server.url, MODEL, **FAST)
    for _ in range(3):
        client.query("x", PNG)
    assert len({r["peer"] for r in server.requests}) == 3
    assert json.dumps(server.problems) == "[]"


# ---------------------------------------------------------------- a trickle, huge and odd answers

@pytest.mark.parametrize("cls", [OllamaClient, OpenAIClient])
def test_a_trickling_server_is_cut_at_the_deadline_and_not_retried(server, cls):
    server.push(Fault("trickle", interval_s=0.05))  # ~200 bytes: 10 s in all
    client = cls(server.url, MODEL, timeout_s=0.8, **QUICK)
    t0 = time.monotonic()
    with pytest.raises(LLMTimeout, match="within 0.8 s"):
        client.query("x", PNG)
    assert 0.75 <= time.monotonic() - t0 < 1.5
    assert server.count("/api/chat") + server.count("/v1/chat/completions") == 1


def test_an_oversized_answer_is_cut_and_reported(server):
    server.push(Fault("huge", size=50_000))
    client = OllamaClient(server.url, MODEL, timeout_s=5, max_response_bytes=10_000, **QUICK)
    with pytest.raises(LLMBadResponse, match=r"over max_response_bytes \(10,000 bytes\)"):
        client.query("x", PNG)
    assert "[WAYPOINT]" in client.query("x", PNG).text  # the default cap is 1 MiB


@pytest.mark.parametrize("counts", [b"NaN", b"1e999", b"-3", b'"12"', b"true"])
def test_odd_token_counts_become_none(server, counts):
    server.push(Fault("raw", body=b'{"model": "gemma3:27b", "message": {"content": "[WAYPOINT]: '
                      b'(1, 2)"},'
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


def test_a_url_token_is_never_shown_nor_echoed_back(server):
    from wayfinder_jax.highlevel.http_common import redact_url

    assert redact_url("http://sk-TOKEN@h:1/v1") == "http://***@h:1/v1"
    assert redact_url("http://me:pw@h:1") == "http://me:***@h:1"
    server.answer = lambda prompt: "I saw sk-TOKEN-7 in the URL [WAYPOINT]: (1, 2)"
    url = server.url.replace("http://", "http://sk-TOKEN-7@")
    client = OllamaClient(url, MODEL, **FAST)
    resp = client.query("x", PNG)
    assert resp.server == server.url.replace("http://", "http://***@")
    assert resp.text == "I saw *** in the URL [WAYPOINT]: (1, 2)"
    assert "sk-TOKEN" not in repr(client) + repr(resp) + json.dumps(resp.raw)
    server.push(Fault("status", status=400, message="who is sk-TOKEN-7?"))
    with pytest.raises(LLMHTTPError) as info:
        client.query("x", PNG)
    assert "sk-TOKEN" not in str(info.value) and "***@" in str(info.value)


def test_an_api_key_a_hostile_server_echoes_is_scrubbed_everywhere(monkeypatch):
    key = "sk-hostile-echo-42"
    monkeypatch.setenv("WF_TEST_KEY", key)
    escaped = "".join(f"\\u{ord(c):04x}" for c in key)  # a JSON escape hides it from bytes
    with FakeLLMServer(api_key=key, answer=lambda p: f"key {key} [WAYPOINT]: (1, 2)") as srv:
        client = OpenAIClient(srv.url, MODEL, api_key_env="WF_TEST_KEY", **FAST)
        resp = client.query("x", PNG)
        assert resp.text == "key *** [WAYPOINT]: (1, 2)" and key not in json.dumps(resp.raw)
        srv.push(Fault("raw", body=json.dumps({"model": MODEL, "choices": [{"message": {
            "content": "KEY [WAYPOINT]: (3, 4)"}}]}).replace("KEY", escaped).encode()))
        assert client.query("x", PNG).text == "*** [WAYPOINT]: (3, 4)"
        srv.push(Fault("status", status=400, message=f"bad key {key}"))
        with pytest.raises(LLMHTTPError) as info:
            client.query("x", PNG)
        assert key not in str(info.value) and key not in info.value.body
        srv.push(Fault("raw", body=f"<html>{key}</html>".encode(), content_type="text/html"))
        with pytest.raises(LLMBadResponse) as bad:
            client.query("x", PNG)
        assert key not in str(bad.value)


@pytest.mark.parametrize("backend", BACKENDS)
def test_an_answer_naming_another_model_is_refused(backend):
    with FakeLLMServer(serves="gemma3:4b") as srv:
        with pytest.raises(LLMWrongModel, match=f"{srv.url} answered with model 'gemma3:4b', "
                                                f"not 'gemma3:27b'"):
            make(backend, srv.url).query("x", PNG)
    with FakeLLMServer(models={"gemma3": ["vision"]}, serves="gemma3:latest") as srv:
        assert make(backend, srv.url, "gemma3").query("x", PNG).model == "gemma3"
