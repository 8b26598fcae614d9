"""Vectorized JAX depth rendering over a map of obstacle height intervals.

Per image column the horizontal ray is fixed (`raytable`), so for each ray step and each
pixel of the column, the heights the pixel's 3D ray spans over that cell are known in
advance. Heights are quantized to 0.5 m, which turns "the ray meets the interval [lo, hi]"
into two integer comparisons against per-(step, column, row) thresholds: `hi >= top_q` and
`lo < bottom_q` (an empty slot (0, 0) meets exactly where the ray reaches the ground). A
`lax.scan` over the ray steps keeps the first step that meets each pixel's ray; the entry
distance is then solved for that one cell. Perspective depth = metres along the ray,
clipped to [1, 255], rounded to uint8. See docs/architecture.md for the measurements.
"""

from __future__ import annotations

from itertools import pairwise

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from wayfinder_jax.base.config import DEPTH_MAX_M, DEPTH_MIN_M, FLIGHT_ALTITUDE_M, Camera
from wayfinder_jax.world.maps import Map
from wayfinder_jax.world.raytable import column_ray_table, world_offsets

PAD = int(DEPTH_MAX_M) + 2  # empty cells around the map so every ray gather is in range
HEIGHT_STEP_M = 0.5
MAX_LEVEL = 254
"""Heights are quantized to 0.5 m levels 0..254 (<= 127 m) for rendering; level 255 is the
"never" sentinel of the thresholds."""


BANDS = 4
"""Step bands of the ray march: in each, only the image rows whose rays can still meet
something are marched (`step_bands`)."""


