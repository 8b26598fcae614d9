"""The drawing surface the scene generators paint on, and the finishing pass shared by all.

Every map uses K = 2 interval slots per cell: slot 0 is solid from the ground (`[0, h]`),
slot 1 an optional floating interval (canopies, wires, decks, floating blocks). After
drawing, `Canvas.to_map` fills every free pocket that is not 4-connected to the largest free
region, so the free space of each map is one component. Only drawing primitives live here;
each scene's own shapes live in its module under `world/scenes/`.
"""

from __future__ import annotations

import numpy as np

from wayfinder_jax.world.maps import TERRAIN_GROUND, Map, blocked_cells

TRANSPARENT = 255
"""Terrain value of a local canvas cell that `Canvas.paste` leaves unpainted."""


def quantize(h, step: float = 0.5):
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

    def box(self, cx, cy, half_u, half_v, angle_rad: float = 0.0) -> np.ndarray:
        """bool mask of cells whose centre lies in the rectangle centred at (cx, cy) with
        half-sides `half_u` (along `angle_rad` from +x) and `half_v`."""
        ix, iy = self.offsets(cx, cy)
        c, s = np.cos(angle_rad), np.sin(angle_rad)
        u, v = ix * c + iy * s, -ix * s + iy * c
        return (np.abs(u) <= half_u) & (np.abs(v) <= half_v)

    def offsets(self, cx, cy) -> tuple[np.ndarray, np.ndarray]:
        """float64 `(NX, NY)` x and y offsets of every cell centre from (cx, cy)."""
        ix = np.arange(self.nx, dtype=np.float64)[:, None] - cx
        iy = np.arange(self.ny, dtype=np.float64)[None, :] - cy
        return np.broadcast_to(ix, (self.nx, self.ny)), np.broadcast_to(iy, (self.nx, self.ny))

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

    def solid_field(self, mask: np.ndarray, heights: np.ndarray) -> None:
        """Raise the solid column of each `mask` cell to at least `heights` `(NX, NY)`."""
        self.h0 = np.where(mask, np.maximum(self.h0, heights), self.h0).astype(np.float32)

    def floating_field(self, mask: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        """Add per-cell floating intervals `[lo, hi]` `(NX, NY)` on `mask` (union hull)."""
        lo = np.broadcast_to(np.asarray(lo, np.float32), mask.shape)[mask]
        hi = np.broadcast_to(np.asarray(hi, np.float32), mask.shape)[mask]
        self.floating(mask, lo, hi)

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
                    fill = np.maximum(max_neighbour(hi[..., 0] * ~free), 6.0)
                    hi[..., 0] = np.where(pocket, np.maximum(hi[..., 0], fill), hi[..., 0])
                    lo[..., 1] = np.where(pocket, 0, lo[..., 1])
                    hi[..., 1] = np.where(pocket, 0, hi[..., 1])
        return Map(name, lo, hi, self.terrain.copy(), tuple(int(v) for v in origin))


def max_neighbour(a: np.ndarray, passes: int = 8) -> np.ndarray:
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


def distance_from(mask: np.ndarray, max_d: int) -> np.ndarray:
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



def smooth_noise(rng: np.random.Generator, nx: int, ny: int, cell: float,
                 octaves: int = 3) -> np.ndarray:
    """Fractal value noise in about [-1, 1], float64 `(NX, NY)`: random lattices every `cell`,
    `cell / 2`, ... cells, bilinearly interpolated and summed with halving weights."""
    out = np.zeros((nx, ny))
    weight, total = 1.0, 0.0
    for _ in range(octaves):
        gx, gy = int(np.ceil(nx / cell)) + 2, int(np.ceil(ny / cell)) + 2
        lattice = rng.uniform(-1, 1, (gx, gy))
        fx = np.arange(nx) / cell
        fy = np.arange(ny) / cell
        x0, y0 = np.floor(fx).astype(int), np.floor(fy).astype(int)
        tx, ty = (fx - x0)[:, None], (fy - y0)[None, :]
        tx, ty = tx * tx * (3 - 2 * tx), ty * ty * (3 - 2 * ty)  # smoothstep
        a = lattice[x0][:, y0]
        b = lattice[x0 + 1][:, y0]
        c = lattice[x0][:, y0 + 1]
        d = lattice[x0 + 1][:, y0 + 1]
        out += weight * ((a * (1 - tx) + b * tx) * (1 - ty) + (c * (1 - tx) + d * tx) * ty)
        total += weight
        weight, cell = weight / 2, max(cell / 2, 1.0)
    return out / total
