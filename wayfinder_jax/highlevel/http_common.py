"""Deadline, size cap, retry, backoff and Retry-After policy shared by the Ollama and OpenAI
clients.

A query has one deadline, `timeout_s` of wall time from its start, that covers connecting,
the headers, the body, every retry and every backoff wait, however slowly the server sends:
each exchange runs in a daemon thread the caller waits on, and the caller gives up at the
deadline (`LLMTimeout`) and closes the exchange's connection. Answers are cut at
`max_response_bytes` (default 1 MiB; `LLMBadResponse` says so). `cancel_all()` (what
`query_many` calls on Ctrl-C) makes every waiting query raise `LLMCancelled` at once.

Retried (bounded, exponential backoff, `Retry-After` honoured up to a cap, all within the
deadline): connection errors (refused, reset, dropped mid-reply), connect timeouts, HTTP
429/502/503/504, and a 500 whose message marks it transient. Never retried: the deadline
(a reply not complete within `timeout_s`), 400/401/403/404, other 500s,
capability errors ("image input is not supported", HTTP 500 included), and malformed, empty
or oversized success bodies.
"""

from __future__ import annotations

import base64
import email.utils
import json
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any
from urllib.parse import unquote, urlsplit, urlunsplit

import requests
import urllib3

from wayfinder_jax.highlevel.llm import (
    LLMBadResponse,
    LLMCancelled,
    LLMConnectionError,
    LLMHTTPError,
    LLMTimeout,
    LLMUnsupported,
    LLMWrongModel,
)

MAX_RESPONSE_BYTES = 1 << 20
WAIT_SLICE_S = 0.05
"""How often a waiting query looks at the deadline and `cancel_all`."""
MAX_WAIT_S = 86_400.0
"""The longest timeout a transport takes (a day): a larger one overflows the waits."""
_cancellations = [0]  # bumped by cancel_all; a query started before a bump is cancelled


def cancel_all() -> None:
    """Make every query now waiting (in any thread) raise `LLMCancelled`; queries started
    afterwards run normally."""
    _cancellations[0] += 1


def cancellation_mark() -> int:
    """A mark to compare with later: `cancelled_since(mark)` once `cancel_all` ran."""
    return _cancellations[0]


def cancelled_since(mark: int) -> bool:
    return _cancellations[0] != mark


RETRY_STATUSES = frozenset({429, 502, 503, 504})
UNSUPPORTED_MARKERS = (
    "does not support vision",
    "does not support image",
    "does not support images",
    "image input is not supported",
    "vision is not supported",
    "multimodal is not supported",
)
TRANSIENT_500_MARKERS = (
    "unexpectedly stopped",
    "server busy",
    "overloaded",
    "try again",
    "temporarily unavailable",
)
BODY_EXCERPT = 2000


@dataclass(frozen=True)
class RetryPolicy:
    """Attempt `1 + max_retries` times; wait `backoff_s * 2**attempt` (capped at
    `backoff_max_s`) or the server's `Retry-After` (capped at `retry_after_max_s`),
    whichever is longer."""

    max_retries: int = 3
    backoff_s: float = 0.5
    backoff_max_s: float = 8.0
    retry_after_max_s: float = 30.0

    def delay(self, attempt: int, retry_after_s: float | None = None) -> float:
        d = min(self.backoff_s * (2.0 ** attempt), self.backoff_max_s)
        if retry_after_s is not None:
            d = max(d, min(retry_after_s, self.retry_after_max_s))
        return max(d, 0.0)


def parse_retry_after(value: str | None, now: float | None = None) -> float | None:
    """Seconds to wait from a `Retry-After` header (delta-seconds or HTTP-date)."""
    if not value:
        return None
    value = value.strip()
    try:
        return max(float(value), 0.0)
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    if when is None:
        return None
    now = time.time() if now is None else now
    return max(when.timestamp() - now, 0.0)


def error_message(body: str) -> str:
    """The human message of an Ollama (`{"error": "..."}`) or OpenAI
    (`{"error": {"message": ...}}`) error body, else the body itself."""
    try:
        obj = json.loads(body)
    except (ValueError, TypeError):
        return body.strip()[:BODY_EXCERPT]
    if isinstance(obj, dict):
        err = obj.get("error", obj.get("message"))
        if isinstance(err, dict):
            err = err.get("message", err)
        if err is not None:
            return str(err)[:BODY_EXCERPT]
    return body.strip()[:BODY_EXCERPT]


@dataclass(frozen=True)
class _Reply:
    status: int
    headers: dict
    body: bytes
    over_cap: bool


