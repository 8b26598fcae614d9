"""The one interface behind which every high-level policy sits (MLLM, replay, planner).

`client.query(prompt, image_png, *, context=None) -> LLMResponse`, raising `LLMError`
subclasses. Model clients ignore `context`; the classical planner requires it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

QUERY_TIMEOUT_S = 120.0
"""A query's default wall-time limit, s: connecting, the reply, every retry and backoff
(`http_common`; `--timeout`)."""
API_KEY_ENV = "OPENAI_API_KEY"
"""The environment variable an OpenAI-compatible server's API key is read from by default
(`--api-key-env`)."""


@dataclass(frozen=True)
class LLMResponse:
    """One answer. `latency_s` is client wall-clock for the whole `query` call (retries
    included); token counts are the server's (None when it did not say); `server` the URL
    that answered (None: no server), `retries` the requests it was sent again,
    `server_errors` the `(url, error)` of servers that failed it first (`ServerPool`; an
    error after every server failed lists them all)."""

    text: str
    model: str
    latency_s: float
    prompt_tokens: int | None = None
    completion_tokens: int | None = None
    finish_reason: str | None = None
    raw: dict[str, Any] | None = field(default=None, compare=False, repr=False)
    server: str | None = field(default=None, compare=False)
    retries: int = field(default=0, compare=False)
    server_errors: tuple[tuple[str, str], ...] = field(default=(), compare=False)
    """How it was delivered, not what was answered: not compared (a replay equals the
    live answer it recorded)."""


@dataclass(frozen=True, eq=False)
class QueryContext:
    """What a non-language policy needs, and what a prompt may omit under the ablations.

    global_map: int8 `(NX, NY)` ternary global map (-1 unknown, 0 free, 1 occupied),
    indexed `[x - x_min, y - y_min]`; origin: world `(x_min, y_min)` of cell `[0, 0]`;
    pose: robot `(x, y, heading_deg)`; start, goal: `(x, y)`; trajectory: `(T, 3)` poses
    (the path history); attempted: `(M, 2)` earlier waypoints; bounds: inclusive
    `(x_min, y_min, x_max, y_max)` a waypoint must lie in (the map's extent when None).
    """

    global_map: np.ndarray
    origin: tuple[int, int]
    pose: tuple[float, float, float]
    goal: tuple[float, float]
    start: tuple[float, float] | None = None
    trajectory: np.ndarray | None = None
    attempted: tuple[tuple[float, float], ...] = ()
    bounds: tuple[int, int, int, int] | None = None

    def map_bounds(self) -> tuple[int, int, int, int]:
        """Inclusive `(x_min, y_min, x_max, y_max)` a waypoint must lie in."""
        if self.bounds is not None:
            return tuple(int(b) for b in self.bounds)  # type: ignore[return-value]
        x0, y0 = (int(v) for v in self.origin)
        nx, ny = self.global_map.shape
        return x0, y0, x0 + nx - 1, y0 + ny - 1


@runtime_checkable
class LLMClient(Protocol):
    """Anything with a `model` name and `query`."""

    model: str

    def query(self, prompt: str, image_png: bytes | None, *,
              context: QueryContext | None = None) -> LLMResponse: ...


class LLMError(Exception):
    """Base of every error a high-level client raises."""


class LLMTimeout(LLMError):
    """The server did not connect or answer within the configured timeout."""


class LLMCancelled(LLMError):
    """The query was abandoned because the run is stopping (Ctrl-C)."""


class LLMConnectionError(LLMError):
    """Connection refused, reset or dropped before a full reply."""


class LLMHTTPError(LLMError):
    """A non-success HTTP status; `body` is the reply text (truncated)."""

    def __init__(self, status: int, body: str, message: str | None = None):
        self.status, self.body = int(status), body
        super().__init__(message or f"HTTP {status}: {body[:300]}")


class LLMUnsupported(LLMError):
    """The model or server lacks a needed capability (vision, for instance)."""

    def __init__(self, message: str, *, status: int | None = None, body: str | None = None):
        self.status, self.body = status, body
        super().__init__(message)


class LLMBadResponse(LLMError):
    """A success status with an unusable body (empty, malformed JSON, missing fields)."""


class LLMWrongModel(LLMError):
    """The server answered with another model than the one asked (a replica serving
    another model): its answer is not the run's."""


class LLMCutOff(LLMError):
    """The answer hit the token limit; `response` holds the partial answer."""

    def __init__(self, response: LLMResponse, message: str | None = None):
        self.response = response
        super().__init__(message or (
            f"answer from {response.model} cut off after {response.completion_tokens} tokens "
            f"(finish_reason={response.finish_reason!r}); raise the token limit"))
