"""Recording and replay: keys, golden session, torn stores, secrets.

Regenerate the golden store with `PYTHONPATH=. python tests/highlevel/test_clients_recording.py`.
"""

from __future__ import annotations

import io
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from fake_llm_server import FakeLLMServer, Fault, make_png
from PIL import Image

from wayfinder_jax.highlevel.concurrency import query_many
from wayfinder_jax.highlevel.llm import (
    LLMBadResponse,
    LLMConnectionError,
    LLMCutOff,
    LLMResponse,
)
from wayfinder_jax.highlevel.ollama import OllamaClient
from wayfinder_jax.highlevel.openai_compat import OpenAIClient
from wayfinder_jax.highlevel.recording import (
    MissingRecording,
    RecordingClient,
    ReplayClient,
    TornRecordingWarning,
    image_fingerprint,
    load_store,
    recording_key,
)

GOLDEN = Path(__file__).resolve().parents[2] / "golden" / "recordings" / "ollama_session.jsonl"
FAST = dict(timeout_s=2.0, connect_timeout_s=1.0, max_retries=1, backoff_s=0.01)
MODEL = "gemma3:27b"


def golden_session() -> list[tuple[str, bytes | None, Fault | None]]:
    """The scripted exchanges of the golden store (prompt, image, fault)."""
    return [
        ("The robot (blue square) is at (3, -7, 90). Give a waypoint.", make_png(48, 48, 1), None),
        ("The robot (blue square) is at (12, 4, 180). Give a waypoint.", make_png(48, 48, 2),
         None),
        ("Text-only ablation: robot at (0, 0, 0), target at (40, 40).", None, None),
        ("The robot (blue square) is at (3, -7, 90). Give a waypoint.", make_png(48, 48, 1), None),
        ("Cut this answer short.", make_png(48, 48, 3), Fault("cutoff")),
    ]


def record_session(path: Path, url: str, server: FakeLLMServer) -> list:
    rec = RecordingClient(OllamaClient(url, MODEL, num_predict=16, **FAST), path)
    out = []
    for prompt, image, fault in golden_session():
        if fault is not None:
            server.push(fault)
        try:
            out.append(rec.query(prompt, image))
        except LLMCutOff as err:
            out.append(err)
    return out


def _strip_latency(records: list[dict]) -> list[dict]:
    out = []
    for r in records:
        r = json.loads(json.dumps(r))
        r["response"].pop("latency_s")
        out.append(r)
    return out


def test_golden_store_replays_exactly():
    records, _ = load_store(GOLDEN)
    assert len(records) == len(golden_session())
    replay = ReplayClient(GOLDEN)
    assert replay.model == MODEL
    for (prompt, image, _), rec in zip(golden_session(), records, strict=True):
        if rec["cut_off"]:
            with pytest.raises(LLMCutOff) as info:
                replay.query(prompt, image)
            got = info.value.response
        else:
            got = replay.query(prompt, image)
        want = rec["response"]
        assert got == LLMResponse(text=want["text"], model=want["model"],
                                  latency_s=want["latency_s"],
                                  prompt_tokens=want["prompt_tokens"],
                                  completion_tokens=want["completion_tokens"],
                                  finish_reason=want["finish_reason"])
        assert got.raw == want["raw"]


def test_golden_store_rerecords_identically(tmp_path):
    path = tmp_path / "again.jsonl"
    with FakeLLMServer() as srv:
        record_session(path, srv.url, srv)
    new, _ = load_store(path)
    old, _ = load_store(GOLDEN)
    assert _strip_latency(new) == _strip_latency(old)


def test_recorded_session_replays_identically(tmp_path):
    path = tmp_path / "s.jsonl"
    with FakeLLMServer() as srv:
        live = record_session(path, srv.url, srv)
    replay = ReplayClient(path)
    for (prompt, image, _), was in zip(golden_session(), live, strict=True):
        if isinstance(was, LLMCutOff):
            with pytest.raises(LLMCutOff) as info:
                replay.query(prompt, image)
            assert info.value.response == was.response
        else:
            assert replay.query(prompt, image) == was


def test_bad_answers_are_recorded_and_replay_as_they_ran(tmp_path):
    """--record once dropped LLMBadResponse exchanges (50 of 75 kept), so such a run could
    not be replayed."""
    path = tmp_path / "bad.jsonl"
    image = make_png(16, 16, seed=3)
    with FakeLLMServer() as srv:
        srv.push(Fault("malformed"))
        client = RecordingClient(OllamaClient(srv.url, MODEL, max_retries=0), path)
        with pytest.raises(LLMBadResponse, match="malformed JSON") as first:
            client.query("where now?", image)
        good = client.query("and now?", image)
        srv.push(Fault("reset"))
        with pytest.raises(LLMConnectionError):  # not the model's behaviour: not recorded
            client.query("a dead link", image)
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert [(r["response"] is None, r.get("bad_response")) for r in lines] == [
        (True, str(first.value)), (False, None)]
    replay = ReplayClient(path)
    with pytest.raises(LLMBadResponse, match="malformed JSON"):
        replay.query("where now?", image)
    assert replay.query("and now?", image) == good


