"""Ray-traced global occupancy map (paper section V-D, eqs. 6-7) and its fully observed variant.

Semantics of one `raytrace_update` (identical to the released local-grid-then-rotate code for
headings that are multiples of 90 degrees and integer positions; see docs/fidelity.md):

1. Pixels with depth >= 255 (no return) or <= 0 are masked; the rest become planar depth
   `z = D / sqrt(xn^2 + yn^2 + 1)` with `xn, yn` from the camera (pixel centres `u + 0.5`).
2. A point is an obstacle point when `0 < z < 255` and its camera-frame height `yn * z` lies in
   `HEIGHT_RANGE_M` (open interval). Each column's obstacle depth is the nearest obstacle point;
   a column without one has its obstacle at infinity (free out to the horizon).
3. A cell in front of the robot is seen by the column whose pixel its centre projects into
   (`u = floor(l / f * fx + cx)`, `f` forward and `l` rightward offset in metres; the field of
   view is closed, `|l| <= f` at 90 degrees) and has depth `f`, so cell `i` covers
   `[i - 0.5, i + 0.5]` m; only `0.5 < f < 255.5` is in range.
4. A seen cell is occupied when `|f - obstacle| <= 1.5`, else free when `f < obstacle - 1`, else
   unknown. Occupied wins where both hold (`obstacle - 1.5 <= f < obstacle - 1`). A column
   holding any NaN, infinite or negative depth (never in a cache; garbage from elsewhere) has
   no obstacle depth at all (NaN): its cells stay unknown instead of being marked free.
5. Known cells overwrite the global map; unknown cells leave it untouched.

The update is a gather from each global cell to its column (no scatter, so no two samples of
one update can disagree about a cell), fully vectorized, static shapes, vmappable.
"""

from __future__ import annotations

from functools import lru_cache, partial

import jax
import jax.numpy as jnp
import numpy as np

from wayfinder_jax.base.config import DEPTH_MAX_M, FLIGHT_ALTITUDE_M, Camera, Preset, get_preset
from wayfinder_jax.world.maps import Map, blocked_cells

UNKNOWN, FREE, OCCUPIED = -1, 0, 1
HEIGHT_RANGE_M = (-3.0, 3.0)
"""Camera-frame height filter (y down), open interval: ignores the ground 4 m below."""
SENSED_BAND_M = (FLIGHT_ALTITUDE_M - HEIGHT_RANGE_M[1], FLIGHT_ALTITUDE_M - HEIGHT_RANGE_M[0])
"""The world heights (open interval, m) whose obstacles the ray tracer marks: (1, 7) m from
the 4 m camera (uint8 depth moves a point's height by up to about 0.5 m)."""
HORIZON_M = DEPTH_MAX_M
"""Planar depth horizon: points at or beyond it are no obstacle; cells beyond it stay unknown."""
FREE_MARGIN_M = 1.0
"""A cell is free when its depth < obstacle - FREE_MARGIN_M."""
OCCUPIED_TOLERANCE_M = 1.5
"""A cell is occupied when |depth - obstacle| <= OCCUPIED_TOLERANCE_M."""
FOV_TOLERANCE_PX = 1e-3
"""Cells whose centre projects this close outside the image edge still count (closed FOV)."""


def as_camera(camera: Camera | Preset | str) -> Camera:
    """Accept a Camera, a Preset, or a preset name."""
    if isinstance(camera, Camera):
        return camera
    return get_preset(camera).camera


def empty_map(shape: tuple[int, int]) -> jax.Array:
    """An all-unknown ternary map, int8 `shape` = `(NX, NY)` (a map's `shape`)."""
    return jnp.full(shape, UNKNOWN, jnp.int8)


