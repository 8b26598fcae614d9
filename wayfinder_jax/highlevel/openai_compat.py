"""OpenAI-compatible chat completions (vLLM, llama.cpp server, Ollama's /v1)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable

from wayfinder_jax.highlevel.http_common import (
    MAX_RESPONSE_BYTES,
    JSONTransport,
    RetryPolicy,
    answering_model,
    encode_image,
    redact_url,
    server_id,
    text_field,
    token_count,
    url_secrets,
)
from wayfinder_jax.highlevel.llm import (
    API_KEY_ENV,
    QUERY_TIMEOUT_S,
    LLMBadResponse,
    LLMCutOff,
    LLMHTTPError,
    LLMResponse,
    QueryContext,
)


class OpenAIClient:
    """`POST {base}/v1/chat/completions` with a text part and an `image_url` data-URI
    part; temperature 0, seed and the token limit always sent (servers' defaults differ).
    The API key comes from `api_key` or the environment variable `api_key_env`; it is only
    ever put in the `Authorization` header, never in reprs, errors or recordings, and
    scrubbed from whatever the server sends back (an echoed key becomes `***`).
    `finish_reason == "length"` raises `LLMCutOff`, a reply naming another model
    `LLMWrongModel`. `base_url` may end in `/v1` or not."""

    backend = "openai"

    def __init__(self, base_url: str = "http://127.0.0.1:8000",
                 model: str = "google/gemma-3-27b-it", *, api_key: str | None = None,
                 api_key_env: str = API_KEY_ENV, timeout_s: float = QUERY_TIMEOUT_S,
                 connect_timeout_s: float = 5.0, max_retries: int = 3,
                 backoff_s: float = 0.5, backoff_max_s: float = 8.0,
                 retry_after_max_s: float = 30.0, seed: int = 777,
                 max_tokens: int | None = 512, token_param: str = "max_tokens",
                 max_response_bytes: int = MAX_RESPONSE_BYTES,
                 sleep: Callable[[float], None] = time.sleep):
        base = base_url.rstrip("/")
        self._api_base = base if base.endswith("/v1") else base + "/v1"
        self.api_base = redact_url(self._api_base)  # what messages show (no password)
        self.base_url = redact_url(base)
        self.server_id = server_id(self._api_base)
        self.model = model
        self.seed, self.max_tokens, self.token_param = seed, max_tokens, token_param
        key = api_key if api_key is not None else os.environ.get(api_key_env)
        if key and any(ord(c) < 32 or ord(c) == 127 for c in key):
            source = "api_key=" if api_key is not None else f"${api_key_env}"
            raise ValueError(f"the API key from {source} holds control characters (a "
                             f"newline read from a file?); strip them and try again")
        self.has_api_key = bool(key)
        self.policy = RetryPolicy(max_retries=max_retries, backoff_s=backoff_s,
                                  backoff_max_s=backoff_max_s,
                                  retry_after_max_s=retry_after_max_s)
        headers = {"Authorization": f"Bearer {key}"} if key else {}
        self._http = JSONTransport(timeout_s=timeout_s, connect_timeout_s=connect_timeout_s,
                                   policy=self.policy, headers=headers,
                                   secrets=(*url_secrets(base), *([key] if key else [])),
                                   max_response_bytes=max_response_bytes, sleep=sleep)

    def __repr__(self) -> str:
        key = "set" if self.has_api_key else "none"
        return (f"OpenAIClient({self.api_base!r}, {self.model!r}, api_key={key}, "
                f"options={self.options()})")

    def options(self) -> dict:
        opts = {"temperature": 0, "seed": self.seed}
        if self.max_tokens is not None:
            opts[self.token_param] = self.max_tokens
        return opts

    def recording_options(self) -> dict:
        return {"backend": self.backend, **self.options()}

    def payload(self, prompt: str, image_png: bytes | None) -> dict:
        content: list[dict] = [{"type": "text", "text": prompt}]
        if image_png is not None:
            content.append({"type": "image_url", "image_url": {
                "url": "data:image/png;base64," + encode_image(image_png)}})
        return {"model": self.model, "messages": [{"role": "user", "content": content}],
                "stream": False, **self.options()}

    def query(self, prompt: str, image_png: bytes | None, *,
              context: QueryContext | None = None) -> LLMResponse:
        t0 = time.perf_counter()
        url = f"{self._api_base}/chat/completions"
        try:
            obj, retries = self._http.request_counted("POST", url,
                                                      self.payload(prompt, image_png))
        except LLMHTTPError as err:
            if err.status == 404:
                raise LLMHTTPError(404, err.body, f"model {self.model!r} or endpoint not "
                                   f"found at {self.api_base}: {err}") from err
            raise
        latency = time.perf_counter() - t0
        choices = obj.get("choices")
        if not isinstance(choices, list) or not choices or not isinstance(choices[0], dict):
            raise LLMBadResponse(f"reply from {url} has no choices: {str(obj)[:200]}")
        message = choices[0].get("message")
        if not isinstance(message, dict) or "content" not in message:
            raise LLMBadResponse(f"reply from {url} has no choices[0].message.content")
        text = _text_of(message["content"])
        usage = obj.get("usage") if isinstance(obj.get("usage"), dict) else {}
        resp = LLMResponse(
            text=text, model=answering_model(obj, self.model, self.base_url),
            latency_s=latency,
            prompt_tokens=token_count(usage.get("prompt_tokens")),
            completion_tokens=token_count(usage.get("completion_tokens")),
            finish_reason=text_field(choices[0].get("finish_reason")), raw=obj,
            server=self.base_url, retries=retries)
        if resp.finish_reason == "length":
            raise LLMCutOff(resp)
        return resp

    def check(self) -> dict:
        """`GET {base}/v1/models`; raise `LLMHTTPError` (404) when the model is not served.
        Vision cannot be read from this endpoint (`vision: None`); the CLI's image query
        settles it."""
        url = f"{self._api_base}/models"
        obj = self._http.request("GET", url)
        data = obj.get("data") if isinstance(obj.get("data"), list) else []
        ids = [str(m.get("id")) for m in data if isinstance(m, dict)]
        if self.model not in ids:
            raise LLMHTTPError(404, str(ids)[:2000], f"model {self.model!r} is not served at "
                               f"{self.api_base} (served: {', '.join(ids) or 'none'})")
        entry = next(m for m in data if isinstance(m, dict) and m.get("id") == self.model)
        ctx = entry.get("max_model_len") or entry.get("context_length")
        return {"backend": self.backend, "url": self.api_base, "model": self.model,
                "capabilities": None, "vision": None, "owned_by": entry.get("owned_by"),
                "context_length": ctx}


def _text_of(content) -> str:
    if content is None:
        return ""
    if isinstance(content, str):
        return content
    if isinstance(content, list):
        texts = [p.get("text", "") for p in content if isinstance(p, dict)]
        bad = next((t for t in texts if not isinstance(t, str)), None)
        if bad is not None:
            raise LLMBadResponse(f"a message.content part holds text of type "
                                 f"{type(bad).__name__}, not a string")
        return "".join(texts)
    raise LLMBadResponse(f"unexpected message.content type {type(content).__name__}")
