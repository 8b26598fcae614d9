"""A loopback HTTP server speaking Ollama's native API and the OpenAI chat-completions
format, for tests and benchmarks. It checks what it receives (bare base64 PNG, temperature
0 under `options`, `stream: false`, ...) and injects scripted faults.

    with FakeLLMServer() as srv:
        srv.push(Fault("status", status=503, retry_after="0.05"))
        OllamaClient(srv.url, "gemma3:27b").query("hi", png)
        assert srv.problems == []

Binds 127.0.0.1 only.
"""

from __future__ import annotations

import base64
import binascii
import collections
import hashlib
import json
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass(frozen=True)
class Fault:
    """One scripted misbehaviour, consumed by the next request.

    kind: "slow" (sleep `delay_s`, then answer normally), "status" (reply `status` with
    an error body and optional `retry_after` header), "reset" (abort the TCP connection
    with RST after reading the request), "malformed" (200 with broken JSON), "empty"
    (200 with an empty body), "cutoff" (a truncated answer with the length stop reason),
    "unsupported" (the server's "image input is not supported" error as `status`),
    "trickle" (a normal answer, status line and headers included, sent one byte every
    `interval_s`: a slowloris), "huge" (200 with a valid answer of `size` bytes), "raw" (200
    with exactly `body`, `content_type` as given: NaN counts, HTML, `{}`, nesting bombs),
    "redirect" (307 to the same path: push more than 30 for a loop), "badgzip" (a body
    that claims gzip), "hold" (keep the request unanswered until the test sets `release`,
    then answer normally; a client that closes the connection first is counted in
    `hung_up`: no clock, so a test can act while the server provably holds a query).
    """

    kind: str
    status: int = 500
    delay_s: float = 0.0
    retry_after: str | None = None
    message: str | None = None
    interval_s: float = 0.05
    size: int = 0
    body: bytes = b""
    content_type: str = "application/json"
    release: threading.Event | None = None


def default_answer(prompt: str) -> str:
    h = int(hashlib.sha256(prompt.encode()).hexdigest()[:8], 16)
    return (f"[STRATEGY]: The wall ahead blocks the target; go around it on the open side. "
            f"[WAYPOINT]: ({h % 200 - 100}, {(h // 200) % 200 - 100})")


