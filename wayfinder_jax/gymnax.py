"""Registers one gymnax id per reference map, `WayFinder-<map>` (the `cpu` preset).

    import gymnax, wayfinder_jax.gymnax          # `import wayfinder_jax` also registers
    env, params = gymnax.make("WayFinder-mini")  # flat float32 arrays, like every gymnax env
    env, params = gymnax.make("WayFinder-mini", obs_mode="dict")        # {"depth", "vector"}
    env, params = gymnax.make("WayFinder-mini", obs_mode="structured")  # the `Observation`

`make` is `WayFinderEnv.for_map`: the map's cache (built once, into the user cache dir) and a
whole-map path set (split `all`, `per_level` paths per level); `reset` draws from it.
"""

from __future__ import annotations

import functools

import gymnax

from wayfinder_jax.envs.env import WayFinderEnv
from wayfinder_jax.world.maps import reference_names


def make_wayfinder(map_name: str, *, obs_mode: str = "flat", **kwargs) -> WayFinderEnv:
    """What `gymnax.make("WayFinder-<map>", **kwargs)` calls with the map's name:
    `WayFinderEnv.for_map`, flat observations unless `obs_mode` says otherwise."""
    return WayFinderEnv.for_map(map_name, obs_mode=obs_mode, **kwargs)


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
