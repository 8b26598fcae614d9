"""Deterministic procedural generators for the reference maps.

Each map is drawn from `np.random.default_rng(seed)` only (no global RNG), with vectorized
NumPy over slices and per-object masks (no per-cell Python loops). Every map uses K = 2
interval slots per cell: slot 0 is solid from the ground (`[0, h]`), slot 1 an optional
floating interval (tree canopies, wires, walkways, bridge decks). After drawing, every free
pocket that is not 4-connected to the largest free region is filled solid, so the free space
of each map is one component.

`write_reference_maps()` regenerates `reference_maps/*.npz`, `manifest.json` and the top-view
PNGs in `docs/maps/`.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from wayfinder_jax.world.maps import (
    MANIFEST,
    REFERENCE_DIR,
    TERRAIN_GRASS,
    TERRAIN_GROUND,
    TERRAIN_ROAD,
    Map,
    blocked_cells,
    save_map,
)

GENERATOR_VERSION = "1.0.0"
"""Bump whenever any generator's output changes (the manifest records it)."""

PNG_DIR = Path(__file__).resolve().parents[2] / "docs" / "maps"

FULL = (481, 481)
FULL_ORIGIN = (-240, -240)

REFERENCE_SPECS: dict[str, dict] = {
    "mini": {"seed": 7, "size": (41, 41), "origin": (-20, -20)},
}
"""name -> seed, size (NX, NY) and origin (world x, y of cell [0, 0])."""


def _q(h, step: float = 0.5):
    """Quantize heights to `step` metres (keeps the arrays tidy and platform-stable)."""
    return np.round(np.asarray(h, np.float64) / step) * step


