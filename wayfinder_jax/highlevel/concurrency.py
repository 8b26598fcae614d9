"""Many queries at once, bounded in flight, results in request order."""

from __future__ import annotations

import queue
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor

from wayfinder_jax.highlevel.http_common import WAIT_SLICE_S, cancel_all
from wayfinder_jax.highlevel.llm import LLMClient, LLMError, LLMResponse, QueryContext

Request = tuple | Mapping


def _unpack(req: Request) -> tuple[str, bytes | None, QueryContext | None]:
    if isinstance(req, Mapping):
        return req["prompt"], req.get("image_png"), req.get("context")
    if len(req) == 2:
        return req[0], req[1], None
    prompt, image, context = req
    return prompt, image, context


def _one(client: LLMClient, req: Request) -> LLMResponse | LLMError:
    try:
        prompt, image, context = _unpack(req)
        return client.query(prompt, image, context=context)
    except LLMError as err:
        return err
    except Exception as err:  # a bug in one request must not sink the batch
        wrapped = LLMError(f"{type(err).__name__}: {err}")
        wrapped.__cause__ = err
        return wrapped


def query_many(client: LLMClient, requests: Sequence[Request],
               max_in_flight: int = 4) -> list[LLMResponse | LLMError]:
    """Run `client.query` over `requests` (each `(prompt, image_png)`,
    `(prompt, image_png, context)` or a mapping with those keys) with at most
    `max_in_flight` concurrent calls. Returns, in request order, an `LLMResponse` or the
    `LLMError` that request ended in (other exceptions are wrapped in `LLMError`).

    Ctrl-C (or any exception in the caller's thread) cancels the queries in flight
    (`http_common.cancel_all`) and returns at once, re-raising it."""
    if max_in_flight < 1:
        raise ValueError(f"max_in_flight must be >= 1, got {max_in_flight}")
    reqs = list(requests)
    if not reqs:
        return []
    workers = min(int(max_in_flight), len(reqs))
    if workers == 1:
        return [_one(client, r) for r in reqs]
    pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="llm")
    finished: queue.SimpleQueue = queue.SimpleQueue()  # one item per finished request
    try:
        futures = [pool.submit(_one, client, r) for r in reqs]
        for f in futures:
            f.add_done_callback(finished.put)
        # Short waits, so the main thread sees Ctrl-C at once, on a queue the workers only
        # ever put to (a C call that takes no lock a Ctrl-C could leave held: waiting with
        # `concurrent.futures.wait` takes every future's lock in Python code, and a Ctrl-C
        # between two of those would leave a lock held that a worker needs to finish).
        for _ in futures:
            while True:
                try:
                    finished.get(timeout=WAIT_SLICE_S)
                    break
                except queue.Empty:
                    pass
        return [f.result() for f in futures]
    except BaseException:
        # The queued requests go first: cancelling the running ones frees their workers,
        # which would otherwise take a queued request and start it as a fresh query that
        # `cancel_all` (made before it started) does not reach; the interpreter joins the
        # workers at exit, so a Ctrl-C'd process would wait for that query.
        pool.shutdown(wait=False, cancel_futures=True)
        cancel_all()
        raise
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
