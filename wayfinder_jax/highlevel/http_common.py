"""Retry, backoff, Retry-After and timeout policy shared by the Ollama and OpenAI clients.

Retried (bounded, exponential backoff, `Retry-After` honoured up to a cap): connection
errors (refused, reset, dropped mid-reply), connect timeouts, HTTP 429/502/503/504, and
a 500 whose message marks it transient. Never retried: 400/401/403/404, other 500s,
capability errors ("image input is not supported", HTTP 500 included), read timeouts
(unless `retry_read_timeout`), and malformed or empty success bodies.
"""

from __future__ import annotations

import base64
import email.utils
import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import requests

from wayfinder_jax.highlevel.llm import (
    LLMBadResponse,
    LLMConnectionError,
    LLMHTTPError,
    LLMTimeout,
    LLMUnsupported,
)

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
    retry_read_timeout: bool = False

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


class JSONTransport:
    """JSON over HTTP with the shared policy. One `requests.Session` per thread, so a
    client may be used from `query_many`'s worker threads. Extra headers (an API key)
    are kept private and never appear in errors or reprs."""

    def __init__(self, *, connect_timeout_s: float, read_timeout_s: float,
                 policy: RetryPolicy, headers: dict[str, str] | None = None,
                 pool_size: int = 16, sleep: Callable[[float], None] = time.sleep):
        self.timeout = (float(connect_timeout_s), float(read_timeout_s))
        self.policy = policy
        self._headers = {"Content-Type": "application/json", **(headers or {})}
        self._pool_size = int(pool_size)
        self._sleep = sleep
        self._local = threading.local()

    def __repr__(self) -> str:
        return f"JSONTransport(timeout={self.timeout}, policy={self.policy})"

    def _session(self) -> requests.Session:
        s = getattr(self._local, "session", None)
        if s is None:
            s = requests.Session()
            s.trust_env = False  # no proxies or netrc: talk to exactly the URL given
            adapter = requests.adapters.HTTPAdapter(pool_connections=2,
                                                    pool_maxsize=self._pool_size)
            s.mount("http://", adapter)
            s.mount("https://", adapter)
            self._local.session = s
        return s

    def request(self, method: str, url: str, payload: Any | None = None) -> dict:
        """Send, retry by the policy, and return the decoded JSON object."""
        data = None if payload is None else json.dumps(payload).encode()
        policy = self.policy
        attempt = 0
        while True:
            retry_after = None
            try:
                resp = self._session().request(method, url, data=data, headers=self._headers,
                                               timeout=self.timeout)
            except requests.exceptions.ConnectTimeout as err:
                failure: Exception = LLMTimeout(
                    f"connect to {url} timed out after {self.timeout[0]} s "
                    f"({attempt + 1} attempts)")
                failure.__cause__ = err
            except requests.exceptions.ReadTimeout as err:
                failure = LLMTimeout(f"no reply from {url} within {self.timeout[1]} s "
                                     f"({attempt + 1} attempts)")
                failure.__cause__ = err
                if not policy.retry_read_timeout:
                    raise failure from err
            except (requests.exceptions.ConnectionError,
                    requests.exceptions.ChunkedEncodingError) as err:
                failure = LLMConnectionError(f"connection to {url} failed "
                                             f"({attempt + 1} attempts): {_short(err)}")
                failure.__cause__ = err
            else:
                if 200 <= resp.status_code < 300:
                    return _decode(resp, url)
                failure = _status_error(resp, url)
                if not _retryable_status(resp.status_code, failure):
                    raise failure
                retry_after = parse_retry_after(resp.headers.get("Retry-After"))
            if attempt >= policy.max_retries:
                raise failure
            self._sleep(policy.delay(attempt, retry_after))
            attempt += 1


def _short(err: Exception) -> str:
    text = str(err)
    return text if len(text) <= 300 else text[:300] + "..."


def _decode(resp: requests.Response, url: str) -> dict:
    body = resp.content
    if not body or not body.strip():
        raise LLMBadResponse(f"empty body from {url} (HTTP {resp.status_code})")
    try:
        obj = json.loads(body)
    except ValueError as err:
        raise LLMBadResponse(f"malformed JSON from {url}: {body[:200]!r}") from err
    if not isinstance(obj, dict):
        raise LLMBadResponse(f"expected a JSON object from {url}, got {type(obj).__name__}")
    return obj


def _status_error(resp: requests.Response, url: str) -> Exception:
    body = resp.text[:BODY_EXCERPT]
    msg = error_message(body)
    status = resp.status_code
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


def encode_image(image_png: bytes) -> str:
    """Bare base64 (no `data:` prefix) of the PNG bytes."""
    return base64.b64encode(image_png).decode("ascii")
