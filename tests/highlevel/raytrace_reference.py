"""Test-only NumPy ray tracer structured like the released code (one call at a time).

Planar depth, height filter, per-column nearest obstacle, an explicit local grid of
1 m cells (depth rows 1..255 x lateral columns -255..255, positive to the right), then the
grid is rotated by the heading, translated by the position and its known cells are written
into the global map. float32 arithmetic in the same order as the JAX version, so the two agree
exactly for headings that are multiples of 90 degrees and integer positions. Also the
benchmark baseline.
"""

from __future__ import annotations

import numpy as np

from wayfinder_jax.highlevel.raytrace import (
    FOV_TOLERANCE_PX,
    FREE_MARGIN_M,
    HEIGHT_RANGE_M,
    HORIZON_M,
    OCCUPIED_TOLERANCE_M,
    as_camera,
    camera_rays,
)

HORIZON_CELLS = int(HORIZON_M)


def raytrace_update_reference(global_map, depth, pose, camera, origin):
    cam = as_camera(camera)
    _, yn, inv_ray = camera_rays(cam)
    d = np.asarray(depth, dtype=np.float32)
    valid = (d > 0) & (d < HORIZON_M)
    z = np.where(valid, d, np.float32(0.0)) * inv_ray
    y = yn * z
    keep = valid & (z > 0) & (z < HORIZON_M) & (y > HEIGHT_RANGE_M[0]) & (y < HEIGHT_RANGE_M[1])
    obstacle = np.where(keep, z, np.float32(np.inf)).min(axis=0)  # (W,)

    # local grid: rows = depth cells, columns = lateral cells (positive = right)
    depth_cells = np.arange(1, HORIZON_CELLS + 1, dtype=np.float32)[:, None]
    lateral = np.arange(-HORIZON_CELLS, HORIZON_CELLS + 1, dtype=np.float32)[None, :]
    t = lateral / depth_cells * np.float32(cam.fx) + np.float32(cam.cx)
    in_view = (t >= -FOV_TOLERANCE_PX) & (t <= cam.width + FOV_TOLERANCE_PX)
    col = np.clip(np.floor(t).astype(np.int64), 0, cam.width - 1)
    obs = obstacle[col]
    local = np.full(t.shape, -1, np.int8)
    local[in_view & (depth_cells < obs - np.float32(FREE_MARGIN_M))] = 0
    local[in_view & (np.abs(depth_cells - obs) <= OCCUPIED_TOLERANCE_M)] = 1

    # rotate by heading, translate by position, write the known cells
    x, y0, heading = pose
    theta = np.deg2rad(heading)
    c, s = np.cos(theta), np.sin(theta)
    fwd = np.broadcast_to(depth_cells, t.shape)
    rgt = np.broadcast_to(lateral, t.shape)
    wx = x + fwd * c + rgt * s
    wy = y0 + fwd * s - rgt * c
    ix = np.floor(wx + 0.5).astype(np.int64) - origin[0]
    iy = np.floor(wy + 0.5).astype(np.int64) - origin[1]
    out = np.array(global_map, dtype=np.int8, copy=True)
    nx, ny = out.shape
    write = (local != -1) & (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    out[ix[write], iy[write]] = local[write]
    return out