def quantized_levels(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """uint32 0.5 m levels of the intervals `(NX, NY, K)`; empty slots become (0, 0)."""
    q = lambda a: np.clip(np.floor(a / HEIGHT_STEP_M + 0.5), 0, MAX_LEVEL).astype(np.uint32)
    present = hi > lo
    return np.where(present, q(lo), 0), np.where(present, q(hi), 0)


def pack_levels(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """uint32 `(NX, NY, ceil(K / 2))`: the level bytes lo0, hi0, lo1, hi1 of each slot pair
    (little end first); empty slots become (0, 0)."""
    ql, qh = quantized_levels(lo, hi)
    if lo.shape[-1] % 2:
        ql, qh = (np.concatenate([a, np.zeros_like(a[..., :1])], -1) for a in (ql, qh))
    words = ql[..., 0::2] | qh[..., 0::2] << 8 | ql[..., 1::2] << 16 | qh[..., 1::2] << 24
    return words.astype(np.uint32)


def unpack_levels(words: jax.Array) -> tuple[jax.Array, jax.Array]:
    """uint8 lo, hi levels `(..., 2 * words)` from packed `(..., words)` uint32."""
    byte = lambda shift: ((words >> shift) & 0xFF).astype(jnp.uint8)
    lo = jnp.stack([byte(0), byte(16)], -1).reshape(words.shape[:-1] + (-1,))
    hi = jnp.stack([byte(8), byte(24)], -1).reshape(words.shape[:-1] + (-1,))
    return lo, hi


@struct.dataclass
class Scene:
    """Device arrays for rendering one map with one camera.

    cells: uint32 `(NXp * NYp, ceil(K / 2))` packed quantized padded intervals (NXp = NX + 2
    PAD; one word gathers two slots);
    offsets: int32 `(S, W, 4)` flat cell offsets per step, column and heading (padded steps
    point past the end, which clips to an empty corner cell); s_in, s_out: float32 `(W, S)`;
    top_q, bottom_q: uint8 `(S, W, H)` thresholds: the pixel's ray meets [lo, hi] over the
    step's cell iff `hi_q >= top_q` and `lo_q < bottom_q`; slope: float32 `(H, W)` height
    lost per horizontal metre; depth_per_s: float32 `(H, W)` depth per horizontal metre;
    bands: `(step0, step1, row0, row1)` per band of the march (`step_bands`).
    """

    cells: jax.Array
    offsets: jax.Array
    s_in: jax.Array
    s_out: jax.Array
    top_q: jax.Array
    bottom_q: jax.Array
    slope: jax.Array
    depth_per_s: jax.Array
    padded_ny: int = struct.field(pytree_node=False)
    bands: tuple[tuple[int, int, int, int], ...] = struct.field(pytree_node=False)

    @property
    def image_shape(self) -> tuple[int, int]:
        return self.slope.shape

    def flat_index(self, ix, iy):
        return (ix + PAD) * self.padded_ny + (iy + PAD)


def _thresholds(s_in: np.ndarray, s_out: np.ndarray, slope: np.ndarray):
    """uint8 top_q, bottom_q `(S, W, H)` from the ray heights at the cell's entry and exit."""
    valid = np.isfinite(s_in)
    s0 = np.where(valid, s_in, 0.0).T[:, :, None]  # (S, W, 1)
    s1 = np.where(valid, s_out, 0.0).T[:, :, None]
    k = slope.T[None]  # (1, W, H)
    z0, z1 = FLIGHT_ALTITUDE_M - k * s0, FLIGHT_ALTITUDE_M - k * s1
    z_low, z_high = np.minimum(z0, z1), np.maximum(z0, z1)
    top = np.clip(np.ceil(z_low / HEIGHT_STEP_M), 0, MAX_LEVEL + 1)
    bottom = np.clip(np.floor(z_high / HEIGHT_STEP_M) + 1, 0, MAX_LEVEL + 1)
    never = ~valid.T[:, :, None]
    top = np.where(never, MAX_LEVEL + 1, top)
    bottom = np.where(never, 0, bottom)
    return top.astype(np.uint8), bottom.astype(np.uint8)


def last_useful_steps(top_q: np.ndarray, bottom_q: np.ndarray, max_level: int) -> np.ndarray:
    """int `(H,)`: per image row, the last ray step at which some column's ray could still
    meet a slot (-1: never). A slot meets where `hi >= top` and `lo < bottom`, and no slot
    of the map reaches above `max_level` (levels start at 0), so a step whose thresholds
    are `top > max_level` or `bottom == 0` everywhere in the row meets nothing."""
    possible = (top_q <= max_level) & (bottom_q >= 1)  # (S, W, H)
    step = np.arange(top_q.shape[0])[:, None]
    return np.where(possible.any(axis=1), step, -1).max(axis=0)


def step_bands(last: np.ndarray, steps: int, count: int = BANDS):
    """At most `count` bands `(step0, step1, row0, row1)` that split steps `0..steps`: band
    `k` marches rows `row0..row1 - 1`, the hull of the rows whose `last` useful step is
    `>= step0`. The boundaries minimise the steps x rows marched (dynamic programming over
    the steps where a row drops out); rows that never meet anything are never marched."""
    def rows(start):
        live = np.nonzero(last >= start)[0]
        return (int(live.min()), int(live.max()) + 1) if live.size else (0, 0)

    starts = sorted({0} | {int(v) + 1 for v in last if 0 < v + 1 < steps})
    n = len(starts)
    cost = lambda i, end: (end - starts[i]) * (rows(starts[i])[1] - rows(starts[i])[0])
    # best[i] = (work, first bands) covering starts[i]..steps with the bands allowed so far
    best = [(cost(i, steps), (i,)) for i in range(n)]
    for _ in range(count - 1):
        best = [min([best[i]] + [(cost(i, starts[j]) + best[j][0], (i,) + best[j][1])
                                 for j in range(i + 1, n)]) for i in range(n)]
    chosen = best[0][1]
    bounds = [starts[i] for i in chosen] + [steps]
    return tuple((a, b, *rows(a)) for a, b in pairwise(bounds)
                 if rows(a)[1] > rows(a)[0])


def make_scene(world: Map, camera: Camera) -> Scene:
    """Quantize and pad the map, and precompute the camera's column rays and thresholds."""
    rays = column_ray_table(camera)
    packed = np.pad(pack_levels(world.lo, world.hi), ((PAD, PAD), (PAD, PAD), (0, 0)))
    nxp, nyp = packed.shape[:2]
    off = world_offsets(rays)
    flat_off = off[..., 0] * nyp + off[..., 1]
    flat_off = np.where(np.isfinite(rays.s_in)[None], flat_off, nxp * nyp)  # -> empty corner
    xn, yn = camera.normalized_columns(), camera.normalized_rows()
    h = rays.horizontal_norm
    slope = yn[:, None] / h[None, :]
    top_q, bottom_q = _thresholds(rays.s_in.astype(np.float64), rays.s_out.astype(np.float64),
                                  slope)
    max_level = int(quantized_levels(world.lo, world.hi)[1].max(initial=0))
    last = last_useful_steps(top_q, bottom_q, max_level)
    return Scene(
        cells=jnp.asarray(packed.reshape(-1, packed.shape[-1])),
        offsets=jnp.asarray(np.transpose(flat_off, (2, 1, 0)), jnp.int32),
        s_in=jnp.asarray(rays.s_in),
        s_out=jnp.asarray(rays.s_out),
        top_q=jnp.asarray(top_q),
        bottom_q=jnp.asarray(bottom_q),
        slope=jnp.asarray(slope, jnp.float32),
        depth_per_s=jnp.asarray(np.sqrt(1 + xn[None] ** 2 + yn[:, None] ** 2) / h[None],
                                jnp.float32),
        padded_ny=nyp,
        bands=step_bands(last, top_q.shape[0]),
    )


def _entry_distance(slope, s_in, s_out, lo, hi):
    """Horizontal metres where a ray of `slope` enters [lo, hi], clipped to [s_in, s_out].

    Whether the ray meets the interval is decided beforehand by the exact integer test;
    this only places the entry point (the ground is the interval [0, 0]).
    """
    safe = jnp.where(slope == 0, 1.0, slope)
    first = jnp.minimum((FLIGHT_ALTITUDE_M - hi) / safe, (FLIGHT_ALTITUDE_M - lo) / safe)
    first = jnp.where(slope == 0, s_in, first)
    return jnp.clip(first, s_in, s_out)


@jax.jit
def first_meeting_step(scene: Scene, idx) -> jax.Array:
    """int16 `(W, H, B)`: first step whose cell meets each pixel's ray (S if none).

    idx: int32 `(S, W, B)` flat cell index along each column ray. Each band's cells are
    gathered in one pass (a scalar uint32 gather is fast; many small ones inside a loop are
    not); a scan over steps then keeps every operation an elementwise pass over
    `(W, rows, B)` with the batch as the long minor axis, which XLA vectorizes well on CPU.
    Each of `scene.bands` scans its steps over its rows only: the others meet nothing there.
    """
    steps, width, batch = idx.shape

    def step(best, xs):
        words_s, top, bottom, i = xs  # (W, B, words), (W, rows, 1) x 2, ()
        meets = None
        for j in range(words_s.shape[-1]):
            w = words_s[:, None, :, j]  # (W, 1, B)
            for shift in (0, 16):  # two slots per word: lo byte, then hi byte
                lo, hi = (w >> shift) & 0xFF, (w >> (shift + 8)) & 0xFF
                m = (hi >= top) & (lo < bottom)
                meets = m if meets is None else meets | m
        return jnp.minimum(best, jnp.where(meets, i, jnp.int16(steps))), None

    height = scene.image_shape[0]
    first = None
    for s0, s1, r0, r1 in scene.bands:
        words = jnp.take(scene.cells, idx[s0:s1], axis=0, mode="clip")  # (s, W, B, words)
        xs = (words, scene.top_q[s0:s1, :, r0:r1, None].astype(jnp.uint32),
              scene.bottom_q[s0:s1, :, r0:r1, None].astype(jnp.uint32),
              jnp.arange(s0, s1, dtype=jnp.int16))
        init = jnp.full((width, r1 - r0, batch), steps, jnp.int16)
        band, _ = jax.lax.scan(step, init, xs)
        band = jnp.pad(band, ((0, 0), (r0, height - r1), (0, 0)), constant_values=steps)
        first = band if first is None else jnp.minimum(first, band)
    return first


def _flat_take(array, *index):
    """`array[index]` for integer index arrays, as one 1-D gather (XLA:CPU's general
    multi-dimensional gather is several times slower)."""
    flat = jnp.zeros_like(index[0])
    for size, i in zip(array.shape, index, strict=True):
        flat = flat * size + i
    return jnp.take(array.reshape(-1), flat, mode="clip")


def render_batch(scene: Scene, ix, iy, heading_index) -> jax.Array:
    """uint8 `(B, H, W)` depth images for int arrays `(B,)` of cells and heading indices 0-3.

    Two compiled programs: the rays' cell indices, then the march and the depths (in one
    program XLA folds the index arithmetic into every band's gather, which halves the rate).
    """
    first = first_meeting_step(scene, ray_cells(scene, ix, iy, heading_index))
    return _render_from_first(scene, first, ix, iy, heading_index)


@jax.jit
def ray_cells(scene: Scene, ix, iy, heading_index) -> jax.Array:
    """int32 `(S, W, B)` flat padded-cell index of every step of every column ray."""
    return scene.flat_index(ix, iy) + jnp.take(scene.offsets, heading_index, axis=2)


@jax.jit
def _render_from_first(scene: Scene, first, ix, iy, heading_index) -> jax.Array:
    height, width = scene.image_shape
    steps = scene.s_in.shape[1]
    base = scene.flat_index(ix, iy)  # (B,)
    first = jnp.transpose(first, (2, 1, 0)).astype(jnp.int32)  # (B, H, W)
    step = jnp.minimum(first, steps - 1)
    cols = jnp.arange(width)[None, None, :]
    rows = jnp.arange(height)[None, :, None]
    hit_cell = base[:, None, None] + _flat_take(scene.offsets, step, cols,
                                                heading_index[:, None, None])  # (B, H, W)
    q_lo, q_hi = unpack_levels(jnp.take(scene.cells, hit_cell, axis=0, mode="clip"))
    top = _flat_take(scene.top_q, step, cols, rows)[..., None]  # (B, H, W, 1)
    bottom = _flat_take(scene.bottom_q, step, cols, rows)[..., None]
    meets = (q_hi >= top) & (q_lo < bottom) & (first < steps)[..., None]  # (B, H, W, K)
    entry = _entry_distance(scene.slope[..., None], _flat_take(scene.s_in, cols, step)[..., None],
                            _flat_take(scene.s_out, cols, step)[..., None],
                            q_lo.astype(jnp.float32) * HEIGHT_STEP_M,
                            q_hi.astype(jnp.float32) * HEIGHT_STEP_M)
    s_obs = jnp.where(meets, entry, jnp.inf).min(-1)
    s_ground = jnp.where(scene.slope > 0, FLIGHT_ALTITUDE_M / jnp.where(
        scene.slope > 0, scene.slope, 1.0), jnp.inf)
    depth = jnp.minimum(s_obs, s_ground) * scene.depth_per_s
    depth = jnp.clip(jnp.where(jnp.isfinite(depth), depth, DEPTH_MAX_M), DEPTH_MIN_M, DEPTH_MAX_M)
    return jnp.floor(depth + 0.5).astype(jnp.uint8)


def render_one(scene: Scene, ix: int, iy: int, heading_index: int) -> jax.Array:
    """uint8 `(H, W)` depth image for the camera at cell [ix, iy] facing heading index 0-3."""
    as_batch = lambda v: jnp.asarray([v], jnp.int32)
    return render_batch(scene, as_batch(ix), as_batch(iy), as_batch(heading_index))[0]
