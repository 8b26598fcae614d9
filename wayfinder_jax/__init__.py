"""wayfinder-jax: a pure-JAX reference implementation of WayFinder (IROS 2026)."""

from wayfinder_jax.config import PRESETS, Camera, Preset
from wayfinder_jax.env import EnvParams, EnvState, Observation, WayFinderEnv
from wayfinder_jax.highlevel.concurrency import query_many
from wayfinder_jax.highlevel.llm import LLMError, LLMResponse, QueryContext
from wayfinder_jax.highlevel.ollama import OllamaClient
from wayfinder_jax.highlevel.openai_compat import OpenAIClient
from wayfinder_jax.highlevel.planner import PlannerClient
from wayfinder_jax.highlevel.recording import MissingRecording, RecordingClient, ReplayClient
from wayfinder_jax.paths import PathRecords, PathSet, load_paths, make_paths, sample_path
from wayfinder_jax.world.grid import Grid, Region, load_grid
from wayfinder_jax.world.maps import Map, load_map

__all__ = [
    "PRESETS", "Camera", "EnvParams", "EnvState", "Grid", "LLMError", "LLMResponse", "Map",
    "MissingRecording", "Observation", "OllamaClient", "OpenAIClient", "PathRecords", "PathSet",
    "PlannerClient", "Preset", "QueryContext", "RecordingClient", "Region", "ReplayClient",
    "WayFinderEnv", "load_grid", "load_map", "load_paths", "make_paths", "query_many",
    "sample_path",
]