class FakeLLMServer:
    def __init__(self, *, models: dict[str, list[str]] | None = None,
                 answer: Callable[[str], str] = default_answer, delay_s: float = 0.0,
                 api_key: str | None = None, serves: str | None = None):
        """`serves`: the model every answer names (a replica serving another model than
        the one asked); None names the one asked."""
        self.models = models if models is not None else {
            "gemma3:27b": ["completion", "vision"], "gemma3:1b": ["completion"]}
        self.answer = answer
        self.delay_s = delay_s
        self.api_key = api_key
        self.serves = serves
        self.requests: list[dict] = []
        self.in_flight = 0
        self.peak_in_flight = 0
        self.problems: list[str] = []
        self.held = 0     # requests a "hold" fault is holding now
        self.hung_up = 0  # held requests whose client closed the connection while held
        self._faults: collections.deque[Fault] = collections.deque()
        self._lock = threading.RLock()
        self._changed = threading.Condition(self._lock)  # notified when `held`/`hung_up` move
        self._stop = threading.Event()
        self._httpd: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    # lifecycle
    def start(self) -> FakeLLMServer:
        handler = type("Handler", (_Handler,), {"fake": self})
        self._httpd = _Server(("127.0.0.1", 0), handler)
        self._thread = threading.Thread(target=self._httpd.serve_forever,
                                        kwargs={"poll_interval": 0.05}, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
            self._httpd = None

    def __enter__(self) -> FakeLLMServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def url(self) -> str:
        assert self._httpd is not None
        host, port = self._httpd.server_address[:2]
        return f"http://{host}:{port}"

    # scripting
    def push(self, *faults: Fault) -> None:
        with self._lock:
            self._faults.extend(faults)

    def next_fault(self) -> Fault | None:
        with self._lock:
            return self._faults.popleft() if self._faults else None

    def count(self, path: str) -> int:
        with self._lock:
            return sum(1 for r in self.requests if r["path"] == path)

    def note(self, request: dict, problems: list[str]) -> None:
        with self._lock:
            self.requests.append(request)
            self.problems.extend(problems)

    def sleep(self, seconds: float) -> None:
        self._stop.wait(seconds)

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Block until `predicate()` (read under the server's lock, re-checked whenever
        `held` or `hung_up` changes) is true; False if `timeout_s` passed first."""
        with self._changed:
            return self._changed.wait_for(predicate, timeout_s)

    def _held_change(self, held: int = 0, hung_up: int = 0) -> None:
        with self._changed:
            self.held += held
            self.hung_up += hung_up
            self._changed.notify_all()


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    request_queue_size = 64  # (5 by default: more connects at once than that wait for a
    # SYN retransmission, 1 s, which a client's connect timeout may not allow on a busy machine)


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    disable_nagle_algorithm = True
    fake: FakeLLMServer

    def log_message(self, *args) -> None:  # quiet
        pass

    def handle(self) -> None:
        try:
            super().handle()
        except (ConnectionError, OSError):
            pass

    # plumbing
    def _send(self, status: int, body: bytes, headers: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self.end_headers()
        self.wfile.write(body)

    def _json(self, status: int, obj, headers: dict[str, str] | None = None) -> None:
        self._send(status, json.dumps(obj).encode(), headers)

    def _read(self) -> tuple[dict | None, list[str]]:
        n = int(self.headers.get("Content-Length") or 0)
        raw = self.rfile.read(n) if n else b""
        if not raw:
            return None, []
        try:
            return json.loads(raw), []
        except ValueError:
            return None, ["request body is not JSON"]

    def _reset(self) -> None:
        self.connection.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        self.connection.close()
        self.close_connection = True

    def _error(self, openai: bool, status: int, message: str,
               headers: dict[str, str] | None = None) -> None:
        if openai:
            body = {"error": {"message": message, "type": "error", "param": None,
                              "code": status}}
        else:
            body = {"error": message}
        self._json(status, body, headers)

    # routes
    def do_GET(self) -> None:
        body, problems = self._read()
        self.fake.note({"path": self.path, "method": "GET", "body": body,
                        "headers": dict(self.headers),
                        "peer": self.client_address[1]}, problems)
        if self.path == "/api/tags":
            self._json(200, {"models": [{"name": m, "model": m} for m in self.fake.models]})
        elif self.path == "/v1/models":
            if not self._authorised():
                return
            self._json(200, {"object": "list", "data": [
                {"id": m, "object": "model", "owned_by": "fake", "max_model_len": 8192}
                for m in self.fake.models]})
        else:
            self._error(False, 404, f"no route {self.path}")

    def do_POST(self) -> None:
        with self.fake._lock:
            self.fake.in_flight += 1
            self.fake.peak_in_flight = max(self.fake.peak_in_flight, self.fake.in_flight)
        try:
            self._post()
        finally:
            with self.fake._lock:
                self.fake.in_flight -= 1

    def _post(self) -> None:
        body, problems = self._read()
        openai = self.path.startswith("/v1/")
        if self.path == "/api/chat":
            problems += _check_ollama_chat(body)
        elif self.path == "/v1/chat/completions":
            problems += _check_openai_chat(body)
        self.fake.note({"path": self.path, "method": "POST", "body": body,
                        "headers": dict(self.headers),
                        "peer": self.client_address[1]}, problems)
        fault = self.fake.next_fault() if self.path in ("/api/chat",
                                                        "/v1/chat/completions") else None
        if fault is not None and fault.kind == "hold":
            if not self._hold(fault.release):
                return
            fault = None
        delay = self.fake.delay_s + (fault.delay_s if fault else 0.0)
        if delay:
            self.fake.sleep(delay)
        if fault is not None and fault.kind != "slow":
            self._fault(fault, openai, body or {})
            return
        if openai and not self._authorised():
            return
        if problems:
            self._error(openai, 400, "; ".join(problems))
            return
        if self.path == "/api/show":
            self._show(body)
        elif self.path == "/api/chat":
            self._chat(body, openai=False, cutoff=False)
        elif self.path == "/v1/chat/completions":
            self._chat(body, openai=True, cutoff=False)
        else:
            self._error(openai, 404, f"no route {self.path}")

    def _hold(self, release: threading.Event) -> bool:
        """Hold the request until `release` is set (True) or the client hangs up (False)."""
        self.fake._held_change(held=1)
        try:
            while not (release.is_set() or self.fake._stop.is_set()):
                readable, _, _ = select.select([self.connection], [], [], 0.01)
                if not readable:
                    continue
                try:  # readable and nothing to read: the client closed the connection
                    gone = not self.connection.recv(1, socket.MSG_PEEK)
                except OSError:
                    gone = True
                if gone:
                    self.close_connection = True
                    self.fake._held_change(hung_up=1)
                    return False
                release.wait(0.01)  # bytes after the request (no client here sends any)
            return True
        finally:
            self.fake._held_change(held=-1)

    def _authorised(self) -> bool:
        key = self.fake.api_key
        if key is None or self.headers.get("Authorization") == f"Bearer {key}":
            return True
        self._error(True, 401, "invalid api key")
        return False

    def _fault(self, fault: Fault, openai: bool, body: dict) -> None:
        if fault.kind == "reset":
            self._reset()
        elif fault.kind == "status":
            headers = {"Retry-After": fault.retry_after} if fault.retry_after else None
            self._error(openai, fault.status, fault.message or f"fake error {fault.status}",
                        headers)
        elif fault.kind == "unsupported":
            self._error(openai, fault.status,
                        fault.message or "image input is not supported by this model")
        elif fault.kind == "malformed":
            self._send(200, b'{"model": "gemma3:27b", "message": {"content": "[STRA')
        elif fault.kind == "empty":
            self._send(200, b"")
        elif fault.kind == "cutoff":
            self._chat(body, openai=openai, cutoff=True)
        elif fault.kind == "trickle":
            reply = json.dumps({"model": "gemma3:27b", "message": {
                "role": "assistant", "content": "[WAYPOINT]: (1, 2)"}, "done": True}).encode()
            wire = (b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\n"
                    b"Content-Length: " + str(len(reply)).encode() + b"\r\n\r\n" + reply)
            for i in range(len(wire)):
                if self.fake._stop.is_set():
                    break
                self.wfile.write(wire[i:i + 1])
                self.wfile.flush()
                self.fake.sleep(fault.interval_s)
            self.close_connection = True
        elif fault.kind == "huge":
            filler = "x" * max(fault.size, 0)
            self._send(200, json.dumps({"model": "gemma3:27b", "message": {
                "role": "assistant", "content": filler}, "done": True}).encode())
        elif fault.kind == "redirect":  # to itself: the client's redirect loop
            self._send(307, b"", {"Location": self.path})
        elif fault.kind == "badgzip":  # says gzip, is not
            self._send(200, b"this is not gzip at all", {"Content-Encoding": "gzip"})
        elif fault.kind == "raw":
            self.send_response(200)
            self.send_header("Content-Type", fault.content_type)
            self.send_header("Content-Length", str(len(fault.body)))
            self.end_headers()
            self.wfile.write(fault.body)
        else:
            raise ValueError(f"unknown fault {fault.kind!r}")

    def _show(self, body) -> None:
        name = (body or {}).get("model") or (body or {}).get("name")
        caps = self.fake.models.get(name)
        if caps is None:
            self._error(False, 404, f"model '{name}' not found")
            return
        self._json(200, {
            "modelfile": "# fake", "parameters": "temperature 1",
            "details": {"format": "gguf", "family": "gemma3", "parameter_size": "27.4B",
                        "quantization_level": "Q4_K_M"},
            "model_info": {"gemma3.context_length": 131072},
            "capabilities": caps})

    def _chat(self, body: dict, *, openai: bool, cutoff: bool) -> None:
        name = body.get("model")
        caps = self.fake.models.get(name)
        if caps is None:
            msg = (f"The model `{name}` does not exist." if openai
                   else f"model '{name}' not found")
            self._error(openai, 404, msg)
            return
        prompt, has_image = _prompt_of(body, openai)
        if has_image and "vision" not in caps:
            if openai:
                self._error(True, 500, "image input is not supported - hint: if this is "
                            "unexpected, you may need to provide the mmproj")
            else:
                self._error(False, 400, f"model '{name}' does not support vision")
            return
        text = self.fake.answer(prompt)
        name = self.fake.serves or name
        limit = (body.get("options", {}).get("num_predict") if not openai
                 else body.get("max_tokens", body.get("max_completion_tokens")))
        if cutoff:
            text = text[: max(len(text) // 3, 1)]
        reason = "length" if cutoff else "stop"
        p_tok = len(prompt.split()) + (256 if has_image else 0)
        c_tok = int(limit) if cutoff and limit else len(text.split())
        if openai:
            self._json(200, {
                "id": "chatcmpl-fake", "object": "chat.completion", "created": 0,
                "model": name, "choices": [{"index": 0, "message": {
                    "role": "assistant", "content": text}, "finish_reason": reason}],
                "usage": {"prompt_tokens": p_tok, "completion_tokens": c_tok,
                          "total_tokens": p_tok + c_tok}})
        else:
            self._json(200, {
                "model": name, "created_at": "2026-01-01T00:00:00Z",
                "message": {"role": "assistant", "content": text}, "done": True,
                "done_reason": reason, "total_duration": 1_000_000,
                "load_duration": 10_000, "prompt_eval_count": p_tok,
                "prompt_eval_duration": 500_000, "eval_count": c_tok,
                "eval_duration": 400_000})


def _prompt_of(body: dict, openai: bool) -> tuple[str, bool]:
    msg = (body.get("messages") or [{}])[-1]
    if not openai:
        return str(msg.get("content", "")), bool(msg.get("images"))
    parts = msg.get("content")
    if isinstance(parts, str):
        return parts, False
    text = "".join(p.get("text", "") for p in parts if p.get("type") == "text")
    return text, any(p.get("type") == "image_url" for p in parts)


def _check_png_b64(data: str, where: str) -> list[str]:
    if data.startswith("data:"):
        return [f"{where}: illegal base64 data at input byte 4"]
    try:
        raw = base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError):
        return [f"{where}: invalid base64"]
    return [] if raw.startswith(PNG_SIGNATURE) else [f"{where}: not a PNG"]


def _check_ollama_chat(body) -> list[str]:
    if not isinstance(body, dict):
        return ["chat body is not a JSON object"]
    p = []
    if body.get("stream") is not False:
        p.append("stream must be false")
    opts = body.get("options")
    if not isinstance(opts, dict):
        p.append("options missing")
        opts = {}
    if opts.get("temperature") != 0:
        p.append("options.temperature must be 0")
    if "seed" not in opts:
        p.append("options.seed missing")
    for k in ("temperature", "seed", "num_predict", "num_ctx"):
        if k in body:
            p.append(f"{k} at top level is ignored by Ollama")
    msgs = body.get("messages")
    if not isinstance(msgs, list) or not msgs or msgs[-1].get("role") != "user":
        p.append("messages must end with a user message")
        return p
    for i, img in enumerate(msgs[-1].get("images") or []):
        p += _check_png_b64(img, f"images[{i}]")
    return p


def _check_openai_chat(body) -> list[str]:
    if not isinstance(body, dict):
        return ["chat body is not a JSON object"]
    p = []
    if body.get("temperature") != 0:
        p.append("temperature must be 0")
    if "seed" not in body:
        p.append("seed missing")
    if body.get("stream", False) is not False:
        p.append("stream must be false")
    msgs = body.get("messages")
    if not isinstance(msgs, list) or not msgs or msgs[-1].get("role") != "user":
        return p + ["messages must end with a user message"]
    parts = msgs[-1].get("content")
    if isinstance(parts, list):
        for part in parts:
            if part.get("type") == "image_url":
                url = part.get("image_url", {}).get("url", "")
                prefix = "data:image/png;base64,"
                if not url.startswith(prefix):
                    p.append("image_url must be a PNG data URI")
                else:
                    p += _check_png_b64(url[len(prefix):], "image_url")
            elif part.get("type") != "text":
                p.append(f"unknown content part {part.get('type')!r}")
    return p


def make_png(width: int = 64, height: int = 64, seed: int = 0) -> bytes:
    """A small opaque RGB PNG with seeded content."""
    import io

    import numpy as np
    from PIL import Image

    rng = np.random.default_rng(seed)
    arr = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    buf = io.BytesIO()
    Image.fromarray(arr, "RGB").save(buf, format="PNG")
    return buf.getvalue()


def wait_until(pred: Callable[[], bool], timeout_s: float = 2.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return pred()
