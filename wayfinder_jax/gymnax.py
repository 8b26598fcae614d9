"""Registers one gymnax id per reference map, `WayFinder-<map>` (the `cpu` preset).

    import gymnax, wayfinder_jax.gymnax          # `import wayfinder_jax` also registers
    env, params = gymnax.make("WayFinder-mini")  # or make(..., obs_mode="flat")

`make` is `WayFinderEnv.for_map`: the map's cache (built once, into the user cache dir) and a
whole-map path set (split `all`, `per_level` paths per level); `reset` draws from it.
"""

from __future__ import annotations

import functools

import gymnax

from wayfinder_jax.env import WayFinderEnv
from wayfinder_jax.world.maps import reference_names

make_wayfinder = WayFinderEnv.for_map
"""What `gymnax.make("WayFinder-<map>", **kwargs)` calls with the map's name."""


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
