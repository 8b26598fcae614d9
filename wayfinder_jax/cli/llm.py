"""`wayfinder llm check`: a live server's model capabilities and one image query's latency."""

from __future__ import annotations

import io
import json
import sys

from wayfinder_jax.cli.arg_types import http_url, seconds
from wayfinder_jax.highlevel.llm import API_KEY_ENV, QUERY_TIMEOUT_S


def register(sub) -> None:
    llm = sub.add_parser("llm", help="live MLLM server tools")
    llm_sub = llm.add_subparsers(dest="llm_command", required=True)
    p = llm_sub.add_parser("check", help="check a server's model and time one image query")
    p.add_argument("--backend", choices=("ollama", "openai"), required=True)
    p.add_argument("--url", type=http_url, required=True,
                   help="server base URL, e.g. http://127.0.0.1:11434")
    p.add_argument("--model", required=True, help="model name, e.g. gemma3:27b")
    p.add_argument("--timeout", type=seconds, default=QUERY_TIMEOUT_S,
                   help="wall-time limit of each query (connect, reply, retries), s")
    p.add_argument("--api-key-env", default=API_KEY_ENV,
                   help="environment variable holding the API key (openai backend)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_check)


def probe_image(size: int = 64) -> bytes:
    """A small opaque RGB PNG: black free space, a white wall, a blue robot square."""
    import numpy as np
    from PIL import Image

    img = np.zeros((size, size, 3), np.uint8)
    img[:, size // 2 - 2:size // 2 + 2] = 255
    img[size // 4 - 3:size // 4 + 3, size // 4 - 3:size // 4 + 3] = (0, 0, 139)
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")  # uint8 (H, W, 3): RGB
    return buf.getvalue()


PROBE_PROMPT = ("The image shows a white wall on black ground and a blue square. "
                "In one short sentence, where is the blue square relative to the wall?")


def make_client(args):
    if args.backend == "ollama":
        from wayfinder_jax.highlevel.ollama import OllamaClient

        return OllamaClient(args.url, args.model, timeout_s=args.timeout, max_retries=1,
                            num_predict=64)
    from wayfinder_jax.highlevel.openai_compat import OpenAIClient

    return OpenAIClient(args.url, args.model, api_key_env=args.api_key_env,
                        timeout_s=args.timeout, max_retries=1, max_tokens=64)


def _check(args) -> int:
    from wayfinder_jax.highlevel.llm import LLMCutOff, LLMError

    client = make_client(args)
    from wayfinder_jax.highlevel.http_common import redact_url

    out: dict = {"backend": args.backend, "url": redact_url(args.url), "model": args.model}
    try:
        out.update(client.check())
    except LLMError as err:
        out["ok"], out["error"] = False, f"{type(err).__name__}: {err}"
        return _report(args, out, 1)
    try:
        resp = client.query(PROBE_PROMPT, probe_image())
    except LLMCutOff as err:
        resp = err.response  # a probe answer cut at 64 tokens still times the server
    except LLMError as err:
        out["ok"], out["error"] = False, f"{type(err).__name__}: {err}"
        return _report(args, out, 1)
    out.update(ok=True, vision=True if out.get("vision") is None else out["vision"],
               latency_s=round(resp.latency_s, 3), prompt_tokens=resp.prompt_tokens,
               completion_tokens=resp.completion_tokens, finish_reason=resp.finish_reason,
               answer=resp.text.strip()[:200])
    return _report(args, out, 0)


def _report(args, out: dict, rc: int) -> int:
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            if v is not None:
                print(f"{k:18s} {v}")
    if rc:
        print(f"wayfinder llm check: {out.get('error')}", file=sys.stderr)
    return rc
