"""query_many ordering, bounded concurrency, errors as values; the `llm check` command."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fake_llm_server import FakeLLMServer, Fault, default_answer, make_png  # noqa: E402

from wayfinder_jax.cli import llm as llm_cli  # noqa: E402
from wayfinder_jax.highlevel.concurrency import query_many  # noqa: E402
from wayfinder_jax.highlevel.llm import (  # noqa: E402
    LLMError,
    LLMHTTPError,
    LLMResponse,
    LLMUnsupported,
    QueryContext,
)
from wayfinder_jax.highlevel.ollama import OllamaClient  # noqa: E402
from wayfinder_jax.highlevel.planner import PlannerClient  # noqa: E402

FAST = dict(timeout_s=2.0, connect_timeout_s=1.0, max_retries=1, backoff_s=0.01)
MODEL = "gemma3:27b"


def test_order_concurrency_and_speed():
    with FakeLLMServer(delay_s=0.1) as srv:
        client = OllamaClient(srv.url, MODEL, **FAST)
        reqs = [(f"prompt {i}", make_png(8, 8, i)) for i in range(16)]
        t0 = time.perf_counter()
        out = query_many(client, reqs, max_in_flight=8)
        elapsed = time.perf_counter() - t0
        assert 2 <= srv.peak_in_flight <= 8
    assert 0.2 <= elapsed < 1.0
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


def test_planner_through_query_many():
    g = np.zeros((40, 40), np.int8)
    ctx = QueryContext(grid=g, origin=(0, 0), pose=(1.0, 1.0, 0.0), goal=(38.0, 38.0))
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
