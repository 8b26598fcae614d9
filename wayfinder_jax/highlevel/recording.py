"""Record live exchanges to a JSONL store and replay them deterministically.

Key: sha256 over the model, the prompt, the options that shape the answer (temperature,
seed, token limits, backend) and the image's decoded RGB pixels plus their shape (alpha
composited onto white, as Gemma 3's preprocessing does), so the key does not move with
the zlib build that wrote the PNG. One JSON object per line, flushed and fsynced; a torn
last line (a crash mid-write) is ignored on load with a `TornRecordingWarning` and cut off
before the next append. A recorder appends only to a recording: a file whose lines are not
records (with at most the start of one last), e.g. a notes file, is refused, untouched.
"""

from __future__ import annotations

import collections
import hashlib
import io
import json
import os
import threading
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from wayfinder_jax.highlevel.llm import (
    LLMBadResponse,
    LLMClient,
    LLMCutOff,
    LLMError,
    LLMResponse,
    QueryContext,
)

STORE_VERSION = 1
KEY_DOMAIN = b"wayfinder-llm-recording-v1\0"


class MissingRecording(LLMError):
    """The replay store has no answer for this query."""

    def __init__(self, key: str, prompt: str, file: str | os.PathLike | None = None,
                 hint: str = ""):
        self.key, self.prompt = key, prompt
        excerpt = prompt if len(prompt) <= 120 else prompt[:117] + "..."
        where = f" in {file}" if file is not None else ""
        super().__init__(f"no recording{where} for key {key} (prompt: {excerpt!r}){hint}")


class TornRecordingWarning(UserWarning):
    """The last line of a recording store was incomplete and is ignored."""


def image_pixels(image_png: bytes) -> np.ndarray:
    """Decoded RGB pixels `(H, W, 3)` uint8; transparency composited onto white."""
    from PIL import Image

    with Image.open(io.BytesIO(image_png)) as im:
        im.load()
        if im.mode in ("RGBA", "LA", "PA") or "transparency" in im.info:
            rgba = im.convert("RGBA")
            white = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
            im = Image.alpha_composite(white, rgba)
        return np.asarray(im.convert("RGB"), dtype=np.uint8)


def image_fingerprint(image_png: bytes | None) -> dict | None:
    """`{"sha256", "shape"}` of the decoded pixels, or None without an image."""
    if image_png is None:
        return None
    px = np.ascontiguousarray(image_pixels(image_png))
    h = hashlib.sha256()
    h.update(repr(tuple(px.shape)).encode())
    h.update(px.tobytes())
    return {"sha256": h.hexdigest(), "shape": list(px.shape)}