class Canvas:
    """Mutable drawing surface in cell indices `[ix, iy]`; `to_map()` freezes it."""

    def __init__(self, nx: int, ny: int, terrain: int = TERRAIN_GROUND):
        self.nx, self.ny = nx, ny
        self.h0 = np.zeros((nx, ny), np.float32)  # slot 0: solid [0, h0]
        self.lo1 = np.zeros((nx, ny), np.float32)  # slot 1: floating [lo1, hi1]
        self.hi1 = np.zeros((nx, ny), np.float32)
        self.terrain = np.full((nx, ny), terrain, np.uint8)

    # -- selections -------------------------------------------------------------------
    def rect(self, x0, y0, x1, y1) -> tuple[slice, slice]:
        """Slices for the half-open index box [x0, x1) x [y0, y1), clipped to the map."""
        x0, x1 = max(int(x0), 0), min(int(x1), self.nx)
        y0, y1 = max(int(y0), 0), min(int(y1), self.ny)
        return slice(x0, max(x0, x1)), slice(y0, max(y0, y1))

    def disk(self, cx, cy, r) -> np.ndarray:
        """bool (NX, NY) mask of cells whose centre lies within `r` of (cx, cy)."""
        mask = np.zeros((self.nx, self.ny), bool)
        sx, sy = self.rect(np.floor(cx - r), np.floor(cy - r), np.ceil(cx + r) + 1,
                           np.ceil(cy + r) + 1)
        ix = np.arange(sx.start, sx.stop)[:, None]
        iy = np.arange(sy.start, sy.stop)[None, :]
        mask[sx, sy] = (ix - cx) ** 2 + (iy - cy) ** 2 <= r * r
        return mask

    def segment(self, x0, y0, x1, y1, half_width: float = 0.5) -> np.ndarray:
        """bool mask of cells within `half_width` of the segment (x0, y0)-(x1, y1)."""
        mask = np.zeros((self.nx, self.ny), bool)
        pad = half_width + 1
        sx, sy = self.rect(np.floor(min(x0, x1) - pad), np.floor(min(y0, y1) - pad),
                           np.ceil(max(x0, x1) + pad) + 1, np.ceil(max(y0, y1) + pad) + 1)
        px = np.arange(sx.start, sx.stop, dtype=np.float64)[:, None]
        py = np.arange(sy.start, sy.stop, dtype=np.float64)[None, :]
        dx, dy = x1 - x0, y1 - y0
        t = np.clip(((px - x0) * dx + (py - y0) * dy) / max(dx * dx + dy * dy, 1e-9), 0, 1)
        mask[sx, sy] = (px - x0 - t * dx) ** 2 + (py - y0 - t * dy) ** 2 <= half_width ** 2
        return mask

    # -- drawing ----------------------------------------------------------------------
    def solid(self, sel, h) -> None:
        """Raise the solid column of the selected cells to at least `h` metres."""
        self.h0[sel] = np.maximum(self.h0[sel], np.float32(h))

    def clear(self, sel) -> None:
        """Remove everything (both slots) from the selected cells."""
        self.h0[sel] = 0
        self.lo1[sel] = 0
        self.hi1[sel] = 0

    def floating(self, sel, lo, hi) -> None:
        """Add a floating interval [lo, hi]; merged (union hull) with one already there."""
        lo, hi = np.float32(lo), np.float32(hi)
        occupied = self.hi1[sel] > self.lo1[sel]
        self.lo1[sel] = np.where(occupied, np.minimum(self.lo1[sel], lo), lo)
        self.hi1[sel] = np.where(occupied, np.maximum(self.hi1[sel], hi), hi)

    def paint(self, sel, terrain: int) -> None:
        self.terrain[sel] = terrain

    def tree(self, cx, cy, top, canopy_lo, canopy_r) -> None:
        """A trunk cell solid to `top` plus a canopy disk [canopy_lo, top] around it."""
        self.floating(self.disk(cx, cy, canopy_r), canopy_lo, top)
        self.solid((int(round(cx)), int(round(cy))), top)

    def is_empty(self, x0, y0, x1, y1) -> bool:
        sx, sy = self.rect(x0, y0, x1, y1)
        return not (self.h0[sx, sy].any() or self.hi1[sx, sy].any())

    # -- finishing --------------------------------------------------------------------
    def to_map(self, name: str, origin: tuple[int, int], fill_pockets: bool = True) -> Map:
        """Merge touching slots, fill disconnected free pockets, and freeze as a Map."""
        h0, lo1, hi1 = self.h0.copy(), self.lo1.copy(), self.hi1.copy()
        has1 = hi1 > lo1
        merge = has1 & (lo1 <= h0) & (h0 > 0)
        h0[merge] = np.maximum(h0[merge], hi1[merge])
        lo1[~has1 | merge] = 0
        hi1[~has1 | merge] = 0
        lo = np.stack([np.zeros_like(h0), lo1], -1).astype(np.float32)
        hi = np.stack([h0, hi1], -1).astype(np.float32)
        if fill_pockets:
            free = ~blocked_cells(lo, hi)
            labels = label_components(free)
            if labels.max() >= 0:
                counts = np.bincount(labels[free])
                pocket = free & (labels != np.argmax(counts))
                if pocket.any():
                    # Solid fill as tall as the tallest neighbouring obstacle (at least 6 m).
                    fill = np.maximum(_max_neighbour(hi[..., 0] * ~free), 6.0)
                    hi[..., 0] = np.where(pocket, np.maximum(hi[..., 0], fill), hi[..., 0])
                    lo[..., 1] = np.where(pocket, 0, lo[..., 1])
                    hi[..., 1] = np.where(pocket, 0, hi[..., 1])
        return Map(name, lo, hi, self.terrain.copy(), tuple(int(v) for v in origin))


def _max_neighbour(a: np.ndarray, passes: int = 8) -> np.ndarray:
    """Grey dilation (3x3 max) repeated `passes` times."""
    out = a
    for _ in range(passes):
        p = np.pad(out, 1, mode="edge")
        out = np.max([p[1:-1, 1:-1], p[:-2, 1:-1], p[2:, 1:-1], p[1:-1, :-2], p[1:-1, 2:]], 0)
    return out


def label_components(free: np.ndarray) -> np.ndarray:
    """4-connected component labels of `free` (bool (NX, NY)); -1 on blocked cells.

    Labels are the flat index of each component's first cell (min-label propagation with
    pointer jumping; vectorized). Relabelled to 0..n-1 in order of first appearance.
    """
    nx, ny = free.shape
    big = np.int64(nx * ny)
    lab = np.where(free, np.arange(nx * ny).reshape(nx, ny), big)
    while True:
        p = np.pad(lab, 1, constant_values=big)
        new = np.min([p[1:-1, 1:-1], p[:-2, 1:-1], p[2:, 1:-1], p[1:-1, :-2], p[1:-1, 2:]], 0)
        new = np.where(free, new, big)
        flat = new.ravel()
        for _ in range(4):  # pointer jumping: follow labels to their (smaller) labels
            flat = np.where(flat < big, np.concatenate([flat, [big]])[np.minimum(flat, big)],
                            big)
        new = np.minimum(new, flat.reshape(nx, ny))
        if np.array_equal(new, lab):
            break
        lab = new
    out = np.full((nx, ny), -1, np.int64)
    if free.any():
        _, inv = np.unique(lab[free], return_inverse=True)
        out[free] = inv
    return out


