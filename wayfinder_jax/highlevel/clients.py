"""The high-level client an evaluation names: planner, ollama, openai or replay, wrapped for
recording with `record`.

    client = make_client(options)     # options: `experiments.eval_options.EvalOptions`

A live client's server is asked for the model before anything is flown (unless
`no_check`), so a wrong URL or model fails in a second, not after the low level has run.
"""

from __future__ import annotations

HIGH_LEVELS = ("none", "planner", "ollama", "openai", "replay")
DEFAULT_URLS = {"ollama": "http://127.0.0.1:11434", "openai": "http://127.0.0.1:8000"}
DEFAULT_MODELS = {"ollama": "gemma3:27b", "openai": "google/gemma-3-27b-it"}
POOL_RETRIES, POOL_BACKOFF_S = 1, 0.1
"""Retries of each server's own transport in a `ServerPool`, and its wait before one (one
server: the client's own 3 retries from 0.5 s)."""


def make_client(options):
    """The client of `options.high_level` (`urls`, `model`, `timeout`, `api_key_env`,
    `recording`, `record` and `no_check` as the eval options hold them). Several `urls`
    give a `ServerPool` over one client per server, each with
    `options.wayfinder.max_in_flight` queries in flight."""
    hl = options.high_level
    if hl == "planner":
        from wayfinder_jax.highlevel.planner import PlannerClient

        client = PlannerClient()
    elif hl in ("ollama", "openai"):
        urls = options.urls or (DEFAULT_URLS[hl],)
        # with several servers, the next server is the better retry: each retries once, soon
        retries = {} if len(urls) == 1 else {"max_retries": POOL_RETRIES,
                                             "backoff_s": POOL_BACKOFF_S}
        clients = [_live_client(options, url, **retries) for url in urls]
        if len(clients) == 1:
            client = clients[0]
        else:
            from wayfinder_jax.highlevel.servers import ServerPool

            client = ServerPool(clients, options.wayfinder.max_in_flight)
        if not options.no_check:
            for one in clients:
                check_server(one, hl)
    elif hl == "replay":
        from wayfinder_jax.highlevel.recording import ReplayClient

        client = ReplayClient(options.recording, model=options.model)
    else:
        raise ValueError(f"no client for --high-level {hl}")
    if options.record:
        from wayfinder_jax.highlevel.recording import RecordingClient

        client = RecordingClient(client, options.record)
    return client


def _live_client(options, url: str, **kw):
    hl, model = options.high_level, options.model or DEFAULT_MODELS[options.high_level]
    if hl == "ollama":
        from wayfinder_jax.highlevel.ollama import OllamaClient

        return OllamaClient(url, model, timeout_s=options.timeout, **kw)
    from wayfinder_jax.highlevel.openai_compat import OpenAIClient

    return OpenAIClient(url, model, api_key_env=options.api_key_env, timeout_s=options.timeout,
                        **kw)


def check_server(client, backend: str) -> None:
    """ValueError (one line, before any episode is flown) unless the server answers and
    serves the model with vision."""
    from wayfinder_jax.highlevel.llm import LLMError

    try:
        client.check()
    except LLMError as err:
        raise ValueError(f"the {backend} server is not ready ({client.base_url}: "
                         f"{type(err).__name__}: {err}); "
                         f"start it, fix --url / --model, or pass --no-check to go on "
                         f"without this check") from err
