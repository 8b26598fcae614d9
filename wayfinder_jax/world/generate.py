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
    TERRAIN_SAND,
    TERRAIN_WATER,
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
    "blocks": {"seed": 11, "size": FULL, "origin": FULL_ORIGIN},
    "neighborhood": {"seed": 23, "size": FULL, "origin": FULL_ORIGIN},
    "city": {"seed": 37, "size": FULL, "origin": FULL_ORIGIN},
    "coastline": {"seed": 41, "size": FULL, "origin": FULL_ORIGIN},
}
"""name -> seed, size (NX, NY) and origin (world x, y of cell [0, 0])."""


TRANSPARENT = 255
"""Terrain value of a local canvas cell that `Canvas.paste` leaves unpainted."""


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

    def paste(self, local: Canvas, x0: int, y0: int, k: int = 0, skip=None) -> None:
        """Merge `local` rotated by `k` quarter turns (np.rot90) with its [0, 0] at (x0, y0).

        Solids take the max, floating intervals are united, terrain is copied where the
        local terrain is not `TRANSPARENT`; cells where the bool mask `skip` is set are kept.
        """
        h0, lo1, hi1, ter = (np.rot90(a, k) for a in (local.h0, local.lo1, local.hi1,
                                                        local.terrain))
        sx, sy = self.rect(x0, y0, x0 + h0.shape[0], y0 + h0.shape[1])
        cut = (slice(0, sx.stop - sx.start), slice(0, sy.stop - sy.start))
        h0, lo1, hi1, ter = h0[cut], lo1[cut], hi1[cut], ter[cut]
        keep = np.ones(h0.shape, bool) if skip is None else ~skip[sx, sy]
        self.h0[sx, sy] = np.where(keep, np.maximum(self.h0[sx, sy], h0), self.h0[sx, sy])
        has = keep & (hi1 > lo1)
        occupied = self.hi1[sx, sy] > self.lo1[sx, sy]
        glo, ghi = self.lo1[sx, sy], self.hi1[sx, sy]
        self.lo1[sx, sy] = np.where(has, np.where(occupied, np.minimum(glo, lo1), lo1), glo)
        self.hi1[sx, sy] = np.where(has, np.where(occupied, np.maximum(ghi, hi1), hi1), ghi)
        self.terrain[sx, sy] = np.where(keep & (ter != TRANSPARENT), ter, self.terrain[sx, sy])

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


# ---------------------------------------------------------------------------------------
# blocks: sparse geometric primitives on a flat plain (AirSim "Blocks")
# ---------------------------------------------------------------------------------------
def _place(c: Canvas, rng, w, h, gap, tries: int = 60, keep_out=None):
    """Random lower-left corner for a w x h footprint with `gap` free cells around it."""
    for _ in range(tries):
        x0 = int(rng.integers(gap, c.nx - w - gap))
        y0 = int(rng.integers(gap, c.ny - h - gap))
        if keep_out is not None and keep_out[x0:x0 + w, y0:y0 + h].any():
            continue
        if c.is_empty(x0 - gap, y0 - gap, x0 + w + gap, y0 + h + gap):
            return x0, y0
    return None