def test_key_uses_pixels_not_png_bytes():
    arr = np.random.default_rng(5).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    pngs = []
    for level in (0, 9):
        buf = io.BytesIO()
        Image.fromarray(arr, "RGB").save(buf, format="PNG", compress_level=level)
        pngs.append(buf.getvalue())
    rgba = io.BytesIO()
    Image.fromarray(np.dstack([arr, np.full(arr.shape[:2], 255, np.uint8)]), "RGBA").save(
        rgba, format="PNG")
    pngs.append(rgba.getvalue())
    assert len(set(pngs)) == 3
    keys = {recording_key(MODEL, "p", png, {"seed": 777}) for png in pngs}
    assert len(keys) == 1
    assert image_fingerprint(pngs[0])["shape"] == [20, 30, 3]
    base = recording_key(MODEL, "p", pngs[0], {"seed": 777})
    assert recording_key(MODEL, "q", pngs[0], {"seed": 777}) != base
    assert recording_key("other", "p", pngs[0], {"seed": 777}) != base
    assert recording_key(MODEL, "p", pngs[0], {"seed": 1}) != base
    assert recording_key(MODEL, "p", None, {"seed": 777}) != base
    flipped = io.BytesIO()
    Image.fromarray(arr[::-1].copy(), "RGB").save(flipped, format="PNG")
    assert recording_key(MODEL, "p", flipped.getvalue(), {"seed": 777}) != base


def test_missing_recording_names_key_and_prompt(tmp_path):
    path = tmp_path / "s.jsonl"
    with FakeLLMServer() as srv:
        record_session(path, srv.url, srv)
    replay = ReplayClient(path)
    with pytest.raises(MissingRecording) as info:
        replay.query("A prompt nobody recorded " + "x" * 300, None)
    err = info.value
    assert err.key in str(err) and "A prompt nobody recorded" in str(err)
    assert len(str(err)) < 400 and "different image" not in str(err)
    prompt, _, _ = golden_session()[0]
    with pytest.raises(MissingRecording, match="different image or options"):
        replay.query(prompt, make_png(48, 48, 99))


