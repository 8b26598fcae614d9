"""Exact grid traversal of every image column's horizontal ray, computed once per camera.

The camera sits at a cell centre, so the cells a column's ray crosses, and the horizontal
distances at which it enters and leaves each one, are the same for every pose up to a
rotation by the heading. `column_ray_table` lists them in the camera frame; `world_offsets`
rotates them to each of the four headings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wayfinder_jax.base.config import DEPTH_MAX_M, HEADINGS_DEG, Camera


@dataclass(frozen=True, eq=False)
class ColumnRays:
    """Per column u and step i along its ray (padded steps have `s_in = inf`).

    fwd, left: int32 `(W, S)` cell offset in the camera frame (forward, to the left);
    s_in, s_out: float32 `(W, S)` horizontal metres where the ray enters and leaves the cell;
    horizontal_norm: float64 `(W,)` sqrt(1 + x_norm^2), the horizontal length per unit forward.
    """

    fwd: np.ndarray
    left: np.ndarray
    s_in: np.ndarray
    s_out: np.ndarray
    horizontal_norm: np.ndarray

    @property
    def steps(self) -> int:
        return self.fwd.shape[1]


def _traverse(dir_fwd: float, dir_left: float, max_s: float):
    """Cells crossed by the unit ray from the centre of cell (0, 0), nearest first."""
    crossings = []
    for axis, d in ((0, dir_fwd), (1, dir_left)):
        if abs(d) > 1e-12:
            k = np.arange(int(max_s) + 2)
            s = (k + 0.5) / abs(d)
            crossings += [(si, axis, int(np.sign(d))) for si in s if si < max_s]
    crossings.sort()
    cell = [0, 0]
    cells, s_in, s_out = [tuple(cell)], [0.0], []
    for s, axis, sign in crossings:
        s_out.append(s)
        cell[axis] += sign
        cells.append(tuple(cell))
        s_in.append(s)
    s_out.append(max_s)
    return cells, s_in, s_out


def column_ray_table(camera: Camera, max_s: float = DEPTH_MAX_M) -> ColumnRays:
    """Traverse each column's horizontal ray out to `max_s` metres (depth >= horizontal)."""
    xn = camera.normalized_columns()
    h = np.sqrt(1.0 + xn**2)
    per_col = [_traverse(1.0 / hi, -x / hi, max_s) for x, hi in zip(xn, h, strict=True)]
    steps = max(len(c[0]) for c in per_col)
    w = camera.width
    fwd = np.zeros((w, steps), np.int32)
    left = np.zeros((w, steps), np.int32)
    s_in = np.full((w, steps), np.inf, np.float32)
    s_out = np.full((w, steps), np.inf, np.float32)
    for u, (cells, si, so) in enumerate(per_col):
        n = len(cells)
        fwd[u, :n], left[u, :n] = np.array(cells, np.int32).T
        s_in[u, :n], s_out[u, :n] = si, so
    return ColumnRays(fwd, left, s_in, s_out, h)


def world_offsets(rays: ColumnRays) -> np.ndarray:
    """int32 `(4, W, S, 2)`: the (dx, dy) world cell offsets for headings 0, 90, 180, 270."""
    out = []
    for deg in HEADINGS_DEG:
        c, s = round(np.cos(np.radians(deg))), round(np.sin(np.radians(deg)))
        dx = rays.fwd * c - rays.left * s
        dy = rays.fwd * s + rays.left * c
        out.append(np.stack([dx, dy], axis=-1))
    return np.stack(out).astype(np.int32)
