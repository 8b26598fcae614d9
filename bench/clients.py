"""Client overhead per query and query_many throughput against the loopback fake server.

    PYTHONPATH=. python bench/clients.py [--quick] [--metric overhead|query_many]

overhead: median wall time of `OllamaClient.query` (base64 + JSON encode, HTTP round trip,
decode) with an 896 x 896 state-map-like PNG against a server that answers at once;
baseline: a bare `requests.Session.post` of the pre-encoded body, same server, same run.
query_many: 64 requests, 8 in flight, server sleeping 100 ms per request; baseline: the
same client sequentially (measured on 8 requests, scaled to 64).
ratio = value / baseline. Ends with one JSON line for the chosen metric.
"""

from __future__ import annotations

import argparse
import io
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import requests
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "highlevel"))
sys.path.insert(0, str(ROOT))

from fake_llm_server import FakeLLMServer  # noqa: E402

from wayfinder_jax.highlevel.concurrency import query_many  # noqa: E402
from wayfinder_jax.highlevel.ollama import OllamaClient  # noqa: E402
from wayfinder_jax.highlevel.openai_compat import OpenAIClient  # noqa: E402

MODEL = "gemma3:27b"


def state_map_png(size: int = 896, seed: int = 0) -> bytes:
    """Flat-coloured blocks like a drawn state map (grey unknown, black free, white
    obstacles, a few markers) plus speckle, so the PNG is larger than a real one."""
    rng = np.random.default_rng(seed)
    img = np.full((size, size, 3), 128, np.uint8)
    img[size // 8: 7 * size // 8, size // 8: 7 * size // 8] = 0
    for _ in range(40):
        x, y = rng.integers(0, size - 60, 2)
        w, h = rng.integers(8, 60, 2)
        img[y:y + h, x:x + w] = 255
    img[400:416, 400:416] = (0, 0, 139)
    img[600:620, 300:320] = (255, 255, 0)
    speckle = rng.random((size, size)) < 0.03  # ray-tracing noise: pessimistic PNG size
    img[speckle] = 255 - img[speckle]
    buf = io.BytesIO()
    Image.fromarray(img, "RGB").save(buf, format="PNG")
    return buf.getvalue()


def median_ms(fn, n: int) -> float:
    fn()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def bench_overhead(n: int) -> dict:
    png = state_map_png()
    prompt = "You are the supervisor for a robot. " * 40
    with FakeLLMServer() as srv:
        ollama = OllamaClient(srv.url, MODEL, max_retries=0)
        openai = OpenAIClient(srv.url, MODEL, max_retries=0)
        body = json.dumps(ollama.payload(prompt, png)).encode()
        session = requests.Session()
        session.trust_env = False
        url = srv.url + "/api/chat"
        headers = {"Content-Type": "application/json"}

        def raw():
            r = session.post(url, data=body, headers=headers, timeout=(5, 30))
            r.raise_for_status()
            return r.content

        base = median_ms(raw, n)
        ours = median_ms(lambda: ollama.query(prompt, png), n)
        ours_oa = median_ms(lambda: openai.query(prompt, png), n)
        assert srv.problems == [], srv.problems
    print(f"png {len(png) / 1024:.1f} KiB, {n} queries each")
    print(f"bare requests.post (pre-encoded)  {base:7.3f} ms")
    print(f"OllamaClient.query                 {ours:7.3f} ms  ratio {ours / base:.2f}  "
          f"(target <= 5 ms)")
    print(f"OpenAIClient.query                 {ours_oa:7.3f} ms  ratio {ours_oa / base:.2f}")
    return {"metric": "ollama_client_ms_per_query", "value": round(ours, 3), "unit": "ms",
            "baseline": round(base, 3), "ratio": round(ours / base, 3)}


def bench_query_many(n_req: int, in_flight: int, delay_s: float) -> dict:
    with FakeLLMServer(delay_s=delay_s) as srv:
        client = OllamaClient(srv.url, MODEL, max_retries=0)
        reqs = [(f"prompt {i}", None) for i in range(n_req)]
        query_many(client, reqs[:in_flight], in_flight)  # warm connections
        t0 = time.perf_counter()
        seq = query_many(client, reqs[:8], 1)
        seq_s = (time.perf_counter() - t0) * n_req / 8
        t0 = time.perf_counter()
        out = query_many(client, reqs, in_flight)
        par_s = time.perf_counter() - t0
        assert srv.peak_in_flight <= in_flight
    assert all(not isinstance(r, Exception) for r in out + seq)
    ideal = n_req / in_flight * delay_s
    print(f"query_many {n_req} requests, {in_flight} in flight, server {delay_s * 1e3:.0f} ms:"
          f" {par_s:.3f} s (ideal {ideal:.2f} s, target <= 1.2 s); sequential "
          f"{seq_s:.2f} s; speedup {seq_s / par_s:.2f}x")
    return {"metric": f"query_many_{n_req}x{in_flight}_s", "value": round(par_s, 4),
            "unit": "s", "baseline": round(seq_s, 4), "ratio": round(par_s / seq_s, 4)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (< 60 s)")
    ap.add_argument("--metric", choices=("overhead", "query_many"), default="overhead",
                    help="which result the final JSON line reports")
    args = ap.parse_args(argv)
    overhead = bench_overhead(100 if args.quick else 1000)
    many = bench_query_many(64, 8, 0.1)
    print(json.dumps(overhead if args.metric == "overhead" else many))
    return 0


if __name__ == "__main__":
    sys.exit(main())