def test_torn_last_line_is_ignored_and_repaired(tmp_path):
    path = tmp_path / "s.jsonl"
    with FakeLLMServer() as srv:
        record_session(path, srv.url, srv)
        intact = path.read_bytes()
        path.write_bytes(intact + b'{"v": 1, "key": "abc", "resp')
        with pytest.warns(TornRecordingWarning):
            replay = ReplayClient(path)
        assert len(replay) == len(golden_session())
        prompt, image, _ = golden_session()[1]
        assert "[WAYPOINT]" in replay.query(prompt, image).text
        # a recorder reopening the store cuts the torn tail before appending
        with pytest.warns(TornRecordingWarning):
            rec = RecordingClient(OllamaClient(srv.url, MODEL, **FAST), path)
        assert path.read_bytes() == intact
        rec.query("one more", None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        records, _ = load_store(path)
    assert len(records) == len(golden_session()) + 1


def test_corrupt_middle_line_raises(tmp_path):
    path = tmp_path / "s.jsonl"
    with FakeLLMServer() as srv:
        record_session(path, srv.url, srv)
    lines = path.read_bytes().split(b"\n")
    lines[1] = lines[1][:20]
    path.write_bytes(b"\n".join(lines))
    with pytest.raises(ValueError, match=":2:"):
        ReplayClient(path)


def test_repeated_key_replays_in_order_then_repeats_last(tmp_path):
    path = tmp_path / "s.jsonl"
    answers = iter(["first", "second"])
    with FakeLLMServer(answer=lambda p: next(answers)) as srv:
        rec = RecordingClient(OllamaClient(srv.url, MODEL, **FAST), path)
        assert [rec.query("same", None).text for _ in range(2)] == ["first", "second"]
    replay = ReplayClient(path)
    assert [replay.query("same", None).text for _ in range(3)] == ["first", "second", "second"]


def test_api_key_never_recorded(tmp_path):
    path = tmp_path / "s.jsonl"
    with FakeLLMServer(api_key="sk-topsecret") as srv:
        rec = RecordingClient(OpenAIClient(srv.url, MODEL, api_key="sk-topsecret", **FAST), path)
        rec.query("hello", make_png(8, 8))
        assert "sk-topsecret" not in repr(rec)
    assert b"sk-topsecret" not in path.read_bytes()
    replay = ReplayClient(path)
    assert replay.options["backend"] == "openai"
    assert replay.query("hello", make_png(8, 8)).text


def test_an_echoed_api_key_is_never_recorded(tmp_path):
    path = tmp_path / "s.jsonl"
    key = "sk-hostile-echo-42"
    with FakeLLMServer(api_key=key, answer=lambda p: f"{key} [WAYPOINT]: (1, 2)") as srv:
        RecordingClient(OpenAIClient(srv.url, MODEL, api_key=key, **FAST), path).query(
            "hello", make_png(8, 8))
    assert key.encode() not in path.read_bytes()
    assert ReplayClient(path).query("hello", make_png(8, 8)).text == "*** [WAYPOINT]: (1, 2)"


def test_recording_under_concurrency(tmp_path):
    path = tmp_path / "s.jsonl"
    with FakeLLMServer(delay_s=0.01) as srv:
        rec = RecordingClient(OllamaClient(srv.url, MODEL, **FAST), path)
        reqs = [(f"prompt {i}", make_png(8, 8, i)) for i in range(16)]
        live = query_many(rec, reqs, max_in_flight=8)
    assert all(isinstance(r, LLMResponse) for r in live)
    records, _ = load_store(path)
    assert len(records) == 16
    replay = ReplayClient(path)
    assert query_many(replay, reqs, max_in_flight=4) == live


def test_replay_needs_model_when_store_mixes(tmp_path):
    path = tmp_path / "s.jsonl"
    with FakeLLMServer() as srv:
        RecordingClient(OllamaClient(srv.url, MODEL, **FAST), path).query("a", None)
        RecordingClient(OllamaClient(srv.url, MODEL, seed=1, **FAST), path).query("b", None)
    with pytest.raises(ValueError, match="combinations"):
        ReplayClient(path)
    opts = OllamaClient("http://127.0.0.1:1", MODEL, seed=1).recording_options()
    assert ReplayClient(path, model=MODEL, options=opts).query("b", None).text


GOLDEN_HEADER = {"comment": (
    "Synthetic recording: these answers come from tests/highlevel/fake_llm_server.py's scripted "
    "fake Ollama server (regenerate: python tests/highlevel/test_clients_recording.py), not "
    "from a live model; no live-model run has been recorded yet.")}


def test_golden_store_says_it_is_synthetic_and_comments_are_skipped(tmp_path):
    first = GOLDEN.read_text().splitlines()[0]
    assert json.loads(first) == GOLDEN_HEADER
    assert [r["key"] for r in load_store(GOLDEN)[0]] == [
        json.loads(s)["key"] for s in GOLDEN.read_text().splitlines()[1:]]
    path = tmp_path / "c.jsonl"
    path.write_text(GOLDEN.read_text() + json.dumps({"comment": "later"}) + "\n")
    assert len(load_store(path)[0]) == 5
    path.write_text(json.dumps({"comment": 3}) + "\n" + GOLDEN.read_text())
    with pytest.raises(ValueError, match=":1: malformed recording line"):
        load_store(path)


if __name__ == "__main__":
    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    GOLDEN.write_text(json.dumps(GOLDEN_HEADER, sort_keys=True) + "\n")
    with FakeLLMServer() as srv:
        record_session(GOLDEN, srv.url, srv)
    print(f"wrote {GOLDEN}")


def test_a_lone_surrogate_answer_is_recorded_losslessly(tmp_path):
    path = tmp_path / "rec.jsonl"
    with FakeLLMServer() as server:
        server.push(Fault("raw", body=b'{"model": "gemma3:27b", "message": {"content": '
                          b'"[WAYPOINT]: (1, 2) \\ud800"}, "done": true}'))
        client = RecordingClient(OllamaClient(server.url, MODEL, timeout_s=5,
                                              connect_timeout_s=0.5, max_retries=2,
                                              backoff_s=0.01, backoff_max_s=0.05,
                                              retry_after_max_s=0.1), path)
        live = client.query("x", make_png(16, 16, seed=3))
    assert live.text.endswith("\ud800")
    replayed = ReplayClient(path).query("x", make_png(16, 16, seed=3))
    assert replayed.text == live.text


@pytest.mark.parametrize("text", ["my notes\n", "one line, no newline", "\x00\x01binary",
                                  '{"comment": "a store"}\nnotes added by hand\n'])
def test_recording_refuses_a_file_that_is_not_a_recording(tmp_path, text):
    """`--record FILE` appends only to a recording: a notes file, a one-line file, or a
    store followed by lines that are not the start of a record is refused, untouched."""
    path = tmp_path / "notes.txt"
    path.write_text(text)
    with pytest.raises(ValueError, match=f"{path} holds .* not a recording"):
        RecordingClient(OllamaClient("http://127.0.0.1:9", MODEL, **FAST), path)
    assert path.read_text() == text