# ---------------------------------------------------------------------------------------
# mini: a hand-laid 41 x 41 test map (asymmetric; the seed only jitters nothing)
# ---------------------------------------------------------------------------------------
def _mini(rng: np.random.Generator, nx: int, ny: int) -> Canvas:
    del rng  # mini is hand-laid so tests can reason about exact cells
    c = Canvas(nx, ny, TERRAIN_GRASS)
    c.paint(c.rect(0, 14, nx, 18), TERRAIN_ROAD)  # an east-west road
    c.paint(c.rect(22, 0, 25, ny), TERRAIN_ROAD)  # a north-south road
    c.solid(c.rect(4, 27, 19, 28), 8.0)  # long east-west wall in the north-west
    # U-shaped dead end in the east, open to the west (traps a policy heading east)
    c.solid(c.rect(27, 21, 37, 22), 5.0)  # south arm
    c.solid(c.rect(27, 31, 37, 32), 5.0)  # north arm
    c.solid(c.rect(36, 21, 37, 32), 5.0)  # back wall
    c.solid(c.rect(7, 6, 12, 11), 12.0)  # tall block in the south-west
    c.solid(c.rect(28, 5, 36, 6), 3.0)  # L-shaped wall in the south-east
    c.solid(c.rect(35, 5, 36, 12), 3.0)
    # overhang: a footbridge deck [7, 8] m over the east-west road, one pillar at its west end
    c.floating(c.rect(13, 13, 16, 19), 7.0, 8.0)
    c.solid(c.rect(12, 13, 13, 14), 8.0)
    c.solid(c.rect(4, 34, 7, 37), 1.5)  # low obstacle (a parked car): visible, not blocking
    c.tree(6, 20, 10.0, 6.5, 2.0)  # one tree: trunk blocks, canopy [6.5, 10] does not
    return c


_GENERATORS: dict[str, Callable[[np.random.Generator, int, int], Canvas]] = {"mini": _mini}


def generate_map(name: str, seed: int | None = None) -> Map:
    """Generate the reference map `name` (seed defaults to its `REFERENCE_SPECS` seed)."""
    if name not in REFERENCE_SPECS:
        raise ValueError(f"no generator for map {name!r}; choose one of {sorted(REFERENCE_SPECS)}")
    spec = REFERENCE_SPECS[name]
    seed = spec["seed"] if seed is None else int(seed)
    nx, ny = spec["size"]
    canvas = _GENERATORS[name](np.random.default_rng(seed), nx, ny)
    return canvas.to_map(name, spec["origin"])


def overhang_cells(m: Map) -> np.ndarray:
    """bool (NX, NY): a non-empty interval above the flight band, cell not blocked."""
    return ((m.hi > m.lo) & (m.lo >= 6.0)).any(-1) & ~m.blocked()


def low_obstacle_cells(m: Map) -> np.ndarray:
    """bool (NX, NY): a non-empty interval below the flight band, cell not blocked."""
    return ((m.hi > m.lo) & (m.hi <= 2.0)).any(-1) & ~m.blocked()


def write_reference_maps(out_dir: str | Path = REFERENCE_DIR, png_dir: str | Path = PNG_DIR,
                         names: list[str] | None = None) -> dict:
    """Regenerate the reference maps into `out_dir` (+ manifest) and PNGs into `png_dir`.

    With `names`, only those maps are rewritten; other manifest entries are kept.
    Returns the manifest dict.
    """
    from wayfinder_jax.world.topview import render_top_view

    out_dir, png_dir = Path(out_dir), Path(png_dir)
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
        entries[name] = {
            "file": f"{name}.npz",
            "sha256": m.sha256(),
            "generator_version": GENERATOR_VERSION,
            "seed": spec["seed"],
            "size": [int(m.shape[0]), int(m.shape[1])],
            "origin": [int(m.origin[0]), int(m.origin[1])],
            "free_fraction": round(m.free_fraction(), 4),
        }
    manifest = {"generator_version": GENERATOR_VERSION, "maps": dict(sorted(entries.items()))}
    manifest_path.write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest
