"""Ollama's native chat API (`POST /api/chat`, `POST /api/show`)."""

from __future__ import annotations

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
    QUERY_TIMEOUT_S,
    LLMBadResponse,
    LLMCutOff,
    LLMHTTPError,
    LLMResponse,
    LLMUnsupported,
    QueryContext,
)


class OllamaClient:
    """A live Ollama server. One user message with the prompt and the PNG as bare base64
    in `images`; `stream: false`; `options` carries temperature 0, seed, num_ctx and
    num_predict (None leaves one to the server). `done_reason == "length"` raises
    `LLMCutOff`; a reply naming another model raises `LLMWrongModel`."""

    backend = "ollama"

    def __init__(self, base_url: str = "http://127.0.0.1:11434", model: str = "gemma3:27b", *,
                 timeout_s: float = QUERY_TIMEOUT_S, connect_timeout_s: float = 5.0,
                 max_retries: int = 3, backoff_s: float = 0.5, backoff_max_s: float = 8.0,
                 retry_after_max_s: float = 30.0, seed: int = 777,
                 num_ctx: int | None = 8192, num_predict: int | None = 512,
                 keep_alive: str | None = "5m", max_response_bytes: int = MAX_RESPONSE_BYTES,
                 sleep: Callable[[float], None] = time.sleep):
        self._base_url = base_url.rstrip("/")
        self.base_url = redact_url(self._base_url)  # what messages show (no password)
        self.server_id = server_id(self._base_url)
        self.model = model
        self.seed, self.num_ctx, self.num_predict = seed, num_ctx, num_predict
        self.keep_alive = keep_alive
        self.policy = RetryPolicy(max_retries=max_retries, backoff_s=backoff_s,
                                  backoff_max_s=backoff_max_s,
                                  retry_after_max_s=retry_after_max_s)
        self._http = JSONTransport(timeout_s=timeout_s, connect_timeout_s=connect_timeout_s,
                                   policy=self.policy, secrets=url_secrets(self._base_url),
                                   max_response_bytes=max_response_bytes, sleep=sleep)

    def __repr__(self) -> str:
        return f"OllamaClient({self.base_url!r}, {self.model!r}, options={self.options()})"

    def options(self) -> dict:
        opts = {"temperature": 0, "seed": self.seed, "num_ctx": self.num_ctx,
                "num_predict": self.num_predict}
        return {k: v for k, v in opts.items() if v is not None}

    def recording_options(self) -> dict:
        """What a recording key covers besides model, prompt and image."""
        return {"backend": self.backend, **self.options()}

    def payload(self, prompt: str, image_png: bytes | None) -> dict:
        message: dict = {"role": "user", "content": prompt}
        if image_png is not None:
            message["images"] = [encode_image(image_png)]
        body = {"model": self.model, "messages": [message], "stream": False,
                "options": self.options()}
        if self.keep_alive is not None:
            body["keep_alive"] = self.keep_alive
        return body

    def query(self, prompt: str, image_png: bytes | None, *,
              context: QueryContext | None = None) -> LLMResponse:
        t0 = time.perf_counter()
        url = f"{self._base_url}/api/chat"
        try:
            obj, retries = self._http.request_counted("POST", url,
                                                      self.payload(prompt, image_png))
        except LLMHTTPError as err:
            if err.status == 404:
                raise _not_found(err, self.model, self.base_url) from err
            raise
        latency = time.perf_counter() - t0
        message = obj.get("message")
        if not isinstance(message, dict) or not isinstance(message.get("content"), str):
            if "error" in obj:
                raise LLMBadResponse(f"error from {url}: {obj['error']}")
            raise LLMBadResponse(f"reply from {url} has no message.content: {str(obj)[:200]}")
        resp = LLMResponse(
            text=message["content"], model=answering_model(obj, self.model, self.base_url),
            latency_s=latency, prompt_tokens=token_count(obj.get("prompt_eval_count")),
            completion_tokens=token_count(obj.get("eval_count")),
            finish_reason=text_field(obj.get("done_reason")), raw=obj, server=self.base_url,
            retries=retries)
        if resp.finish_reason == "length":
            raise LLMCutOff(resp)
        return resp

    def check(self) -> dict:
        """Ask `/api/show`; raise `LLMHTTPError` (404) when the model is missing and
        `LLMUnsupported` when it lacks vision. Returns a summary of its capabilities."""
        url = f"{self._base_url}/api/show"
        try:
            obj = self._http.request("POST", url, {"model": self.model})
        except LLMHTTPError as err:
            if err.status == 404:
                raise _not_found(err, self.model, self.base_url) from err
            raise
        caps = obj.get("capabilities")
        details = obj.get("details") if isinstance(obj.get("details"), dict) else {}
        model_info = obj.get("model_info") if isinstance(obj.get("model_info"), dict) else {}
        if isinstance(caps, list):
            vision: bool | None = "vision" in caps
        elif obj.get("projector_info") or any("vision" in k for k in model_info):
            vision = True  # servers before `capabilities` existed
        else:
            vision = None
        ctx = next((v for k, v in model_info.items() if k.endswith(".context_length")), None)
        info = {"backend": self.backend, "url": self.base_url, "model": self.model,
                "capabilities": list(caps) if isinstance(caps, list) else None,
                "vision": vision, "family": details.get("family"),
                "parameter_size": details.get("parameter_size"),
                "quantization_level": details.get("quantization_level"),
                "context_length": ctx}
        if vision is False:
            raise LLMUnsupported(
                f"model {self.model!r} on {self.base_url} lacks vision (capabilities: "
                f"{', '.join(map(str, caps))}); the state map cannot be sent to it")
        return info


def _not_found(err: LLMHTTPError, model: str, base_url: str) -> LLMHTTPError:
    return LLMHTTPError(404, err.body, f"model {model!r} not found on {base_url} "
                        f"(pull it with `ollama pull {model}`): {err}")