class JSONTransport:
    """JSON over HTTP with the shared policy; safe to use from `query_many`'s worker threads
    (each exchange has its own connection). Extra headers (an API key) are kept private and
    never appear in errors or reprs; `secrets` (the key, a URL's token) are scrubbed from
    everything a server sends back (`Scrubber`) before anyone reads it."""

    def __init__(self, *, timeout_s: float, connect_timeout_s: float, policy: RetryPolicy,
                 headers: dict[str, str] | None = None, secrets=(),
                 max_response_bytes: int = MAX_RESPONSE_BYTES,
                 sleep: Callable[[float], None] = time.sleep):
        self.timeout_s, self.connect_timeout_s = float(timeout_s), float(connect_timeout_s)
        for name, value in (("timeout_s", self.timeout_s),
                            ("connect_timeout_s", self.connect_timeout_s)):
            if not 0 < value <= MAX_WAIT_S:  # NaN fails too
                raise ValueError(f"{name} must be in (0, {MAX_WAIT_S:g}] seconds, got {value}")
        self.policy = policy
        self.max_response_bytes = int(max_response_bytes)
        self._headers = {"Content-Type": "application/json", **(headers or {})}
        self._scrub = Scrubber(secrets)
        self._sleep = sleep

    def __repr__(self) -> str:
        return (f"JSONTransport(timeout_s={self.timeout_s}, connect_timeout_s="
                f"{self.connect_timeout_s}, max_response_bytes={self.max_response_bytes}, "
                f"policy={self.policy})")

    def request(self, method: str, url: str, payload: Any | None = None) -> dict:
        """Send, retry by the policy within the deadline, and return the decoded object."""
        return self.request_counted(method, url, payload)[0]

    def request_counted(self, method: str, url: str,
                        payload: Any | None = None) -> tuple[dict, int]:
        """`request`, and how many times the request was sent again (its retries)."""
        data = None if payload is None else json.dumps(payload).encode()
        deadline = time.monotonic() + self.timeout_s
        shown = redact_url(url)
        attempt = 0
        while True:
            retry_after = None
            try:
                reply = self._exchange(method, url, data, deadline)
            except requests.exceptions.ConnectTimeout as err:
                failure: Exception = LLMTimeout(
                    f"connect to {shown} timed out after {self.connect_timeout_s} s "
                    f"({attempt + 1} attempts)")
                failure.__cause__ = err
            except (requests.exceptions.ConnectionError,
                    requests.exceptions.ChunkedEncodingError) as err:
                if time.monotonic() >= deadline:  # a read timed out at the deadline
                    raise self._timeout(shown, attempt) from err
                failure = LLMConnectionError(f"connection to {shown} failed ({attempt + 1} "
                                             f"attempts): {self._scrub.text(_short(err))}")
                failure.__cause__ = err
            except requests.exceptions.Timeout as err:
                raise self._timeout(shown, attempt) from err
            except (requests.exceptions.ContentDecodingError,
                    requests.exceptions.TooManyRedirects) as err:
                raise LLMBadResponse(f"the reply from {shown} could not be read "
                                     f"({type(err).__name__}: {self._scrub.text(_short(err))})"
                                     ) from err
            except requests.exceptions.RequestException as err:  # InvalidURL, InvalidSchema..
                raise LLMConnectionError(f"no request could be sent to {shown} "
                                         f"({type(err).__name__}: {self._scrub.text(_short(err))})"
                                         ) from err
            else:
                reply = replace(reply, body=self._scrub.bytes(reply.body))
                if 200 <= reply.status < 300:
                    return self._decoded(reply, shown), attempt
                failure = _status_error(reply, shown, self._scrub)
                if not _retryable_status(reply.status, failure):
                    raise failure
                retry_after = parse_retry_after(reply.headers.get("Retry-After"))
            wait = self.policy.delay(attempt, retry_after)
            if attempt >= self.policy.max_retries or time.monotonic() + wait >= deadline:
                raise failure
            self._sleep(wait)
            attempt += 1

    def _decoded(self, reply: _Reply, url: str) -> dict:
        obj = _decode(reply, url, self.max_response_bytes)
        if not self._scrub:
            return obj
        try:
            return self._scrub.tree(obj)
        except RecursionError as err:
            raise LLMBadResponse(f"JSON from {url} is nested too deeply to read") from err

    def _timeout(self, url: str, attempt: int) -> LLMTimeout:
        return LLMTimeout(f"no complete reply from {url} within {self.timeout_s} s "
                          f"({attempt + 1} attempts)")

    def _exchange(self, method: str, url: str, data: bytes | None, deadline: float) -> _Reply:
        """One request and its whole body, in a daemon thread the caller waits on until
        `deadline` (monotonic seconds) or `cancel_all`; an abandoned exchange has its
        socket shut down, so its thread ends at once instead of reading on from a trickling
        server."""
        mark = cancellation_mark()
        session = _tracked_session()
        box: dict = {}

        def run():
            _opened.sockets = session.sockets
            try:
                left = max(deadline - time.monotonic(), 1e-3)
                with session.request(method, url, data=data, headers=self._headers,
                                     timeout=(min(self.connect_timeout_s, left), left),
                                     stream=True) as resp:
                    body, over = bytearray(), False
                    for chunk in resp.iter_content(1 << 16):
                        body += chunk
                        if len(body) > self.max_response_bytes:
                            over = True
                            break
                    box["reply"] = _Reply(resp.status_code, dict(resp.headers),
                                          bytes(body[:self.max_response_bytes]), over)
            except BaseException as err:  # handed to the caller
                box["error"] = err

        worker = threading.Thread(target=run, daemon=True, name="wayfinder-http")
        worker.start()
        try:
            while worker.is_alive():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise requests.exceptions.Timeout("deadline")
                if cancelled_since(mark):
                    raise LLMCancelled(f"query to {redact_url(url)} cancelled")
                worker.join(min(WAIT_SLICE_S, left))
        finally:
            for sock in list(session.sockets):  # wakes a worker blocked in a read
                try:
                    sock.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass  # already closed
            session.close()
        if "error" in box:
            raise box["error"]
        return box["reply"]


