"""Registers one gymnax id per reference map, `WayFinder-<map>` (the `cpu` preset).

    import gymnax, wayfinder_jax.gymnax          # `import wayfinder_jax` also registers
    env, params = gymnax.make("WayFinder-mini")  # or make(..., obs_mode="flat")

`make` builds the map's cache once (into the user cache dir) and a path set of the whole map
(split `all`, `per_level` paths per level); `reset` draws from it as `WayFinderEnv.reset`.
"""

from __future__ import annotations

import functools

import gymnax

from wayfinder_jax.env import WayFinderEnv
from wayfinder_jax.paths import make_paths
from wayfinder_jax.world.grid import load_grid
from wayfinder_jax.world.maps import reference_names

MINI_LEVELS = range(2, 7)
LEVELS = range(2, 17)


def make_wayfinder(map_name: str, *, preset: str = "cpu", obs_mode: str = "structured",
                   depth_dtype: str = "uint8", per_level: int = 10, levels=None,
                   seed: int = 0, **constants) -> WayFinderEnv:
    """The env of a reference map holding its default params (levels: 2-6 on `mini`,
    else 2-16)."""
    grid = load_grid(map_name, preset)
    levels = (MINI_LEVELS if map_name == "mini" else LEVELS) if levels is None else levels
    records = make_paths(map_name, "all", per_level, levels=levels, seed=seed,
                         show_progress=False)
    return WayFinderEnv.from_grid(grid, records.to_pathset(grid), obs_mode=obs_mode,
                                  depth_dtype=depth_dtype, name=f"WayFinder-{map_name}",
                                  **constants)


def register_all() -> list[str]:
    """Register `WayFinder-<map>` for every reference map not yet registered; the ids."""
    ids = []
    for name in reference_names():
        env_id = f"WayFinder-{name}"
        if env_id not in gymnax.registered_envs:
            gymnax.register(env_id, functools.partial(make_wayfinder, name))
        ids.append(env_id)
    return ids


ENV_IDS = register_all()
