"""`blocks` (AirSim Blocks): "sparse simple geometric obstacles and wide line-of-sight".

A flat plain with an open start pad, scattered with solids of many sizes: boxes (many
rotated off the grid axes, some stacked), cylinders, spheres resting on the ground, upright
and inverted cones, floating blocks, and rows of pillars. The curved solids have per-cell
intervals that follow their cross-section, so a sphere's bulge or an inverted cone's rim can
be flown under while its core blocks, and thin rims float inside the 2-6 m flight band.
"""

from __future__ import annotations

import numpy as np

from wayfinder_jax.world.canvas import Canvas
from wayfinder_jax.world.canvas import quantize as _q
from wayfinder_jax.world.maps import TERRAIN_GROUND, TERRAIN_ROAD

SHAPES = ("box", "rotated_box", "stack", "cylinder", "sphere", "cone", "inverted_cone",
          "floating_block", "pillars", "slab")
SHAPE_WEIGHTS = (0.14, 0.22, 0.08, 0.1, 0.1, 0.08, 0.06, 0.08, 0.06, 0.08)


def _free_spot(c: Canvas, rng, radius: float, gap: float, taken: np.ndarray, tries: int = 40):
    """A centre whose disk of `radius + gap` touches nothing drawn yet (or None)."""
    for _ in range(tries):
        cx, cy = rng.uniform(radius + 4, c.nx - radius - 4), rng.uniform(radius + 4,
                                                                          c.ny - radius - 4)
        if not (taken & c.disk(cx, cy, radius + gap)).any():
            return cx, cy
    return None


def _sphere(c: Canvas, cx, cy, r: float, z: float) -> np.ndarray:
    """A sphere of radius `r` centred `z` m up: per-cell interval [z - s, z + s]."""
    dx, dy = c.offsets(cx, cy)
    s = np.sqrt(np.maximum(r * r - dx * dx - dy * dy, 0.0))
    mask = (dx * dx + dy * dy) <= r * r
    lo, hi = _q(np.maximum(z - s, 0.0)), _q(z + s)
    ground = mask & (lo <= 0.0)
    c.solid_field(ground, hi)
    c.floating_field(mask & ~ground, lo, hi)
    return mask


def _cone(c: Canvas, cx, cy, r: float, h: float, inverted: bool) -> np.ndarray:
    """Upright: [0, h (1 - d / r)]; inverted (standing on its apex): [h d / r, h]."""
    dx, dy = c.offsets(cx, cy)
    d = np.hypot(dx, dy)
    mask = d <= r
    if inverted:
        lo = _q(h * d / r)
        stem = mask & (lo <= 0.5)
        c.solid_field(stem, np.float32(h))
        c.floating_field(mask & ~stem, lo, np.float32(h))
    else:
        c.solid_field(mask, _q(h * (1 - d / r)))
    return mask


def _draw(c: Canvas, rng, shape: str, cx, cy, size: float) -> np.ndarray:
    """Draw one solid of about `size` metres across at (cx, cy); returns its footprint."""
    half = size / 2
    angle = float(rng.uniform(0, np.pi))
    if shape in ("box", "rotated_box", "stack"):
        a = 0.0 if shape == "box" else angle
        hu, hv = half, half * rng.uniform(0.3, 1.0)
        mask = c.box(cx, cy, hu, hv, a)
        c.solid(mask, _q(rng.uniform(4, 30)))
        if shape == "stack":  # a smaller, turned box on top, overhanging one side
            top = c.box(cx + rng.uniform(-hu, hu) / 2, cy + rng.uniform(-hv, hv) / 2,
                        hu * rng.uniform(0.5, 0.9), hv * rng.uniform(0.5, 1.2), angle + 0.6)
            lo = float(c.h0[mask].max())
            c.floating(top & ~mask, lo, lo + _q(rng.uniform(3, 12)))
            c.solid(top & mask, lo + _q(rng.uniform(3, 12)))
            mask = mask | top
        return mask
    if shape == "cylinder":
        mask = c.disk(cx, cy, half)
        c.solid(mask, _q(rng.uniform(4, 35)))
        return mask
    if shape == "sphere":  # resting on the ground or on a short plinth
        return _sphere(c, cx, cy, half, half + float(rng.choice([0.0, 0.0, 2.0])))
    if shape in ("cone", "inverted_cone"):
        return _cone(c, cx, cy, half, _q(rng.uniform(8, 24)), shape == "inverted_cone")
    if shape == "floating_block":  # hovering inside or just above the flight band
        mask = c.box(cx, cy, half, half * rng.uniform(0.4, 1.0), angle)
        lo = _q(rng.choice([rng.uniform(2.5, 5.0), rng.uniform(6.5, 9.0)]))
        c.floating(mask, lo, lo + _q(rng.uniform(2, 8)))
        return mask
    if shape == "pillars":  # a straight row of thin columns with flyable gaps
        n = int(rng.integers(4, 9))
        spacing = rng.uniform(3.5, 6.0)
        ux, uy = np.cos(angle), np.sin(angle)
        mask = np.zeros((c.nx, c.ny), bool)
        h = _q(rng.uniform(6, 16))
        for k in range(n):
            t = (k - (n - 1) / 2) * spacing
            post = c.disk(cx + t * ux, cy + t * uy, rng.uniform(0.6, 1.3))
            c.solid(post, h)
            mask |= post
        return mask | c.box(cx, cy, (n - 1) * spacing / 2 + 1, 1.5, angle)
    # a low slab below the flight band, seen by the camera but flown over
    mask = c.box(cx, cy, half, half * rng.uniform(0.3, 1.0), angle)
    c.solid(mask, _q(rng.uniform(0.5, 1.8)))
    return mask


def generate(rng: np.random.Generator, nx: int, ny: int) -> Canvas:
    c = Canvas(nx, ny, TERRAIN_GROUND)
    cx, cy = nx / 2, ny / 2
    taken = c.disk(cx, cy, 16)  # open start pad in the middle, as in AirSim's Blocks
    c.paint(c.disk(cx, cy, 11), TERRAIN_ROAD)
    p = np.asarray(SHAPE_WEIGHTS) / np.sum(SHAPE_WEIGHTS)
    for _ in range(260):
        shape = SHAPES[int(rng.choice(len(SHAPES), p=p))]
        size = float(rng.choice([rng.uniform(3, 8), rng.uniform(8, 22), rng.uniform(22, 48)],
                                p=[0.35, 0.45, 0.2]))
        at = _free_spot(c, rng, size * 0.75, rng.uniform(6, 14), taken)
        if at is None:
            continue
        taken |= _draw(c, rng, shape, at[0], at[1], size)
    return c