_opened = threading.local()  # .sockets: the list the current exchange's sockets go into


class _Tracked:
    """Mixin for urllib3 connections: record each new socket in the exchange's list."""

    def connect(self):
        super().connect()
        sockets = getattr(_opened, "sockets", None)
        if sockets is not None:
            sockets.append(self.sock)


class _TrackedHTTP(_Tracked, urllib3.connection.HTTPConnection):
    pass


class _TrackedHTTPS(_Tracked, urllib3.connection.HTTPSConnection):
    pass


class _TrackedHTTPPool(urllib3.HTTPConnectionPool):
    ConnectionCls = _TrackedHTTP


class _TrackedHTTPSPool(urllib3.HTTPSConnectionPool):
    ConnectionCls = _TrackedHTTPS


def _tracked_session() -> requests.Session:
    """A session (no proxies or netrc: exactly the URL given) whose sockets are listed in
    `.sockets` as they open."""
    session = requests.Session()
    session.trust_env = False
    session.sockets = []
    for prefix in ("http://", "https://"):
        adapter = session.get_adapter(prefix)
        adapter.poolmanager.pool_classes_by_scheme = {"http": _TrackedHTTPPool,
                                                      "https": _TrackedHTTPSPool}
    return session


def _short(err: Exception) -> str:
    text = str(err)
    return text if len(text) <= 300 else text[:300] + "..."


def _decode(reply: _Reply, url: str, cap: int) -> dict:
    if reply.over_cap:
        raise LLMBadResponse(f"reply from {url} is over max_response_bytes ({cap:,} bytes); "
                             f"cut there and not parsed")
    body = reply.body
    if not body or not body.strip():
        raise LLMBadResponse(f"empty body from {url} (HTTP {reply.status})")
    try:
        obj = json.loads(body)
    except RecursionError as err:
        raise LLMBadResponse(f"JSON from {url} is nested too deeply to parse") from err
    except ValueError as err:
        raise LLMBadResponse(f"malformed JSON from {url}: {body[:200]!r}") from err
    if not isinstance(obj, dict):
        raise LLMBadResponse(f"expected a JSON object from {url}, got {type(obj).__name__}")
    return obj


def _status_error(reply: _Reply, url: str, scrub: Scrubber) -> Exception:
    body = reply.body.decode("utf-8", "replace")[:BODY_EXCERPT]
    msg = scrub.text(error_message(body))
    status = reply.status
    if any(m in msg.lower() for m in UNSUPPORTED_MARKERS):
        return LLMUnsupported(f"HTTP {status} from {url}: {msg}", status=status, body=body)
    return LLMHTTPError(status, body, f"HTTP {status} from {url}: {msg}")


def _retryable_status(status: int, failure: Exception) -> bool:
    if isinstance(failure, LLMUnsupported):
        return False
    if status in RETRY_STATUSES:
        return True
    if status == 500 and isinstance(failure, LLMHTTPError):
        return any(m in error_message(failure.body).lower() for m in TRANSIENT_500_MARKERS)
    return False


def redact_url(url: str) -> str:
    """`url` with its secret replaced by `***` (what errors and reprs show): the password of
    a `user:password@`, or the whole userinfo when it has no password (a token as user)."""
    try:
        parts = urlsplit(url)
    except ValueError:
        return url.split("@")[-1] if "@" in url else url
    userinfo, at, host = parts.netloc.rpartition("@")
    if not at:
        return url
    user, colon, _ = userinfo.partition(":")
    return urlunsplit(parts._replace(netloc=f"{user}:***@{host}" if colon else f"***@{host}"))


def check_http_url(text: str) -> str:
    """`text` when it is an `http://` or `https://` URL with a host (and a valid port, if
    any); ValueError saying why not (its secret redacted)."""
    try:
        parts = urlsplit(text)
        parts.port  # noqa: B018  (raises ValueError for a bad port)
    except ValueError as err:
        raise ValueError(f"{redact_url(text)!r} is not a URL ({err})") from None
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise ValueError(f"{redact_url(text)!r} is not an http:// or https:// URL with a host")
    return text


def url_secrets(url: str) -> tuple[str, ...]:
    """The secret of `url`'s userinfo (what `redact_url` hides), as written and decoded."""
    userinfo, at, _ = url.partition("://")[2].split("/", 1)[0].rpartition("@")
    if not at:
        return ()
    user, colon, password = userinfo.partition(":")
    secret = password if colon else user
    return tuple(s for s in {secret, unquote(secret)} if s)


def server_id(url: str) -> str:
    """What a server is: the scheme, host, port (the default written out) and path of `url`,
    without its userinfo or a trailing slash; one server named twice (other credentials,
    another spelling) has one id (a URL that does not parse: itself, redacted)."""
    try:
        parts = urlsplit(url)
        port = parts.port or {"http": 80, "https": 443}.get(parts.scheme.lower())
    except ValueError:
        return redact_url(url).rstrip("/")
    scheme = parts.scheme.lower()
    host = parts.hostname or ""
    host = f"[{host}]" if ":" in host else host
    return f"{scheme}://{host}:{port}{parts.path.rstrip('/')}"


MIN_SECRET_CHARS = 4
"""Secrets shorter than this are hidden in URLs but not searched for in answers (a short
one cannot be told from ordinary text, and hiding it would rewrite answers)."""


class Scrubber:
    """Replaces secrets (an API key, a URL's token) by `***` in text a server sent, so a
    hostile server that echoes one back never gets it into an answer, an error, a record or
    the console."""

    def __init__(self, secrets=()):
        self._secrets = sorted({s for s in secrets if len(s) >= MIN_SECRET_CHARS},
                               key=len, reverse=True)

    def __bool__(self) -> bool:
        return bool(self._secrets)

    def text(self, text: str) -> str:
        for secret in self._secrets:
            text = text.replace(secret, "***")
        return text

    def bytes(self, data: bytes) -> bytes:
        for secret in self._secrets:
            data = data.replace(secret.encode("utf-8", "surrogatepass"), b"***")
        return data

    def tree(self, obj):
        """Decoded JSON with every string (keys included) scrubbed; JSON escapes or another
        encoding cannot hide a secret from it."""
        if isinstance(obj, str):
            return self.text(obj)
        if isinstance(obj, dict):
            return {self.text(k): self.tree(v) for k, v in obj.items()}
        if isinstance(obj, list):
            return [self.tree(v) for v in obj]
        return obj


def token_count(value) -> int | None:
    """A server's token count as an int, or None unless it is a finite count in
    [0, 2**53) (servers have sent NaN, 1e999 and strings)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    if value != value or not 0 <= value < 2**53:
        return None
    return int(value)


def text_field(value) -> str | None:
    """A server's short string field (a finish reason, a model name), or None."""
    return value[:200] if isinstance(value, str) else None


def answering_model(obj: dict, asked: str, url: str) -> str:
    """The model a reply names (the one asked when it names none); `LLMWrongModel` when it
    names another (Ollama's implicit `:latest` tag aside)."""
    named = text_field(obj.get("model"))
    if named is None or _tagged(named) == _tagged(asked):
        return asked
    raise LLMWrongModel(f"{url} answered with model {named!r}, not {asked!r} (a server "
                        f"serving another model: fix it or leave it out)")


def _tagged(model: str) -> str:
    return model if ":" in model.rpartition("/")[2] else model + ":latest"


def encode_image(image_png: bytes) -> str:
    """Bare base64 (no `data:` prefix) of the PNG bytes."""
    return base64.b64encode(image_png).decode("ascii")
