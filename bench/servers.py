"""Queries/s through a `ServerPool` of N loopback servers, and what a dying one costs.

    PYTHONPATH=. python bench/servers.py [--quick] [--servers 3] [--delay 0.1]

Each fake server answers in `--delay` s (a model's think time) and takes `--in-flight`
queries at once; `query_many` sends `--queries` queries at the pool's capacity. value:
queries/s over `--servers` servers; baseline: the same over one server, same run; ratio =
value / baseline (N at best). Then the same pool with one server killed after a third of
its answers: queries/s and the answers (all must equal the one-server run's). Ends with one
JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "highlevel"))
sys.path.insert(0, str(ROOT))

from fake_llm_server import FakeLLMServer, default_answer, make_png  # noqa: E402

from wayfinder_jax.highlevel.clients import POOL_BACKOFF_S, POOL_RETRIES  # noqa: E402
from wayfinder_jax.highlevel.concurrency import query_many  # noqa: E402
from wayfinder_jax.highlevel.ollama import OllamaClient  # noqa: E402
from wayfinder_jax.highlevel.servers import ServerPool  # noqa: E402


def pool_of(fakes, in_flight: int) -> ServerPool:
    return ServerPool([OllamaClient(f.url, "gemma3:27b", timeout_s=30,
                                    max_retries=POOL_RETRIES, backoff_s=POOL_BACKOFF_S)
                       for f in fakes], in_flight)


def rate(fakes, in_flight: int, prompts: list[str], png: bytes) -> tuple[float, list]:
    pool = pool_of(fakes, in_flight)
    t0 = time.perf_counter()
    answers = query_many(pool, [(p, png) for p in prompts], pool.capacity)
    return len(prompts) / (time.perf_counter() - t0), answers


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer queries (under 60 s)")
    ap.add_argument("--servers", type=int, default=3)
    ap.add_argument("--in-flight", type=int, default=4, help="queries per server at once")
    ap.add_argument("--delay", type=float, default=0.1, help="each answer's think time, s")
    ap.add_argument("--queries", type=int, default=None)
    args = ap.parse_args()
    n_queries = args.queries or (120 if args.quick else 600)
    prompts = [f"bench prompt {k}" for k in range(n_queries)]
    png = make_png()
    expected = [default_answer(p) for p in prompts]

    with FakeLLMServer(delay_s=args.delay) as one:
        base, answers = rate([one], args.in_flight, prompts, png)
    assert [a.text for a in answers] == expected

    fakes = [FakeLLMServer(delay_s=args.delay).start() for _ in range(args.servers)]
    try:
        value, answers = rate(fakes, args.in_flight, prompts, png)
    finally:
        for f in fakes:
            f.stop()
    assert [a.text for a in answers] == expected

    seen, lock = [0], threading.Lock()
    dying_after = n_queries // args.servers // 3

    def dying(prompt: str) -> str:
        with lock:
            seen[0] += 1
            if seen[0] == dying_after:
                threading.Thread(target=fakes[0].stop, daemon=True).start()
        return default_answer(prompt)

    fakes = [FakeLLMServer(delay_s=args.delay, answer=dying)] + [
        FakeLLMServer(delay_s=args.delay) for _ in range(args.servers - 1)]
    for f in fakes:
        f.start()
    try:
        killed, answers = rate(fakes, args.in_flight, prompts, png)
    finally:
        for f in fakes:
            f.stop()
    moved = sum(bool(a.server_errors) for a in answers)
    assert [a.text for a in answers] == expected, "a killed server changed an answer"

    print(f"{n_queries} queries, {args.delay * 1000:.0f} ms each, {args.in_flight} in flight "
          f"per server: 1 server {base:.1f} queries/s, {args.servers} servers {value:.1f} "
          f"queries/s ({value / base:.2f}x); one of {args.servers} killed after "
          f"{dying_after} answers: {killed:.1f} queries/s, {moved} queries moved to another "
          f"server, every answer as from one server")
    print(json.dumps({"metric": f"pool_queries_per_s_{args.servers}_servers",
                      "value": round(value, 2), "unit": "queries/s",
                      "baseline": round(base, 2), "ratio": round(value / base, 3)}))


if __name__ == "__main__":
    main()