def camera_rays(camera: Camera | Preset | str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """float32 `xn (1, W)`, `yn (H, 1)` and the inverse ray length `1 / sqrt(xn^2 + yn^2 + 1)`.

    Eq. 7 divides by the ray length; both implementations multiply by this float32 constant.
    """
    cam = as_camera(camera)
    xn = cam.normalized_columns().astype(np.float32)[None, :]
    yn = cam.normalized_rows().astype(np.float32)[:, None]
    return xn, yn, np.float32(1.0) / np.sqrt(xn * xn + yn * yn + np.float32(1.0))


def column_obstacles(depth: jax.Array, camera: Camera | Preset | str) -> jax.Array:
    """Nearest obstacle planar depth per image column, float32 `(W,)`; `inf` where none,
    NaN where the column holds a NaN, infinite or negative depth (no usable measurement).

    `depth`: perspective depth in metres `(H, W)` (uint8 or float); 255 = no return.
    """
    cam = as_camera(camera)
    _, yn, inv_ray = camera_rays(cam)
    d = jnp.asarray(depth).astype(jnp.float32)
    valid = (d > 0.0) & (d < HORIZON_M)
    z = jnp.where(valid, d, 0.0) * inv_ray
    height = yn * z
    lo, hi = HEIGHT_RANGE_M
    keep = valid & (z > 0.0) & (z < HORIZON_M) & (height > lo) & (height < hi)
    garbage = ~jnp.isfinite(d) | (d < 0.0)
    # one reduction: a garbage pixel enters as -1 (kept depths are > 0), which wins the min
    # (a NaN would not: some of XLA's CPU reductions drop NaNs)
    nearest = jnp.min(jnp.where(garbage, -1.0, jnp.where(keep, z, jnp.inf)), axis=0)
    return jnp.where(nearest < 0.0, jnp.nan, nearest)


def _axis_snap(v: jax.Array) -> jax.Array:
    """cos/sin of multiples of 90 degrees exactly (float32 cos(pi/2) is -4e-8, not 0)."""
    r = jnp.round(v)
    return jnp.where(jnp.abs(v - r) < 1e-6, r, v)


def _rotation(heading_deg: jax.Array) -> tuple[jax.Array, jax.Array]:
    """cos and sin of a heading (degrees), exact at multiples of 90 degrees."""
    theta = jnp.deg2rad(heading_deg)
    rot = jnp.stack([_axis_snap(jnp.cos(theta)), _axis_snap(jnp.sin(theta))])
    # keep cos/sin out of the per-cell loop: XLA would otherwise fuse (and recompute) them
    # for every cell, which makes an unbatched call ~8x slower
    rot = jax.lax.optimization_barrier(rot)
    return rot[0], rot[1]


def _image_column(forward, right, cam: Camera, xp):
    """Step 3 for cells `forward`, `right` (m) of the robot, in NumPy or JAX (`xp`, the
    same float32 arithmetic): whether each is in view, and the int32 image column it
    projects into (clipped into the image)."""
    t = right / xp.where(forward > 0, forward, np.float32(1.0)) * np.float32(cam.fx) \
        + np.float32(cam.cx)
    in_view = ((forward > 0.5) & (forward < HORIZON_M + 0.5)
               & (t >= -FOV_TOLERANCE_PX) & (t <= cam.width + FOV_TOLERANCE_PX))
    return in_view, xp.clip(xp.floor(t), 0, cam.width - 1).astype(xp.int32)


def _mark(cells: jax.Array, dx: jax.Array, dy: jax.Array, c, s, obstacle: jax.Array,
          cam: Camera) -> jax.Array:
    """Steps 3-5 for a block of map cells: int8 `cells (X, Y)` with offsets from the robot
    `dx (X, 1)`, `dy (1, Y)` (m), heading cos/sin `c, s`, column obstacles `(W,)`."""
    forward = dx * c + dy * s  # (X, Y)
    in_view, col = _image_column(forward, dx * s - dy * c, cam, jnp)
    obs = obstacle.at[col].get(mode="promise_in_bounds")
    occupied = in_view & (jnp.abs(forward - obs) <= OCCUPIED_TOLERANCE_M)
    free = in_view & (forward < obs - FREE_MARGIN_M)
    out = jnp.where(free, jnp.int8(FREE), cells.astype(jnp.int8))
    return jnp.where(occupied, jnp.int8(OCCUPIED), out)


@partial(jax.jit, static_argnames=("camera", "origin"))
def raytrace_update(global_map: jax.Array, depth: jax.Array, pose, camera,
                    origin: tuple[int, int]) -> jax.Array:
    """Write one depth image into the ternary global map.

    `global_map`: int8 `(NX, NY)` (-1 unknown, 0 free, 1 occupied), indexed `[x - x0, y - y0]`
    with `origin = (x0, y0)`; `depth`: metres `(H, W)`; `pose`: `(x, y, heading_deg)`;
    `camera`: a Camera, Preset or preset name (static). Returns the updated int8 `(NX, NY)` map.
    Vmap over `(global_map, depth, pose)` for a batch. Every cell of the map is tested; for
    grid poses `raytrace_grid_update` gives the same map from the camera's wedge alone.
    """
    cam = as_camera(camera)
    obstacle = column_obstacles(depth, cam)  # (W,)
    pose = jnp.asarray(pose, jnp.float32)
    c, s = _rotation(pose[2])
    nx, ny = global_map.shape
    dx = (jnp.arange(nx, dtype=jnp.float32) + origin[0] - pose[0])[:, None]
    dy = (jnp.arange(ny, dtype=jnp.float32) + origin[1] - pose[1])[None, :]
    return _mark(global_map, dx, dy, c, s, obstacle, cam)


VIEW_CELLS = int(HORIZON_M) + 1
"""Cells a grid pose's view spans ahead (forward 0..255; in range: 0.5 < f < 255.5) and to
each side of the line of sight (0..255 for a 90-degree field)."""
TILE_CELLS = 128
"""Side of the square blocks `raytrace_grid_update` tiles the view with."""


def view_tiles(camera: Camera | Preset | str) -> tuple[tuple[int, int], ...] | None:
    """The `(forward, lateral)` tile indices (units of `TILE_CELLS`, lateral counted away from
    the line of sight on one side) that hold some cell of the camera's view; None when the
    view reaches further than `VIEW_CELLS - 1` to a side (wider than 90 degrees)."""
    cam = as_camera(camera)
    slope = max(cam.cx, cam.width - cam.cx) / cam.fx  # lateral cells per forward cell
    if np.floor(HORIZON_M * slope + FOV_TOLERANCE_PX) > VIEW_CELLS - 1:
        return None
    n = -(-VIEW_CELLS // TILE_CELLS)
    return tuple((i, j) for i in range(n) for j in range(n)
                 if j * TILE_CELLS <= ((i + 1) * TILE_CELLS - 1) * slope + 1)


TABLE_REACH = VIEW_CELLS + TILE_CELLS - 1
"""Cells to each side of the robot that `view_columns` covers: a tile window starting
further out holds no cell of the view, and neither does the table's edge window it is
clamped to."""


@lru_cache(maxsize=8)
def view_columns(camera: Camera) -> np.ndarray:
    """The image column that sees each cell around a grid pose: `(4, 2R + 1, 2R + 1)`
    (R = `TABLE_REACH`), index `[k, du + R, dv + R]` for heading `k x 90` degrees and the
    cell `(du, dv)` cells from the robot; `camera.width` where no column sees it. Step 3
    (`_image_column`) done once per camera, so a grid pose's update looks a column up
    instead of computing it."""
    d = np.arange(-TABLE_REACH, TABLE_REACH + 1, dtype=np.float32)
    dx, dy = d[:, None], d[None, :]
    dtype = np.uint8 if camera.width < 255 else np.uint16
    tables = []
    for c, s in ((1, 0), (0, 1), (-1, 0), (0, -1)):
        c, s = np.float32(c), np.float32(s)
        in_view, col = _image_column(dx * c + dy * s, dx * s - dy * c, camera, np)
        tables.append(np.where(in_view, col, camera.width).astype(dtype))
    return np.stack(tables)


def _mark_seen(cells: jax.Array, forward: jax.Array, col: jax.Array,
               obstacle: jax.Array) -> jax.Array:
    """Steps 4-5 for a block of cells whose columns are known: `col (X, Y)` (the image
    column, or W: none), `forward (X, Y)` (m), `obstacle (W + 1,)` with NaN last."""
    obs = obstacle.at[col].get(mode="promise_in_bounds")
    occupied = jnp.abs(forward - obs) <= OCCUPIED_TOLERANCE_M  # NaN: neither
    free = forward < obs - FREE_MARGIN_M
    out = jnp.where(free, jnp.int8(FREE), cells.astype(jnp.int8))
    return jnp.where(occupied, jnp.int8(OCCUPIED), out)


@partial(jax.jit, static_argnames=("camera", "origin"))
def raytrace_grid_update(global_map: jax.Array, depth: jax.Array, pose, camera,
                         origin: tuple[int, int]) -> jax.Array:
    """`raytrace_update` for a grid pose (integer cell, heading a multiple of 90 degrees):
    cell for cell the same map, computed only on the `TILE_CELLS` blocks that hold the
    camera's view (`view_tiles`, both sides of the line of sight) instead of the whole map,
    with each cell's image column read from `view_columns` instead of computed.

    Same arguments and shapes as `raytrace_update`; any other pose gives a wrong map (an
    oblique view leaves the tiles). A camera wider than 90 degrees falls back to the whole
    map. Each tile is clamped into the map on its own, so it still holds its in-map cells;
    tiles that overlap then mark the same cells alike.
    """
    cam = as_camera(camera)
    tiles = view_tiles(cam)
    if tiles is None:
        return raytrace_update(global_map, depth, pose, cam, origin)
    obstacle = jnp.append(column_obstacles(depth, cam), jnp.nan)  # (W + 1,): W = no column
    columns = view_columns(cam)
    pose = jnp.asarray(pose, jnp.float32)
    c, s = _rotation(pose[2])
    heading = jnp.mod(jnp.round(pose[2] / 90.0), 4).astype(jnp.int32)
    shape = np.asarray(global_map.shape)
    size = np.minimum(shape, TILE_CELLS)
    here = pose[:2].astype(jnp.int32) - np.asarray(origin, np.int32)  # the robot's cell
    along_x = jnp.abs(c) > 0.5
    ahead = jnp.where(along_x, c, s) > 0
    # the tiles in one rolled loop (one copy of the code to compile, not one per tile)
    rows = jnp.asarray([i for i, _ in tiles for _ in (0, 1)], jnp.int32)
    lateral = jnp.asarray([x for _, j in tiles  # both sides of the line of sight
                           for x in (j * TILE_CELLS, 1 - (j + 1) * TILE_CELLS)], jnp.int32)

    def tile(k, traced):
        i = rows[k]
        forward = jnp.where(ahead, i * TILE_CELLS, 1 - (i + 1) * TILE_CELLS)
        offset = jnp.where(along_x, jnp.stack([forward, lateral[k]]),
                           jnp.stack([lateral[k], forward]))
        start = jnp.clip(here + offset, 0, shape - size)
        block = jax.lax.dynamic_slice(traced, (start[0], start[1]), tuple(size))
        du = start - here + TABLE_REACH  # clamped into the table: see TABLE_REACH
        col = jax.lax.dynamic_slice(columns, (heading, du[0], du[1]), (1, *size))[0]
        dx = ((jnp.arange(size[0]) + start[0]).astype(jnp.float32) + origin[0]
              - pose[0])[:, None]
        dy = ((jnp.arange(size[1]) + start[1]).astype(jnp.float32) + origin[1]
              - pose[1])[None, :]
        block = _mark_seen(block, dx * c + dy * s, col, obstacle)
        return jax.lax.dynamic_update_slice(traced, block, (start[0], start[1]))

    return jax.lax.fori_loop(0, len(tiles) * 2, tile, global_map.astype(jnp.int8))


def ground_truth_map(world_map: Map, band=SENSED_BAND_M) -> jax.Array:
    """The fully observed ternary map of a `Map` (0 free, 1 occupied), int8 `(NX, NY)`;
    index with `world_map.origin`.

    A cell is occupied when an obstacle interval overlaps the open height `band` (m). The
    default is `SENSED_BAND_M`, the heights the ray tracer marks, so the fully observed map
    (Tables I-III, ablation VIII) and the ray-traced one mean the same by "obstacle";
    `band=FLIGHT_BAND_M` gives the flight-blocking cells (`Map.blocked()`) instead.
    """
    blocked = blocked_cells(world_map.lo, world_map.hi, band)
    return jnp.asarray(np.where(blocked, OCCUPIED, FREE).astype(np.int8))