def _blocks(rng: np.random.Generator, nx: int, ny: int) -> Canvas:
    c = Canvas(nx, ny, TERRAIN_GROUND)
    cx, cy = nx // 2, ny // 2
    keep_out = c.disk(cx, cy, 18)  # open start pad in the middle, as in AirSim's Blocks
    c.paint(c.disk(cx, cy, 12), TERRAIN_ROAD)
    gap = 8
    for _ in range(85):  # boxes, some stacked
        w, h = (int(v) for v in rng.integers(6, 30, 2))
        at = _place(c, rng, w, h, gap, keep_out=keep_out)
        if at is None:
            continue
        x0, y0 = at
        c.solid(c.rect(x0, y0, x0 + w, y0 + h), _q(rng.uniform(3, 30)))
        if rng.random() < 0.3:  # a smaller box stacked on top
            iw, ih = max(2, w // 2), max(2, h // 2)
            ox, oy = x0 + int(rng.integers(0, w - iw + 1)), y0 + int(rng.integers(0, h - ih + 1))
            c.solid(c.rect(ox, oy, ox + iw, oy + ih), c.h0[x0, y0] + _q(rng.uniform(3, 15)))
    for _ in range(30):  # cylinders and spheres-as-cylinders
        r = float(rng.uniform(2.5, 9))
        d = int(np.ceil(2 * r)) + 1
        at = _place(c, rng, d, d, gap, keep_out=keep_out)
        if at is not None:
            c.solid(c.disk(at[0] + r, at[1] + r, r), _q(rng.uniform(4, 35)))
    for _ in range(14):  # staircases ("ramps"): the first steps are below the flight band
        n, step_w = int(rng.integers(4, 8)), int(rng.integers(2, 5))
        depth = int(rng.integers(6, 16))
        horizontal = bool(rng.random() < 0.5)
        w, h = (n * step_w, depth) if horizontal else (depth, n * step_w)
        at = _place(c, rng, w, h, gap, keep_out=keep_out)
        if at is None:
            continue
        x0, y0 = at
        rise = _q(rng.uniform(0.6, 1.2))
        reverse = bool(rng.random() < 0.5)
        for k in range(n):
            j = n - 1 - k if reverse else k
            if horizontal:
                sel = c.rect(x0 + j * step_w, y0, x0 + (j + 1) * step_w, y0 + h)
            else:
                sel = c.rect(x0, y0 + j * step_w, x0 + w, y0 + (j + 1) * step_w)
            c.solid(sel, rise * (k + 1))
    for _ in range(14):  # tables / arches: a slab above the flight band on four legs
        w, h = (int(v) for v in rng.integers(8, 22, 2))
        at = _place(c, rng, w, h, gap, keep_out=keep_out)
        if at is None:
            continue
        x0, y0 = at
        top_lo = _q(rng.uniform(6.5, 12))
        top_hi = top_lo + _q(rng.uniform(1, 3))
        c.floating(c.rect(x0, y0, x0 + w, y0 + h), top_lo, top_hi)
        for lx, ly in ((x0, y0), (x0 + w - 2, y0), (x0, y0 + h - 2), (x0 + w - 2, y0 + h - 2)):
            c.solid(c.rect(lx, ly, lx + 2, ly + 2), top_hi)
    for _ in range(30):  # low slabs and kerbs, visible but below the flight band
        w, h = (int(v) for v in rng.integers(3, 14, 2))
        at = _place(c, rng, w, h, 4, keep_out=keep_out)
        if at is not None:
            c.solid(c.rect(at[0], at[1], at[0] + w, at[1] + h), _q(rng.uniform(0.5, 1.8)))
    return c


# ---------------------------------------------------------------------------------------
# neighborhood: suburban streets, houses, yards, fences, trees, cars (AirSimNH; training map)
# ---------------------------------------------------------------------------------------
FRONT_TURNS = {"S": 0, "E": 1, "N": 2, "W": 3}
"""np.rot90 turns that put a local canvas's front edge (local v = 0) on that side."""


def _partition(rng, start: int, stop: int, n: int, road: int, jitter: float):
    """n block intervals [a, b) in [start, stop) separated by roads `road` cells wide."""
    total = stop - start - road * (n - 1)
    w = total / n + rng.uniform(-jitter, jitter, n)
    edges = np.round(np.cumsum(np.concatenate([[0.0], w * total / w.sum()]))).astype(int)
    return [(start + int(edges[i]) + road * i, start + int(edges[i + 1]) + road * i)
            for i in range(n)]


def _tree(c: Canvas, rng, x, y, scale: float = 1.0) -> None:
    top = _q(rng.uniform(9, 14) * scale)
    c.tree(x, y, top, _q(rng.uniform(6.5, 7.5)), float(rng.uniform(2, 4) * scale))


def _house_lot(rng, u_len: int, v_len: int) -> Canvas:
    """One lot, front (street side) at v = 0: house, driveway, U-shaped fenced yard, trees."""
    c = Canvas(u_len, v_len, TERRAIN_GRASS)
    fs, side = int(rng.integers(5, 9)), int(rng.integers(3, 5))
    hw = int(min(u_len - 2 * side, rng.integers(12, 21)))
    hd = int(min(v_len - fs - 8, rng.integers(13, 22)))
    if hw >= 5 and hd >= 5:
        hx0 = side + int(rng.integers(0, u_len - 2 * side - hw + 1))
        h = _q(rng.uniform(4, 9))
        c.solid(c.rect(hx0, fs, hx0 + hw, fs + hd), h)
        shape = rng.choice(3, p=[0.55, 0.3, 0.15])
        if shape == 1:  # L-shaped: a wing out into the back yard
            ww, wd = max(3, hw // 2), int(rng.integers(4, 8))
            wx0 = hx0 if rng.random() < 0.5 else hx0 + hw - ww
            c.solid(c.rect(wx0, fs + hd, wx0 + ww, min(fs + hd + wd, v_len - 4)), h)
        elif shape == 2 and hw >= 10:  # U-shaped house around a patio open to the back
            c.h0[c.rect(hx0 + 3, fs + hd // 2, hx0 + hw - 3, fs + hd)] = 0
        if h >= 7.5:  # eaves: roof overhang above the flight band
            ring = c.rect(hx0 - 1, fs - 1, hx0 + hw + 1, fs + hd + 1)
            eaves = c.h0[ring] == 0
            c.lo1[ring] = np.where(eaves, 6.5, c.lo1[ring])
            c.hi1[ring] = np.where(eaves, h, c.hi1[ring])
        left = rng.random() < 0.5
        dx = hx0 + (0 if left else hw - 3)
        if rng.random() < 0.7:  # attached garage on the driveway side, driveway in front of it
            gw = int(rng.integers(6, 9))
            gx0 = max(hx0 - gw, 1) if left else hx0 + hw
            gx1 = hx0 if left else min(hx0 + hw + gw, u_len - 1)
            if gx1 - gx0 >= 4:
                c.solid(c.rect(gx0, fs, gx1, fs + min(hd, 8)), _q(rng.uniform(3, 4.5)))
                dx = gx0 + 1
        c.paint(c.rect(dx, 0, dx + 3, fs), TERRAIN_GROUND)  # driveway
        if rng.random() < 0.5:
            c.solid(c.rect(dx, 1, dx + 2, min(fs, 5)), _q(rng.uniform(1.4, 1.8), 0.1))  # car
        c.solid(c.rect(max(dx - 1, 0), 0, max(dx, 1), 1), 1.2)  # mailbox
        back = fs + hd
    else:
        back = fs
    if rng.random() < 0.9:  # side and back fence: a yard open only towards the house
        fh = _q(rng.uniform(1.5, 2.5), 0.25)
        start = fs + int(rng.integers(0, max(hd, 1)))
        c.solid(c.rect(0, start, 1, v_len), fh)
        c.solid(c.rect(0, v_len - 1, u_len, v_len), fh)
        if rng.random() < 0.35:  # a tall hedge inside the back fence
            c.solid(c.rect(1, v_len - 3, u_len - int(rng.integers(0, 6)), v_len - 1),
                    _q(rng.uniform(2.5, 3.5)))
        if rng.random() < 0.25:  # a gate through the back fence
            gx = int(rng.integers(2, max(3, u_len - 3)))
            c.h0[gx:gx + 2, v_len - 1] = 0
    if rng.random() < 0.35:  # low front hedge
        hedge_end = int(rng.integers(3, max(4, u_len // 2)))
        c.solid(c.rect(1, 0, hedge_end, 1), _q(rng.uniform(0.8, 1.4)))
    for _ in range(int(rng.integers(0, 4))):
        if back + 3 < v_len - 3:
            _tree(c, rng, rng.uniform(2, u_len - 3), rng.uniform(back + 3, v_len - 3))
    if rng.random() < 0.5 and u_len > 12:  # shed in a back corner
        sw, sd = (int(v) for v in rng.integers(3, 7, 2))
        c.solid(c.rect(u_len - 3 - sw, v_len - 4 - sd, u_len - 3, v_len - 4),
                _q(rng.uniform(2.5, 3.5)))
    if rng.random() < 0.15 and v_len - back > 14:  # pool
        c.paint(c.rect(3, back + 3, min(u_len - 3, 11), back + 7), TERRAIN_WATER)
    return c


def _lot_row(c: Canvas, rng, x0, y0, x1, y1, front: str, skip) -> None:
    """Split the box into lots along its front and draw each facing `front`."""
    along = (x0, x1) if front in "SN" else (y0, y1)
    n = max(1, round((along[1] - along[0]) / rng.uniform(19, 25)))
    cuts = np.round(np.linspace(along[0], along[1], n + 1)).astype(int)
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        gx0, gy0, gx1, gy1 = (a, y0, b, y1) if front in "SN" else (x0, a, x1, b)
        u_len, v_len = (gx1 - gx0, gy1 - gy0) if front in "SN" else (gy1 - gy0, gx1 - gx0)
        c.paste(_house_lot(rng, u_len, v_len), gx0, gy0, FRONT_TURNS[front], skip)


def _park(c: Canvas, rng, x0, y0, x1, y1) -> None:
    c.paint(c.rect(x0, y0, x1, y1), TERRAIN_GRASS)
    w, h = x1 - x0, y1 - y0
    c.paint(c.segment(x0, y0, x1 - 1, y1 - 1, 1.5), TERRAIN_GROUND)
    c.paint(c.segment(x0, y1 - 1, x1 - 1, y0, 1.5), TERRAIN_GROUND)
    px, py = x0 + w * rng.uniform(0.25, 0.75), y0 + h * rng.uniform(0.25, 0.75)
    ix, iy = np.indices((c.nx, c.ny))
    rx, ry = rng.uniform(8, 14), rng.uniform(6, 11)
    pond = ((ix - px) / rx) ** 2 + ((iy - py) / ry) ** 2 <= 1
    c.paint(pond, TERRAIN_WATER)
    for _ in range(int(rng.integers(25, 45))):
        tx, ty = rng.uniform(x0 + 3, x1 - 3), rng.uniform(y0 + 3, y1 - 3)
        if not pond[int(tx), int(ty)]:
            _tree(c, rng, tx, ty, scale=rng.uniform(0.9, 1.3))
    for _ in range(int(rng.integers(6, 12))):  # benches
        bx, by = int(rng.integers(x0 + 2, x1 - 3)), int(rng.integers(y0 + 2, y1 - 3))
        if not pond[bx, by]:
            c.solid(c.rect(bx, by, bx + 1, by + 2), 0.5)
    gx, gy = x0 + w * rng.uniform(0.2, 0.8), y0 + h * rng.uniform(0.2, 0.8)
    c.floating(c.disk(gx, gy, 4), 6.5, 7.5)  # gazebo roof on four posts
    for ox, oy in ((-3, -3), (-3, 3), (3, -3), (3, 3)):
        c.solid((int(gx) + ox, int(gy) + oy), 7.5)
    c.solid(c.rect(x0 + 4, y0 + 4, x0 + 12, y0 + 10), 1.2)  # playground frame, below the band


def _school(c: Canvas, rng, x0, y0, x1, y1) -> None:
    """A U-shaped building around a courtyard open on one side (a dead end), trees inside."""
    c.paint(c.rect(x0, y0, x1, y1), TERRAIN_GROUND)
    m, t = int(rng.integers(7, 11)), int(rng.integers(9, 13))
    ox0, oy0, ox1, oy1 = x0 + m, y0 + m, x1 - m, y1 - m
    h = _q(rng.uniform(7, 11))
    c.solid(c.rect(ox0, oy0, ox1, oy1), h)
    open_side = rng.choice(list("SENW"))
    ix0, iy0, ix1, iy1 = ox0 + t, oy0 + t, ox1 - t, oy1 - t
    ix0, iy0, ix1, iy1 = {"S": (ix0, oy0, ix1, iy1), "N": (ix0, iy0, ix1, oy1),
                          "W": (ox0, iy0, ix1, iy1), "E": (ix0, iy0, ox1, iy1)}[open_side]
    c.clear(c.rect(ix0, iy0, ix1, iy1))
    c.paint(c.rect(ix0, iy0, ix1, iy1), TERRAIN_GRASS)
    for _ in range(int(rng.integers(3, 7))):
        _tree(c, rng, rng.uniform(ix0 + 3, ix1 - 3), rng.uniform(iy0 + 3, iy1 - 3))
    for k in range(int(rng.integers(4, 10))):  # parked cars along the outside of the block
        cx = x0 + 2 + 3 * k
        if cx + 2 < x1 - 2:
            c.solid(c.rect(cx, y0 + 1, cx + 2, y0 + 5), _q(rng.uniform(1.4, 1.8), 0.1))


def _neighborhood(rng: np.random.Generator, nx: int, ny: int) -> Canvas:
    c = Canvas(nx, ny, TERRAIN_GRASS)
    edge, road = 8, 10
    xb = _partition(rng, edge, nx - edge, 5, road, 12)
    yb = _partition(rng, edge, ny - edge, 5, road, 12)
    is_road = np.ones((nx, ny), bool)
    for ax0, ax1 in xb:
        for ay0, ay1 in yb:
            is_road[ax0:ax1, ay0:ay1] = False
    # remove a few north-south road segments: T-junctions and wide blocks
    merged = set()
    for _ in range(4):
        i, j = int(rng.integers(0, len(xb) - 1)), int(rng.integers(0, len(yb)))
        merged.add((i, j))
    for i, j in merged:
        is_road[xb[i][1]:xb[i + 1][0], yb[j][0]:yb[j][1]] = False
    blocks = []
    for j, (ay0, ay1) in enumerate(yb):
        i = 0
        while i < len(xb):
            k = i
            while (k, j) in merged:
                k += 1
            blocks.append((xb[i][0], ay0, xb[k][1], ay1))
            i = k + 1
    wide = [b[2] - b[0] > 120 for b in blocks]
    pool = ["park"] * 2 + ["school"] * 2 + ["culdesac"] * 6
    pool += ["lots"] * (wide.count(False) - len(pool))
    pool = [pool[k] for k in rng.permutation(len(pool))]
    kinds = ["lots" if w else pool.pop() for w in wide]
    for (bx0, by0, bx1, by1), kind in zip(blocks, kinds, strict=True):
        if kind == "culdesac":  # a stub road in from the south (or north), ending in a circle
            mid = (bx0 + bx1) // 2 + int(rng.integers(-6, 7))
            from_south = rng.random() < 0.5
            length = (by1 - by0) - int(rng.integers(14, 22))
            sy0, sy1 = (by0, by0 + length) if from_south else (by1 - length, by1)
            is_road[mid - 4:mid + 4, sy0:sy1] = True
            r = float(rng.choice([0.0, 9.0, 10.0]))
            if r:
                is_road |= c.disk(mid, sy1 if from_south else sy0, r)
    c.paint(is_road, TERRAIN_ROAD)
    for (bx0, by0, bx1, by1), kind in zip(blocks, kinds, strict=True):
        if kind == "park":
            _park(c, rng, bx0, by0, bx1, by1)
        elif kind == "school":
            _school(c, rng, bx0, by0, bx1, by1)
        elif kind == "culdesac":
            stub = is_road[bx0:bx1, by0:by1].any(axis=1)
            cols = np.flatnonzero(stub)
            sx0, sx1 = bx0 + int(cols.min()), bx0 + int(cols.max()) + 1
            core = [x for x in range(sx0, sx1) if is_road[x, by0:by1].sum() > (by1 - by0) // 3]
            mx0, mx1 = core[0], core[-1] + 1
            _lot_row(c, rng, bx0, by0, mx0, by1, "E", is_road)
            _lot_row(c, rng, mx1, by0, bx1, by1, "W", is_road)
        else:
            mid = (by0 + by1) // 2
            _lot_row(c, rng, bx0, by0, bx1, mid, "S", is_road)
            _lot_row(c, rng, bx0, mid, bx1, by1, "N", is_road)
    c.clear(is_road)
    _street_furniture(c, rng, is_road)
    return c


def _road_edges(is_road: np.ndarray):
    """Road cells with a non-road neighbour, per side: dict side -> bool mask."""
    p = np.pad(is_road, 1, constant_values=True)
    return {"W": is_road & ~p[:-2, 1:-1], "E": is_road & ~p[2:, 1:-1],
            "S": is_road & ~p[1:-1, :-2], "N": is_road & ~p[1:-1, 2:]}


def _street_furniture(c: Canvas, rng, is_road, cars: int = 260, trees: int = 120,
                      lines: int = 3, car_h=(1.4, 1.8)) -> None:
    """Parked cars at the kerb, street trees on the verge, power lines on poles."""
    edges = _road_edges(is_road)
    for side, mask in edges.items():
        cells = np.argwhere(mask)
        for ix, iy in cells[rng.choice(len(cells), size=min(cars // 4, len(cells)), replace=False)]:
            if side in "WE":
                x0 = ix + 1 if side == "W" else ix - 2
                sel = c.rect(x0, iy, x0 + 2, iy + 4)
            else:
                y0 = iy + 1 if side == "S" else iy - 2
                sel = c.rect(ix, y0, ix + 4, y0 + 2)
            if is_road[sel].all() and not c.h0[sel].any() and is_road[sel].size == 8:
                c.solid(sel, _q(rng.uniform(*car_h), 0.1))
        verge = {"W": (-1, 0), "E": (1, 0), "S": (0, -1), "N": (0, 1)}[side]
        picks = rng.choice(len(cells), size=min(trees // 4, len(cells)), replace=False)
        for ix, iy in cells[picks]:
            vx, vy = ix + verge[0], iy + verge[1]
            if 0 <= vx < c.nx and 0 <= vy < c.ny and c.h0[vx, vy] == 0 and not is_road[vx, vy]:
                _tree(c, rng, vx, vy)
    for _ in range(lines):  # a power line along one kerb: poles block, the wire does not
        side = ("W", "S")[int(rng.integers(0, 2))]
        cells = np.argwhere(edges[side])
        ix, iy = cells[int(rng.integers(0, len(cells)))]
        run = edges[side][ix, :] if side == "W" else edges[side][:, iy]
        span = np.flatnonzero(run)
        for k in span[::30]:
            c.solid((ix, k) if side == "W" else (k, iy), 9.0)
        wire = np.zeros_like(is_road)
        if side == "W":
            wire[ix, span] = True
        else:
            wire[span, iy] = True
        c.floating(wire & (c.h0 < 8.0), 8.0, 8.5)


# ---------------------------------------------------------------------------------------
# city: dense towers, wide avenues, a diagonal boulevard, a roundabout, skywalks (CityEnviron)
# ---------------------------------------------------------------------------------------
def _split_parcels(rng, x0, y0, x1, y1, max_side: int, out: list) -> None:
    """Recursive binary split of a block into parcels no longer than `max_side`."""
    w, h = x1 - x0, y1 - y0
    if max(w, h) <= max_side or min(w, h) < 16:
        out.append((x0, y0, x1, y1))
        return
    if w >= h:
        cut = x0 + int(round(w * rng.uniform(0.35, 0.65)))
        _split_parcels(rng, x0, y0, cut, y1, max_side, out)
        _split_parcels(rng, cut, y0, x1, y1, max_side, out)
    else:
        cut = y0 + int(round(h * rng.uniform(0.35, 0.65)))
        _split_parcels(rng, x0, y0, x1, cut, max_side, out)
        _split_parcels(rng, x0, cut, x1, y1, max_side, out)


def _tower(c: Canvas, rng, x0, y0, x1, y1, height: float, skip) -> None:
    """A building on the parcel: plain, podium + tower, or a courtyard block open on one side."""
    local = Canvas(x1 - x0, y1 - y0, TRANSPARENT)
    w, h = x1 - x0, y1 - y0
    kind = rng.choice(3, p=[0.5, 0.3, 0.2])
    local.solid(local.rect(0, 0, w, h), height if kind != 1 else _q(rng.uniform(12, 22)))
    if kind == 1:  # podium with a tower on it
        tw, th = max(6, int(w * rng.uniform(0.4, 0.7))), max(6, int(h * rng.uniform(0.4, 0.7)))
        tx, ty = int(rng.integers(0, w - tw + 1)), int(rng.integers(0, h - th + 1))
        local.solid(local.rect(tx, ty, tx + tw, ty + th), height)
    elif kind == 2 and min(w, h) >= 22:  # courtyard (light well) open to one side: a dead end
        t = int(rng.integers(6, 9))
        side = int(rng.integers(0, 4))
        ix0, iy0, ix1, iy1 = t, t, w - t, h - t
        ix0, iy0, ix1, iy1 = ((ix0, 0, ix1, iy1), (ix0, iy0, w, iy1), (ix0, iy0, ix1, h),
                              (0, iy0, ix1, iy1))[side]
        local.clear(local.rect(ix0, iy0, ix1, iy1))
    c.paste(local, x0, y0, 0, skip)


def _city(rng: np.random.Generator, nx: int, ny: int) -> Canvas:
    c = Canvas(nx, ny, TERRAIN_GROUND)
    is_road = np.zeros((nx, ny), bool)
    xb = _partition(rng, 6, nx - 6, 6, 14, 14)
    yb = _partition(rng, 6, ny - 6, 6, 14, 14)
    is_road[:] = True
    for ax0, ax1 in xb:
        for ay0, ay1 in yb:
            is_road[ax0:ax1, ay0:ay1] = False
    for k in rng.choice(len(xb) - 1, 2, replace=False):  # two wide avenues (+6 m)
        is_road[xb[k][1] - 3:xb[k + 1][0] + 3, :] = True
    k = int(rng.integers(1, len(yb) - 2))
    is_road[:, yb[k][1] - 3:yb[k + 1][0] + 3] = True
    y_start, y_end = rng.uniform(60, 160), rng.uniform(320, 420)  # diagonal boulevard
    is_road |= c.segment(-5, y_start, nx + 5, y_end, 7.5)
    # roundabout on an interior intersection, with a monument on its island
    rx, ry = xb[2][1] + 7, yb[3][1] + 7
    is_road |= c.disk(rx, ry, 22)
    island = c.disk(rx, ry, 9)
    is_road &= ~island
    c.paint(is_road, TERRAIN_ROAD)
    c.paint(island, TERRAIN_GRASS)
    c.solid(c.disk(rx, ry, 2.5), 25.0)
    cx, cy = nx * rng.uniform(0.4, 0.6), ny * rng.uniform(0.4, 0.6)  # downtown centre
    for ax0, ax1 in xb:
        for ay0, ay1 in yb:
            parcels: list = []
            _split_parcels(rng, ax0 + 3, ay0 + 3, ax1 - 3, ay1 - 3, 40, parcels)  # 3 m sidewalk
            for px0, py0, px1, py1 in parcels:
                roll = rng.random()
                if roll < 0.07:  # plaza with trees
                    c.paint(c.rect(px0, py0, px1, py1), TERRAIN_GRASS)
                    for _ in range(int(rng.integers(2, 6))):
                        _tree(c, rng, rng.uniform(px0 + 2, px1 - 2), rng.uniform(py0 + 2, py1 - 2))
                    c.solid(c.rect(px0 + 2, py0 + 2, px0 + 4, py0 + 3), 0.5)  # bench
                    continue
                if roll < 0.13:  # surface car park
                    c.paint(c.rect(px0, py0, px1, py1), TERRAIN_ROAD)
                    for k in range(0, px1 - px0 - 3, 3):
                        if rng.random() < 0.6:
                            c.solid(c.rect(px0 + 1 + k, py0 + 2, px0 + 3 + k, py0 + 6),
                                    _q(rng.uniform(1.4, 1.8), 0.1))
                    continue
                d = np.hypot((px0 + px1) / 2 - cx, (py0 + py1) / 2 - cy)
                height = _q(np.clip(15 + 105 * np.exp(-d / 140) * rng.uniform(0.35, 1.0)
                                    + rng.uniform(0, 10), 15, 120))
                g = [int(v) for v in rng.integers(0, 3, 4)]  # setbacks: alleys between towers
                if px1 - px0 - g[0] - g[1] >= 8 and py1 - py0 - g[2] - g[3] >= 8:
                    _tower(c, rng, px0 + g[0], py0 + g[2], px1 - g[1], py1 - g[3], height,
                           is_road)
    c.clear(is_road)
    _skywalks(c, rng, is_road, 40)
    # an elevated railway along one north-south street: deck [10, 12] m on paired pillars
    k = int(rng.integers(0, len(xb) - 1))
    ex0, ex1 = xb[k][1] + 2, xb[k + 1][0] - 2
    c.floating(c.rect(ex0, 0, ex1, ny), 10.0, 12.0)
    for py in range(4, ny, 32):
        c.solid(c.rect((ex0 + ex1) // 2 - 1, py, (ex0 + ex1) // 2 + 1, py + 2), 12.0)
    _street_furniture(c, rng, is_road, cars=500, trees=160, lines=0)
    return c


def _skywalks(c: Canvas, rng, is_road, count: int) -> None:
    """Enclosed footbridges between facing buildings across a street, above the flight band."""
    built = c.h0 >= 15
    edges = _road_edges(is_road)
    step = {"W": (1, 0), "E": (-1, 0), "S": (0, 1), "N": (0, -1)}
    made = 0
    for _ in range(count * 20):
        if made >= count:
            break
        side = "WESN"[int(rng.integers(0, 4))]
        cells = np.argwhere(edges[side])
        ix, iy = (int(v) for v in cells[int(rng.integers(0, len(cells)))])
        dx, dy = step[side]
        bx, by = ix - dx, iy - dy  # the building side behind the kerb (sidewalk first)
        for _k in range(4):
            if 0 <= bx < c.nx and 0 <= by < c.ny and built[bx, by]:
                break
            bx, by = bx - dx, by - dy
        else:
            continue
        ex, ey, n = ix, iy, 0
        while 0 <= ex < c.nx and 0 <= ey < c.ny and not built[ex, ey] and n < 40:
            ex, ey, n = ex + dx, ey + dy, n + 1
        if not (0 <= ex < c.nx and 0 <= ey < c.ny) or n >= 40 or n < 10:
            continue
        lo = _q(rng.uniform(7, 14))
        if min(c.h0[bx, by], c.h0[ex, ey]) < lo + 4:
            continue
        x0, x1 = sorted((bx, ex))
        y0, y1 = sorted((by, ey))
        sel = c.rect(x0, y0 - 1, x1 + 1, y1 + 2) if dx else c.rect(x0 - 1, y0, x1 + 2, y1 + 1)
        c.floating(sel, lo, lo + 3.5)
        made += 1


# ---------------------------------------------------------------------------------------
# coastline: open sea, beach, a coastal road with trees, rocks, islands, a bridge (Coastline)
# ---------------------------------------------------------------------------------------
def _distance_from(mask: np.ndarray, max_d: int) -> np.ndarray:
    """Approximate (octagonal) distance in cells to the nearest `mask` cell, capped at max_d."""
    dist = np.where(mask, 0.0, float(max_d))
    reached = mask.copy()
    for k in range(1, max_d):
        p = np.pad(reached, 1)
        grow = p[:-2, 1:-1] | p[2:, 1:-1] | p[1:-1, :-2] | p[1:-1, 2:]
        if k % 2 == 0:
            grow |= p[:-2, :-2] | p[2:, 2:] | p[:-2, 2:] | p[2:, :-2]
        new = grow & ~reached
        dist[new] = k
        reached |= new
    return dist


def _coastline(rng: np.random.Generator, nx: int, ny: int) -> Canvas:
    c = Canvas(nx, ny, TERRAIN_GRASS)
    ix, iy = np.indices((nx, ny), dtype=np.float64)
    # signed distance-like coordinate across the coast: > 0 inland (north-west), < 0 sea
    a1, a2, p1, p2 = rng.uniform(25, 45), rng.uniform(8, 18), rng.uniform(0, 2 * np.pi), \
        rng.uniform(0, 2 * np.pi)
    shore = (0.55 * ny - 0.45 * (ix - nx / 2) + a1 * np.sin(ix / 70 + p1)
             + a2 * np.sin(ix / 23 + p2))
    s = iy - shore
    bay_x = nx * rng.uniform(0.3, 0.45)
    bay_y = float(np.interp(bay_x, ix[:, 0], shore[:, 0]))
    bay = ((ix - bay_x) / 42) ** 2 + ((iy - bay_y - 12) / 30) ** 2 <= 1  # a bay cutting inland
    water = (s < 0) | bay
    sea_dist = _distance_from(water, 80)
    c.paint(water, TERRAIN_WATER)
    beach = ~water & (sea_dist < rng.uniform(9, 14))
    c.paint(beach, TERRAIN_SAND)
    road = ~water & (sea_dist >= 26) & (sea_dist < 34)
    c.paint(road, TERRAIN_ROAD)
    # inland hills / cliffs (solid masses) well away from the road
    for _ in range(int(rng.integers(8, 12))):
        for _try in range(30):
            hx, hy = rng.uniform(10, nx - 10), rng.uniform(10, ny - 10)
            if sea_dist[int(hx), int(hy)] > 70:
                break
        else:
            continue
        rx, ry = rng.uniform(10, 26), rng.uniform(8, 20)
        ang = rng.uniform(0, np.pi)
        u = (ix - hx) * np.cos(ang) + (iy - hy) * np.sin(ang)
        v = -(ix - hx) * np.sin(ang) + (iy - hy) * np.cos(ang)
        r = np.sqrt((u / rx) ** 2 + (v / ry) ** 2)
        hill = (r <= 1) & (sea_dist > 45)
        c.h0[hill] = np.maximum(c.h0[hill], _q(8 + rng.uniform(10, 30) * (1 - r[hill])))
        c.paint(hill, TERRAIN_GROUND)
    # inland trees and a few houses along the landward side of the road
    land = ~water & ~road & ~beach & (c.h0 == 0)
    cells = np.argwhere(land)
    for tx, ty in cells[rng.choice(len(cells), 260, replace=False)]:
        _tree(c, rng, tx, ty, scale=rng.uniform(0.8, 1.2))
    verge = ~water & ~road & (sea_dist >= 34) & (sea_dist < 37)
    cells = np.argwhere(verge)
    for hx, hy in cells[rng.choice(len(cells), 24, replace=False)]:
        w, d = (int(v) for v in rng.integers(7, 13, 2))
        sel = c.rect(hx + 2, hy + 3, hx + 2 + w, hy + 3 + d)
        if not road[sel].any() and not water[sel].any() and (c.h0[sel] == 0).all():
            c.solid(sel, _q(rng.uniform(4, 8)))
    # trees on both sides of the coastal road, every 8-16 m
    kerb = ~water & ~road & (((sea_dist >= 24) & (sea_dist < 26)) | ((sea_dist >= 34)
                                                                     & (sea_dist < 35)))
    cells = np.argwhere(kerb)
    for tx, ty in cells[rng.choice(len(cells), 170, replace=False)]:
        if c.h0[tx, ty] == 0:
            _tree(c, rng, tx, ty, scale=rng.uniform(0.7, 1.0))
    # rocks on the beach and in the shallows: some below 2 m, some blocking
    shallows = (water & ~bay & (s > -30)) | beach
    cells = np.argwhere(shallows)
    for _ in range(int(rng.integers(22, 30))):
        kx, ky = cells[int(rng.integers(0, len(cells)))]
        for _ in range(int(rng.integers(3, 10))):
            rx, ry = kx + rng.normal(0, 5), ky + rng.normal(0, 5)
            c.solid(c.disk(rx, ry, rng.uniform(1.0, 4.0)), _q(rng.uniform(0.5, 7)))
    # islands: sand rim, grass core, trees and rocks; one lighthouse
    islands = []
    for _ in range(40):
        if len(islands) >= 7:
            break
        ox, oy, r = rng.uniform(20, nx - 20), rng.uniform(20, ny - 20), rng.uniform(7, 22)
        if s[int(ox), int(oy)] < -(r + 25) and all(np.hypot(ox - a, oy - b) > r + q + 20
                                                     for a, b, q in islands):
            islands.append((ox, oy, r))
    for k, (ox, oy, r) in enumerate(islands):
        c.paint(c.disk(ox, oy, r), TERRAIN_SAND)
        c.paint(c.disk(ox, oy, r - 3), TERRAIN_GRASS)
        for _ in range(int(r // 3)):
            a, q = rng.uniform(0, 2 * np.pi), rng.uniform(0, r - 4)
            _tree(c, rng, ox + q * np.cos(a), oy + q * np.sin(a))
        a = rng.uniform(0, 2 * np.pi)
        c.solid(c.disk(ox + (r - 1) * np.cos(a), oy + (r - 1) * np.sin(a), 2.5),
                _q(rng.uniform(1, 4)))
        if k == 0:
            c.solid(c.disk(ox, oy, 2.2), 22.0)  # lighthouse
    # a bridge deck [7, 8] m from the shore across the bay mouth, on pillars in the water
    by = bay_y + 10
    row = np.flatnonzero(bay[:, int(by)])
    if len(row):
        bx0, bx1 = int(row.min()) - 6, int(row.max()) + 7
        c.floating(c.rect(bx0, int(by) - 3, bx1, int(by) + 3), 7.0, 8.0)
        for px in range(bx0 + 12, bx1 - 6, 24):
            c.solid(c.rect(px, int(by) - 1, px + 2, int(by) + 1), 8.0)
    # a low pier (below the flight band) and some boats
    cells = np.argwhere(beach & (sea_dist < 2))
    px, py = cells[int(rng.integers(0, len(cells)))]
    c.solid(c.rect(px - 1, py - 45, px + 2, py), 1.0)
    sea = np.argwhere(water & (s < -15))
    for bx, by_ in sea[rng.choice(len(sea), 14, replace=False)]:
        if rng.random() < 0.5:
            c.solid(c.rect(bx, by_, bx + 3, by_ + 7), 1.5)
        else:  # sailing boat: hull below the band, mast blocks
            c.solid(c.rect(bx, by_, bx + 3, by_ + 8), 1.2)
            c.solid((bx + 1, by_ + 4), 12.0)
    # a power line on poles along the landward kerb of the road
    line = ~water & (sea_dist >= 35) & (sea_dist < 36) & (c.h0 == 0)
    c.floating(line, 8.0, 8.5)
    cells = np.argwhere(line)
    for qx, qy in cells[np.argsort(cells[:, 0] - cells[:, 1], kind="stable")][::40]:
        c.solid((qx, qy), 9.0)
    return c


_GENERATORS: dict[str, Callable[[np.random.Generator, int, int], Canvas]] = {
    "mini": _mini,
    "blocks": _blocks,
    "neighborhood": _neighborhood,
    "city": _city,
    "coastline": _coastline,
}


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