def recording_key(model: str, prompt: str, image: dict | bytes | None,
                  options: dict | None) -> str:
    """sha256 hex over model, prompt, options and the image fingerprint."""
    fp = image_fingerprint(image) if isinstance(image, bytes | bytearray) else image
    head = json.dumps({"model": model, "prompt": prompt, "options": options or {}},
                      sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    h = hashlib.sha256(KEY_DOMAIN)
    h.update(head.encode())
    h.update(b"\0")
    h.update(b"no-image" if fp is None else (fp["sha256"] + repr(tuple(fp["shape"]))).encode())
    return h.hexdigest()


def client_options(client: Any) -> dict:
    fn = getattr(client, "recording_options", None)
    return dict(fn()) if callable(fn) else {}


def load_store(file: str | os.PathLike) -> tuple[list[dict], int]:
    """Records of a store and the byte length of its intact part. A torn last line is
    dropped with a warning; a malformed line elsewhere raises ValueError. A comment line,
    `{"comment": "..."}` (e.g. a header saying how the store was made), is skipped."""
    file = Path(file)
    if not file.exists():
        return [], 0
    data = file.read_bytes()
    records: list[dict] = []
    pos = 0
    lineno = 0
    while pos < len(data):
        lineno += 1
        end = data.find(b"\n", pos)
        last = end < 0
        chunk = data[pos:] if last else data[pos:end]
        try:
            rec = json.loads(chunk) if chunk.strip() else None
        except ValueError:
            rec = _TORN
        if rec is _TORN or (rec is not None and not _valid(rec)):
            if last or not data[end + 1:].strip():
                warnings.warn(f"{file}: ignoring torn last line {lineno} ({len(chunk)} bytes)",
                              TornRecordingWarning, stacklevel=2)
                return records, pos
            raise ValueError(f"{file}:{lineno}: malformed recording line")
        if rec is not None and not is_comment(rec):
            records.append(rec)
        pos = len(data) if last else end + 1
    return records, len(data)


_TORN = object()


def _appendable_length(file: Path) -> int:
    """The byte length of the intact part of the store `file` (`load_store`, whose warning
    about a torn last line it passes on); ValueError when what follows it is not the start
    of one record line (`{"...`, as a crash mid-write leaves), i.e. not a recording."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _, good = load_store(file)
    tail = file.read_bytes()[good:] if file.exists() else b""
    if tail.strip() and not (tail.startswith(b'{"') and b"\n" not in tail.rstrip()):
        raise ValueError(f"{file} holds lines that are not a recording (from byte {good}: "
                         f"{tail[:40]!r}); record into a new file or an existing recording "
                         f"(this one is left as it is)")
    for w in caught:
        warnings.warn(w.message, w.category, stacklevel=3)
    return good


def is_comment(rec: Any) -> bool:
    """A store line that only carries a text: `{"comment": str}`."""
    return isinstance(rec, dict) and set(rec) == {"comment"} and isinstance(rec["comment"], str)


def _valid(rec: Any) -> bool:
    if is_comment(rec):
        return True
    if not (isinstance(rec, dict) and isinstance(rec.get("key"), str) and "response" in rec):
        return False
    bad = rec.get("bad_response")
    return (isinstance(bad, str) and rec["response"] is None) or (
        bad is None and isinstance(rec["response"], dict))


def _response_to_json(r: LLMResponse) -> dict:
    return {"text": r.text, "model": r.model, "latency_s": r.latency_s,
            "prompt_tokens": r.prompt_tokens, "completion_tokens": r.completion_tokens,
            "finish_reason": r.finish_reason, "raw": r.raw}


def _response_from_json(d: dict) -> LLMResponse:
    return LLMResponse(text=d["text"], model=d["model"], latency_s=float(d["latency_s"]),
                       prompt_tokens=d.get("prompt_tokens"),
                       completion_tokens=d.get("completion_tokens"),
                       finish_reason=d.get("finish_reason"), raw=d.get("raw"))


class RecordingClient:
    """Wraps a live client and appends each answered exchange to `file`: answers, cut-off
    answers (flagged `cut_off`) and unreadable ones (`LLMBadResponse`: `response` null, the
    error in `bad_response`), so a run with bad answers replays as it ran. Other errors
    (connection, timeout, HTTP) are not the model's behaviour and pass through unrecorded."""

    def __init__(self, inner: LLMClient, file: str | os.PathLike):
        self.inner = inner
        self.model = inner.model
        self.capacity = getattr(inner, "capacity", None)  # a `ServerPool`'s
        self.file = Path(file)
        self._lock = threading.Lock()
        self.file.parent.mkdir(parents=True, exist_ok=True)
        good = _appendable_length(self.file)
        if self.file.exists() and self.file.stat().st_size != good:
            with open(self.file, "r+b") as f:  # cut the torn tail so appends stay parseable
                f.truncate(good)
                f.flush()
                os.fsync(f.fileno())
        if good and not self.file.read_bytes().endswith(b"\n"):
            with open(self.file, "ab") as f:
                f.write(b"\n")

    def __repr__(self) -> str:
        return f"RecordingClient({self.inner!r}, {str(self.file)!r})"

    def recording_options(self) -> dict:
        return client_options(self.inner)

    def query(self, prompt: str, image_png: bytes | None, *,
              context: QueryContext | None = None) -> LLMResponse:
        options = client_options(self.inner)
        image = image_fingerprint(image_png)
        key = recording_key(self.model, prompt, image, options)
        try:
            resp = self.inner.query(prompt, image_png, context=context)
        except LLMCutOff as err:
            self._append(key, prompt, image, options, err.response, cut_off=True)
            raise
        except LLMBadResponse as err:
            self._append(key, prompt, image, options, None, cut_off=False, bad=str(err))
            raise
        self._append(key, prompt, image, options, resp, cut_off=False)
        return resp

    def _append(self, key, prompt, image, options, resp: LLMResponse | None, *,
                cut_off: bool, bad: str | None = None):
        rec = {"v": STORE_VERSION, "key": key, "model": self.model, "options": options,
               "prompt": prompt, "image": image, "cut_off": cut_off,
               "response": None if resp is None else _response_to_json(resp)}
        if bad is not None:
            rec["bad_response"] = bad
        text = json.dumps(rec, sort_keys=True, ensure_ascii=False)
        try:
            line = (text + "\n").encode()
        except UnicodeEncodeError:  # a lone surrogate in the answer: escape it, losslessly
            line = (json.dumps(rec, sort_keys=True) + "\n").encode()
        with self._lock, open(self.file, "ab") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())


