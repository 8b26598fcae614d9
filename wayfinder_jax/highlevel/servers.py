"""Several servers of one model behind one client: `ServerPool`.

    pool = ServerPool([OllamaClient(url, model) for url in urls], max_in_flight_each=4)
    pool.query(prompt, png)          # the least-loaded healthy server answers

A lab serving a large model runs replicas; the serving engine scales, the client spreads
over it. Each query goes to the server with the fewest queries in flight among those not
backed off, waiting while every server is at its own in-flight limit; among equally loaded
ones, the one given fewest queries so far (then the one listed first), so even one query at
a time spreads over them. A server that fails a query (no connection, a timeout: one that
stalls runs into the query's deadline, an HTTP error after its own retries, an HTTP 200
whose body is no answer, an answer naming another model than the pool's) is backed off
for `backoff_s * 2**(failures - 1)` seconds (at most `backoff_max_s`), and the query goes
to the next server at once; the answer names the server that gave it and lists the failures
before it (`LLMResponse.server`, `.server_errors`). Only when every server has failed the
same query does it fail, with the last server's error, its `server_errors` naming every
server's. What was answered never depends on which server answered: the servers serve the
same model with the same options, and an answer that names another model is refused
(`LLMWrongModel`: a replica serving another model would otherwise mix two models' answers
under one label), so a run's outcomes are those of one server
(tests/closedloop/test_servers_run.py kills one of four, one answers garbage, one serves
another model).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import replace

from wayfinder_jax.highlevel.http_common import cancellation_mark, cancelled_since
from wayfinder_jax.highlevel.llm import (
    LLMBadResponse,
    LLMCancelled,
    LLMConnectionError,
    LLMHTTPError,
    LLMResponse,
    LLMTimeout,
    LLMWrongModel,
    QueryContext,
)

FAILOVER = (LLMConnectionError, LLMTimeout, LLMHTTPError, LLMBadResponse, LLMWrongModel)
"""Errors that are the server's, not the model's: the query moves to another server (an
unreadable 200 and an answer of another model included). Cut-off answers, capability
errors and Ctrl-C pass through as from one server: every replica would give them."""


class ServerPool:
    """`clients`: one live client per server (same backend, model and options);
    `max_in_flight_each`: concurrent queries per server (`capacity` in all)."""

    def __init__(self, clients: Sequence, max_in_flight_each: int, *, backoff_s: float = 2.0,
                 backoff_max_s: float = 60.0, clock: Callable[[], float] = time.monotonic):
        if len(clients) < 1:
            raise ValueError("a server pool needs at least one server")
        if max_in_flight_each < 1:
            raise ValueError(f"max_in_flight_each must be >= 1, got {max_in_flight_each}")
        shapes = {(type(c).__name__, c.model, repr(_options(c))) for c in clients}
        if len(shapes) > 1:
            raise ValueError(f"the servers of a pool must serve one model with one set of "
                             f"options, got {sorted(shapes)}")
        ids = [c.server_id for c in clients]  # scheme, host, port, path: not credentials
        if len(set(ids)) != len(ids):
            raise ValueError(f"a server is listed twice: {[c.base_url for c in clients]}")
        self.clients = list(clients)
        self.model = clients[0].model
        self.backend = getattr(clients[0], "backend", type(clients[0]).__name__)
        self.max_in_flight_each = int(max_in_flight_each)
        self.backoff_s, self.backoff_max_s = float(backoff_s), float(backoff_max_s)
        self._clock = clock
        n = len(clients)
        self._in_flight = [0] * n
        self._sent = [0] * n  # queries each server was given
        self._failures = [0] * n  # failures in a row; an answer resets it
        self._down_until = [0.0] * n
        self._changed = threading.Condition()

    def __repr__(self) -> str:
        return f"ServerPool({[c.base_url for c in self.clients]}, model={self.model!r})"

    @property
    def urls(self) -> list[str]:
        return [c.base_url for c in self.clients]

    @property
    def capacity(self) -> int:
        """Queries the pool takes at once (the loop's thread count)."""
        return self.max_in_flight_each * len(self.clients)

    def recording_options(self) -> dict:
        return _options(self.clients[0])

    def check(self) -> list[dict]:
        """Every server's `check()` (the first failure raises, naming its server)."""
        return [c.check() for c in self.clients]

    def query(self, prompt: str, image_png: bytes | None, *,
              context: QueryContext | None = None) -> LLMResponse:
        t0 = time.perf_counter()
        mark = cancellation_mark()
        failed: list[int] = []
        errors: list[tuple[str, str]] = []
        while True:
            i = self._take(failed, mark)
            try:
                resp = self.clients[i].query(prompt, image_png, context=context)
            except FAILOVER as err:
                self._release(i, ok=False)
                failed.append(i)
                errors.append((self.clients[i].base_url, f"{type(err).__name__}: {err}"))
                if len(failed) == len(self.clients):
                    err.server_errors = tuple(errors)
                    raise
                continue
            except BaseException:
                self._release(i, ok=None)
                raise
            self._release(i, ok=True)
            return replace(resp, latency_s=time.perf_counter() - t0,
                           server_errors=tuple(errors))

    def _take(self, failed: list[int], mark: int) -> int:
        """A server this query has not failed on, with a free slot: the least loaded of
        those up, else (all backed off) the one back soonest; waits while all are full
        (`LLMCancelled` once `cancel_all` has run since `mark`)."""
        with self._changed:
            while True:
                if cancelled_since(mark):
                    raise LLMCancelled("query cancelled while waiting for a server")
                now = self._clock()
                free = [i for i in range(len(self.clients)) if i not in failed
                        and self._in_flight[i] < self.max_in_flight_each]
                if free:
                    up = [i for i in free if self._down_until[i] <= now]
                    i = (min(up, key=lambda k: (self._in_flight[k], self._sent[k], k))
                         if up else min(free, key=lambda k: (self._down_until[k], k)))
                    self._in_flight[i] += 1
                    self._sent[i] += 1
                    return i
                self._changed.wait(0.05)

    def _release(self, i: int, ok: bool | None) -> None:
        with self._changed:
            self._in_flight[i] -= 1
            if ok is True:
                self._failures[i] = 0
                self._down_until[i] = 0.0
            elif ok is False:
                self._failures[i] += 1
                wait = min(self.backoff_s * 2.0 ** (self._failures[i] - 1), self.backoff_max_s)
                self._down_until[i] = self._clock() + wait
            self._changed.notify_all()

    def server_states(self) -> list[dict]:
        """Per server: its URL, queries in flight, failures in a row and seconds until it is
        tried again (0: up)."""
        now = self._clock()
        with self._changed:
            return [{"url": c.base_url, "in_flight": self._in_flight[i],
                     "failures": self._failures[i],
                     "backed_off_s": round(max(self._down_until[i] - now, 0.0), 3)}
                    for i, c in enumerate(self.clients)]


def _options(client) -> dict:
    options = getattr(client, "recording_options", None)
    return options() if options is not None else {}
