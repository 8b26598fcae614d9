"""Test-only plain NumPy depth renderer: every pixel's ray against every crossed cell.

Independent of the JAX renderer's row-range trick: it walks the same exact grid traversal
(`raytable`) but tests each pixel's 3D ray against each obstacle interval directly.
"""

from __future__ import annotations

import numpy as np

from wayfinder_jax.base.config import DEPTH_MAX_M, DEPTH_MIN_M, FLIGHT_ALTITUDE_M, Camera
from wayfinder_jax.world.raytable import column_ray_table, world_offsets


def render_reference(lo, hi, ix, iy, heading_index, camera: Camera) -> np.ndarray:
    """uint8 (H, W) perspective depth for the camera at cell [ix, iy] facing heading_index."""
    rays = column_ray_table(camera)
    offsets = world_offsets(rays)[heading_index]
    xn, yn = camera.normalized_columns(), camera.normalized_rows()
    nx, ny = lo.shape[:2]
    out = np.zeros((camera.height, camera.width), np.uint8)
    for u in range(camera.width):
        h = np.sqrt(1 + xn[u] ** 2)
        for v in range(camera.height):
            k = yn[v] / h  # height lost per horizontal metre
            best = 4.0 / k if k > 0 else np.inf  # the ground plane
            for i in range(rays.steps):
                s0, s1 = float(rays.s_in[u, i]), float(rays.s_out[u, i])
                if not np.isfinite(s0) or s0 >= best:
                    break
                cx, cy = ix + offsets[u, i, 0], iy + offsets[u, i, 1]
                if not (0 <= cx < nx and 0 <= cy < ny):
                    continue
                for lo_, hi_ in zip(lo[cx, cy], hi[cx, cy], strict=True):
                    if hi_ <= lo_:
                        continue
                    if k == 0:
                        a, b = (-np.inf, np.inf) if lo_ <= FLIGHT_ALTITUDE_M <= hi_ else (1, 0)
                    else:
                        a, b = sorted(((FLIGHT_ALTITUDE_M - hi_) / k,
                                       (FLIGHT_ALTITUDE_M - lo_) / k))
                    enter = max(a, s0)
                    if enter <= min(b, s1):
                        best = min(best, enter)
                if best <= s1:
                    break
            depth = best * np.sqrt(1 + xn[u] ** 2 + yn[v] ** 2) / h
            depth = np.clip(depth, DEPTH_MIN_M, DEPTH_MAX_M) if np.isfinite(depth) else DEPTH_MAX_M
            out[v, u] = int(np.floor(depth + 0.5))
    return out