class ReplayClient:
    """Answers from a store written by `RecordingClient`. The key uses `model` and
    `options` (both default to the store's, when it holds exactly one combination). A
    key recorded n times answers its n recordings in order, then repeats the last.
    Recorded cut-offs raise `LLMCutOff` again, recorded bad answers `LLMBadResponse`;
    absent keys raise `MissingRecording`."""

    def __init__(self, file: str | os.PathLike, *, model: str | None = None,
                 options: dict | None = None):
        self.file = Path(file)
        if not self.file.exists():
            raise FileNotFoundError(f"no recording store at {self.file}")
        records, _ = load_store(self.file)
        combos = {(r.get("model"), json.dumps(r.get("options") or {}, sort_keys=True))
                  for r in records}
        if model is None or options is None:
            if len(combos) > 1:
                raise ValueError(f"{self.file} mixes {len(combos)} model/option combinations; "
                                 "pass model= and options=")
            m, o = next(iter(combos)) if combos else ("replay", "{}")
            model = m if model is None else model
            options = json.loads(o) if options is None else options
        self.model = str(model)
        self.options = dict(options)
        self._answers: dict[str, list[dict]] = collections.defaultdict(list)
        for r in records:
            self._answers[r["key"]].append(r)
        self._prompts = {r.get("prompt") for r in records}
        self._served: collections.Counter[str] = collections.Counter()
        self._lock = threading.Lock()

    def __repr__(self) -> str:
        return f"ReplayClient({str(self.file)!r}, model={self.model!r})"

    def __len__(self) -> int:
        return sum(len(v) for v in self._answers.values())

    def recording_options(self) -> dict:
        return dict(self.options)

    def query(self, prompt: str, image_png: bytes | None, *,
              context: QueryContext | None = None) -> LLMResponse:
        key = recording_key(self.model, prompt, image_png, self.options)
        with self._lock:
            recs = self._answers.get(key)
            if not recs:
                hint = ("; this prompt is recorded with a different image or options"
                        if prompt in self._prompts else "")
                raise MissingRecording(key, prompt, self.file, hint)
            rec = recs[min(self._served[key], len(recs) - 1)]
            self._served[key] += 1
        if rec.get("bad_response") is not None:
            raise LLMBadResponse(rec["bad_response"])
        resp = _response_from_json(rec["response"])
        if rec.get("cut_off"):
            raise LLMCutOff(resp)
        return resp
