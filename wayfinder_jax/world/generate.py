"""Deterministic procedural generators for the reference maps, one scene module each.

Each map is drawn from `np.random.default_rng(seed)` only (no global RNG), with vectorized
NumPy over slices and per-object masks (no per-cell Python loops), on a `canvas.Canvas`.
The scenes share drawing primitives only: `scenes/neighborhood.py` (the training map),
`scenes/blocks.py`, `scenes/city.py` and `scenes/coastline.py` each have their own shape
vocabulary, built from the paper's descriptions of its AirSim worlds (docs/maps.md).

`write_reference_maps()` regenerates `reference_maps/*.npz`, `manifest.json`, the top-view
PNGs in `docs/maps/` and a strip of depth images per map (`docs/maps/<name>_depth.png`).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from wayfinder_jax.base.config import FLIGHT_BAND_M
from wayfinder_jax.world.canvas import Canvas, label_components
from wayfinder_jax.world.maps import MANIFEST, REFERENCE_DIR, Map, check_writable, save_map
from wayfinder_jax.world.scenes import blocks, city, coastline, mini, neighborhood

__all__ = ["GENERATOR_VERSION", "REFERENCE_SPECS", "generate_map", "label_components",
           "low_obstacle_cells", "overhang_cells", "write_reference_maps"]

GENERATOR_VERSION = "2.0.0"
"""Bump whenever any generator's output changes (the manifest records it)."""


PNG_DIR = Path(__file__).resolve().parents[2] / "docs" / "maps"

FULL = (481, 481)
FULL_ORIGIN = (-240, -240)

REFERENCE_SPECS: dict[str, dict] = {
    "mini": {"seed": 7, "size": (41, 41), "origin": (-20, -20)},
    "blocks": {"seed": 11, "size": FULL, "origin": FULL_ORIGIN},
    "neighborhood": {"seed": 23, "size": FULL, "origin": FULL_ORIGIN},
    "city": {"seed": 37, "size": FULL, "origin": FULL_ORIGIN},
    "coastline": {"seed": 41, "size": FULL, "origin": FULL_ORIGIN},
    "neighborhood-s24": {"seed": 24, "size": FULL, "origin": FULL_ORIGIN,
                         "generator": "neighborhood", "role": "reporting layout"},
    **{f"neighborhood-s{seed}": {"seed": seed, "size": FULL, "origin": FULL_ORIGIN,
                                 "generator": "neighborhood", "role": "training layout"}
       for seed in (101, 102, 103, 105, 106, 107, 108)},
    "neighborhood-s104": {"seed": 104, "size": FULL, "origin": FULL_ORIGIN,
                          "generator": "neighborhood", "role": "validation layout"},
}
"""name -> seed, size (NX, NY) and origin (world x, y of cell [0, 0]); `generator` when the
map is another layout of a generator named otherwise, and its `role` (issue 29):
"reporting layout" for a layout of the training world that is only ever flown to report
(never trained on, never used for a choice), "training layout" for one a trainer may learn on
whole (`wayfinder train --layouts K`), "validation layout" for one held out to validate such
a trainer on."""



_GENERATORS: dict[str, Callable[[np.random.Generator, int, int], Canvas]] = {
    "mini": mini.generate,
    "blocks": blocks.generate,
    "neighborhood": neighborhood.generate,
    "city": city.generate,
    "coastline": coastline.generate,
}


def generate_map(name: str, seed: int | None = None) -> Map:
    """Generate the reference map `name` (seed defaults to its `REFERENCE_SPECS` seed)."""
    if name not in REFERENCE_SPECS:
        raise ValueError(f"no generator for map {name!r}; choose one of {sorted(REFERENCE_SPECS)}")
    spec = REFERENCE_SPECS[name]
    seed = spec["seed"] if seed is None else int(seed)
    nx, ny = spec["size"]
    canvas = _GENERATORS[spec.get("generator", name)](np.random.default_rng(seed), nx, ny)
    return canvas.to_map(name, spec["origin"])


def overhang_cells(m: Map) -> np.ndarray:
    """bool (NX, NY): a non-empty interval above the flight band, cell not blocked."""
    return ((m.hi > m.lo) & (m.lo >= FLIGHT_BAND_M[1])).any(-1) & ~m.blocked()


def low_obstacle_cells(m: Map) -> np.ndarray:
    """bool (NX, NY): a non-empty interval below the flight band, cell not blocked."""
    return ((m.hi > m.lo) & (m.hi <= FLIGHT_BAND_M[0])).any(-1) & ~m.blocked()


def depth_examples(m: Map, count: int = 6, candidates: int = 256, seed: int = 0) -> np.ndarray:
    """uint8 `(count, H, W)` `cpu`-preset depth images at free poses of `m`: of `candidates`
    random (cell, heading) poses, the `count` whose depths spread widest (standard deviation
    of log depth), in pose order (a look at what the low level sees there)."""
    from wayfinder_jax.base.config import get_preset
    from wayfinder_jax.world.render import make_scene, render_batch

    free = np.argwhere(~m.blocked())
    rng = np.random.default_rng(seed)
    pick = free[rng.choice(len(free), candidates, replace=len(free) < candidates)]
    heading = rng.integers(0, 4, candidates)
    scene = make_scene(m, get_preset("cpu").camera)
    images = np.asarray(render_batch(scene, pick[:, 0], pick[:, 1], heading))
    spread = np.log(images.astype(np.float64)).std(axis=(1, 2))
    best = np.sort(np.argsort(-spread, kind="stable")[:count])
    return images[best]


def write_reference_maps(out_dir: str | Path = REFERENCE_DIR, png_dir: str | Path = PNG_DIR,
                         names: list[str] | None = None) -> dict:
    """Regenerate the reference maps into `out_dir` (+ manifest) and PNGs into `png_dir`.

    With `names`, only those maps are rewritten; other manifest entries are kept.
    Returns the manifest dict.
    """
    from wayfinder_jax.world.topview import depth_strip, render_top_view

    out_dir, png_dir = Path(out_dir), Path(png_dir)
    check_writable(out_dir, "wayfinder maps --generate")
    out_dir.mkdir(parents=True, exist_ok=True)
    png_dir.mkdir(parents=True, exist_ok=True)
    manifest_path = out_dir / MANIFEST
    entries = {}
    if names is not None and manifest_path.exists():
        entries = json.loads(manifest_path.read_text()).get("maps", {})
    for name in names or list(REFERENCE_SPECS):
        spec = REFERENCE_SPECS[name]
        m = generate_map(name)
        save_map(m, out_dir / f"{name}.npz")
        scale = max(1, 400 // max(m.shape))
        render_top_view(m, scale=scale).save(png_dir / f"{name}.png", optimize=True)
        depth_strip(depth_examples(m)).save(png_dir / f"{name}_depth.png", optimize=True)
        entries[name] = {
            "file": f"{name}.npz",
            "sha256": m.sha256(),
            "generator_version": GENERATOR_VERSION,
            "seed": spec["seed"],
            "size": [int(m.shape[0]), int(m.shape[1])],
            "origin": [int(m.origin[0]), int(m.origin[1])],
            "free_fraction": round(m.free_fraction(), 4),
            **({"generator": spec["generator"]} if "generator" in spec else {}),
            **({"role": spec["role"]} if "role" in spec else {}),
        }
    manifest = {"generator_version": GENERATOR_VERSION, "maps": dict(sorted(entries.items()))}
    manifest_path.write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest

