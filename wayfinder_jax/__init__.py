"""wayfinder-jax: a pure-JAX reference implementation of WayFinder (IROS 2026)."""

from wayfinder_jax.config import PRESETS, Camera, Preset
from wayfinder_jax.world.maps import Map, load_map

__all__ = ["PRESETS", "Camera", "Map", "Preset", "load_map"]
