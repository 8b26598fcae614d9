"""wayfinder-jax: a pure-JAX reference implementation of WayFinder (IROS 2026)."""

from wayfinder_jax._gymnax_hook import install as _install_gymnax_hook
from wayfinder_jax.agent import (
    Policy,
    QNetwork,
    TrainConfig,
    act,
    evaluate_records,
    load_policy,
    make_train,
    save_policy,
)
from wayfinder_jax.closedloop.driver import LoopAborted, WayFinderConfig, run_wayfinder
from wayfinder_jax.closedloop.metrics import summarize_run
from wayfinder_jax.config import PRESETS, Camera, Preset
from wayfinder_jax.env import EnvParams, EnvState, Observation, WayFinderEnv
from wayfinder_jax.highlevel.concurrency import query_many
from wayfinder_jax.highlevel.llm import LLMError, LLMResponse, QueryContext
from wayfinder_jax.highlevel.ollama import OllamaClient
from wayfinder_jax.highlevel.openai_compat import OpenAIClient
from wayfinder_jax.highlevel.parser import (
    Rejection,
    WaypointParseError,
    parse_waypoint,
    validate_waypoint,
)
from wayfinder_jax.highlevel.planner import PlannerClient
from wayfinder_jax.highlevel.prompt import ABLATIONS, Ablation, build_prompt, build_query
from wayfinder_jax.highlevel.raytrace import empty_map, ground_truth_map, raytrace_update
from wayfinder_jax.highlevel.recording import MissingRecording, RecordingClient, ReplayClient
from wayfinder_jax.highlevel.statemap import render_state_map
from wayfinder_jax.highlevel.trigger import StallWindow, stall_progress, stall_trigger
from wayfinder_jax.paths import PathRecords, PathSet, load_paths, make_paths, sample_path
from wayfinder_jax.world.grid import Grid, Region, load_grid
from wayfinder_jax.world.maps import Map, load_map

_install_gymnax_hook()

__all__ = [
    "ABLATIONS", "PRESETS", "Ablation", "Camera", "EnvParams", "EnvState", "Grid", "LLMError",
    "LLMResponse", "Map", "MissingRecording", "Observation", "OllamaClient", "OpenAIClient",
    "PathRecords", "PathSet", "PlannerClient", "Preset", "QueryContext", "RecordingClient",
    "Region", "Rejection", "ReplayClient", "StallWindow", "WayFinderEnv", "WaypointParseError",
    "build_prompt", "build_query", "empty_map", "ground_truth_map", "load_grid", "load_map",
    "load_paths", "make_paths", "parse_waypoint", "query_many", "raytrace_update",
    "render_state_map", "sample_path", "stall_progress", "stall_trigger", "validate_waypoint",
    "Policy", "QNetwork", "TrainConfig", "act", "evaluate_records", "load_policy", "make_train",
    "save_policy", "LoopAborted", "WayFinderConfig", "run_wayfinder", "summarize_run",
]
