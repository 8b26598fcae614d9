"""wayfinder-jax: a pure-JAX reference implementation of WayFinder (IROS 2026).

The names below are imported on first use (PEP 562), so `import wayfinder_jax.base.config` or
`wayfinder --help` does not pay for jax, flax, optax and the clients.
"""

from __future__ import annotations

from wayfinder_jax._fork import install as _install_fork_hook
from wayfinder_jax._gymnax_hook import install as _install_gymnax_hook
from wayfinder_jax._lazy import lazy_exports

_EXPORTS = {  # public name -> the module that defines it
    "Policy": "wayfinder_jax.agent",
    "QNetwork": "wayfinder_jax.agent",
    "TrainConfig": "wayfinder_jax.agent",
    "TrainingRun": "wayfinder_jax.experiments.runner",
    "act": "wayfinder_jax.agent",
    "evaluate_records": "wayfinder_jax.closedloop.evaluate",
    "load_policy": "wayfinder_jax.agent",
    "make_train": "wayfinder_jax.agent",
    "save_policy": "wayfinder_jax.agent",
    "LoopAborted": "wayfinder_jax.closedloop.driver",
    "run_wayfinder": "wayfinder_jax.closedloop.driver",
    "EvalOptions": "wayfinder_jax.experiments.eval_options",
    "run_eval": "wayfinder_jax.experiments.evaluation",
    "run_low_level": "wayfinder_jax.experiments.evaluation",
    "summarize_run": "wayfinder_jax.closedloop.metrics",
    "EpisodeRecord": "wayfinder_jax.closedloop.records",
    "QueryRecord": "wayfinder_jax.closedloop.records",
    "WayFinderConfig": "wayfinder_jax.closedloop.settings",
    "Camera": "wayfinder_jax.base.config",
    "PRESETS": "wayfinder_jax.base.config",
    "Preset": "wayfinder_jax.base.config",
    "EnvParams": "wayfinder_jax.envs.env",
    "EnvState": "wayfinder_jax.envs.env",
    "Observation": "wayfinder_jax.envs.env",
    "WayFinderEnv": "wayfinder_jax.envs.env",
    "LayoutStack": "wayfinder_jax.envs.layouts",
    "stack_layouts": "wayfinder_jax.envs.layouts",
    "query_many": "wayfinder_jax.highlevel.concurrency",
    "LLMError": "wayfinder_jax.highlevel.llm",
    "LLMResponse": "wayfinder_jax.highlevel.llm",
    "QueryContext": "wayfinder_jax.highlevel.llm",
    "OllamaClient": "wayfinder_jax.highlevel.ollama",
    "OpenAIClient": "wayfinder_jax.highlevel.openai_compat",
    "Rejection": "wayfinder_jax.highlevel.parser",
    "WaypointParseError": "wayfinder_jax.highlevel.parser",
    "parse_waypoint": "wayfinder_jax.highlevel.parser",
    "validate_waypoint": "wayfinder_jax.highlevel.parser",
    "PlannerClient": "wayfinder_jax.highlevel.planner",
    "ABLATIONS": "wayfinder_jax.highlevel.prompt",
    "Ablation": "wayfinder_jax.highlevel.prompt",
    "build_prompt": "wayfinder_jax.highlevel.prompt",
    "build_query": "wayfinder_jax.highlevel.prompt",
    "empty_map": "wayfinder_jax.highlevel.raytrace",
    "ground_truth_map": "wayfinder_jax.highlevel.raytrace",
    "raytrace_grid_update": "wayfinder_jax.highlevel.raytrace",
    "raytrace_update": "wayfinder_jax.highlevel.raytrace",
    "MissingRecording": "wayfinder_jax.highlevel.recording",
    "RecordingClient": "wayfinder_jax.highlevel.recording",
    "ReplayClient": "wayfinder_jax.highlevel.recording",
    "render_state_map": "wayfinder_jax.highlevel.statemap",
    "StallWindow": "wayfinder_jax.highlevel.trigger",
    "stall_progress": "wayfinder_jax.highlevel.trigger",
    "stall_trigger": "wayfinder_jax.highlevel.trigger",
    "load_paths": "wayfinder_jax.paths.committed",
    "make_paths": "wayfinder_jax.paths.generate",
    "PathSet": "wayfinder_jax.paths.pathset",
    "sample_path": "wayfinder_jax.paths.pathset",
    "PathRecords": "wayfinder_jax.paths.records",
    "Grid": "wayfinder_jax.world.grid",
    "Region": "wayfinder_jax.world.grid",
    "load_grid": "wayfinder_jax.world.grid",
    "Map": "wayfinder_jax.world.maps",
    "load_map": "wayfinder_jax.world.maps",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)


_install_fork_hook()
_install_gymnax_hook()
