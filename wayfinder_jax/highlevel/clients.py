"""The high-level client an evaluation names: planner, ollama, openai or replay, wrapped for
recording with `record`.

    client = make_client(options)     # options: `closedloop.eval_options.EvalOptions`

A live client's server is asked for the model before anything is flown (unless
`no_check`), so a wrong URL or model fails in a second, not after the low level has run.
"""

from __future__ import annotations

HIGH_LEVELS = ("none", "planner", "ollama", "openai", "replay")
DEFAULT_URLS = {"ollama": "http://127.0.0.1:11434", "openai": "http://127.0.0.1:8000"}
DEFAULT_MODELS = {"ollama": "gemma3:27b", "openai": "google/gemma-3-27b-it"}


def make_client(options):
    """The client of `options.high_level` (`url`, `model`, `timeout`, `api_key_env`,
    `recording`, `record` and `no_check` as the eval options hold them)."""
    hl = options.high_level
    if hl == "planner":
        from wayfinder_jax.highlevel.planner import PlannerClient

        client = PlannerClient()
    elif hl == "ollama":
        from wayfinder_jax.highlevel.ollama import OllamaClient

        client = OllamaClient(options.url or DEFAULT_URLS[hl], options.model or DEFAULT_MODELS[hl],
                              timeout_s=options.timeout)
    elif hl == "openai":
        from wayfinder_jax.highlevel.openai_compat import OpenAIClient

        client = OpenAIClient(options.url or DEFAULT_URLS[hl], options.model or DEFAULT_MODELS[hl],
                              api_key_env=options.api_key_env, timeout_s=options.timeout)
    elif hl == "replay":
        from wayfinder_jax.highlevel.recording import ReplayClient

        client = ReplayClient(options.recording, model=options.model)
    else:
        raise ValueError(f"no client for --high-level {hl}")
    if hl in ("ollama", "openai") and not options.no_check:
        check_server(client, hl)
    if options.record:
        from wayfinder_jax.highlevel.recording import RecordingClient

        client = RecordingClient(client, options.record)
    return client


def check_server(client, backend: str) -> None:
    """ValueError (one line, before any episode is flown) unless the server answers and
    serves the model with vision."""
    from wayfinder_jax.highlevel.llm import LLMError

    try:
        client.check()
    except LLMError as err:
        raise ValueError(f"the {backend} server is not ready ({type(err).__name__}: {err}); "
                         f"start it, fix --url / --model, or pass --no-check to go on "
                         f"without this check") from err
