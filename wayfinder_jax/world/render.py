"""Vectorized JAX depth rendering over a map of obstacle height intervals.

Per image column the horizontal ray is fixed (`raytable`), so for each ray step and each
pixel of the column, the heights the pixel's 3D ray spans over that cell are known in
advance. Heights are quantized to 0.5 m, which turns "the ray meets the interval [lo, hi]"
into two uint8 comparisons against per-(step, column, row) thresholds: `hi >= top_q` and
`lo < bottom_q`. The first step that satisfies them for a pixel is its hit (XLA fuses the
comparison and the min over steps into one vectorized loop); the exact entry distance is
then solved for that one cell, and compared with the ground plane at 0 m.
Perspective depth = metres along the ray, clipped to [1, 255], rounded to uint8.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from wayfinder_jax.config import DEPTH_MAX_M, DEPTH_MIN_M, FLIGHT_ALTITUDE_M, Camera
from wayfinder_jax.world.maps import Map
from wayfinder_jax.world.raytable import column_ray_table, world_offsets

PAD = int(DEPTH_MAX_M) + 2  # empty cells around the map so every ray gather is in range


HEIGHT_STEP_M = 0.5
MAX_LEVEL = 254
"""Heights are quantized to 0.5 m levels 0..254 (<= 127 m) for rendering; level 255 is the
"never" sentinel of the thresholds."""


def quantize_heights(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """uint8 `(NX, NY, 2K)`: levels lo0, hi0, lo1, hi1, ...; empty slots become (0, 0)."""
    q = lambda a: np.clip(np.floor(a / HEIGHT_STEP_M + 0.5), 0, MAX_LEVEL).astype(np.uint8)
    present = hi > lo
    out = np.stack([np.where(present, q(lo), 0), np.where(present, q(hi), 0)], -1)
    return out.reshape(lo.shape[:2] + (2 * lo.shape[-1],)).astype(np.uint8)


@struct.dataclass
class Scene:
    """Device arrays for rendering one map with one camera.

    levels: uint8 `(NXp * NYp, 2K)` quantized padded intervals (NXp = NX + 2 PAD);
    offsets: int32 `(4, W, S)` flat cell offsets per heading (padded steps point past the
    end, which clips to an empty corner cell); s_in, s_out: float32 `(W, S)`;
    top_q, bottom_q: uint8 `(S, W, H)` thresholds: the pixel's ray meets [lo, hi] over the
    step's cell iff `hi_q >= top_q` and `lo_q < bottom_q`; slope: float32 `(H, W)` height
    lost per horizontal metre; depth_per_s: float32 `(H, W)` depth per horizontal metre.
    """

    levels: jax.Array
    offsets: jax.Array
    s_in: jax.Array
    s_out: jax.Array
    top_q: jax.Array
    bottom_q: jax.Array
    slope: jax.Array
    depth_per_s: jax.Array
    padded_ny: int = struct.field(pytree_node=False)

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


def make_scene(world: Map, camera: Camera) -> Scene:
    """Quantize and pad the map, and precompute the camera's column rays and thresholds."""
    rays = column_ray_table(camera)
    levels = np.pad(quantize_heights(world.lo, world.hi), ((PAD, PAD), (PAD, PAD), (0, 0)))
    nxp, nyp = levels.shape[:2]
    off = world_offsets(rays)
    flat_off = off[..., 0] * nyp + off[..., 1]
    flat_off = np.where(np.isfinite(rays.s_in)[None], flat_off, nxp * nyp)  # -> empty corner
    xn, yn = camera.normalized_columns(), camera.normalized_rows()
    h = rays.horizontal_norm
    slope = yn[:, None] / h[None, :]
    top_q, bottom_q = _thresholds(rays.s_in.astype(np.float64), rays.s_out.astype(np.float64),
                                  slope)
    return Scene(
        levels=jnp.asarray(levels.reshape(-1, levels.shape[-1])),
        offsets=jnp.asarray(flat_off, jnp.int32),
        s_in=jnp.asarray(rays.s_in),
        s_out=jnp.asarray(rays.s_out),
        top_q=jnp.asarray(top_q),
        bottom_q=jnp.asarray(bottom_q),
        slope=jnp.asarray(slope, jnp.float32),
        depth_per_s=jnp.asarray(np.sqrt(1 + xn[None] ** 2 + yn[:, None] ** 2) / h[None],
                                jnp.float32),
        padded_ny=nyp,
    )


def _entry_distance(slope, s_in, s_out, lo, hi):
    """Horizontal metres where a ray of `slope` enters [lo, hi] within [s_in, s_out], else inf."""
    safe = jnp.where(slope == 0, 1.0, slope)
    a = (FLIGHT_ALTITUDE_M - hi) / safe
    b = (FLIGHT_ALTITUDE_M - lo) / safe
    level = (lo <= FLIGHT_ALTITUDE_M) & (FLIGHT_ALTITUDE_M <= hi)
    first = jnp.where(slope == 0, jnp.where(level, -jnp.inf, jnp.inf), jnp.minimum(a, b))
    last = jnp.where(slope == 0, jnp.where(level, jnp.inf, -jnp.inf), jnp.maximum(a, b))
    enter = jnp.maximum(first, s_in)
    ok = (hi > lo) & (enter <= jnp.minimum(last, s_out))
    return jnp.where(ok, enter, jnp.inf)


def _first_meeting_step(scene: Scene, idx) -> jax.Array:
    """int16 `(B, W, H)`: first step whose cell meets each pixel's ray (S if none).

    idx: int32 `(S, B, W)` flat cell index along each column ray. A scan over steps keeps
    every operation an elementwise pass over `(B, W, H)`, which XLA vectorizes well on CPU.
    """
    steps, batch, width = idx.shape
    height = scene.image_shape[0]

    def step(first, xs):
        idx_s, top, bottom, i = xs  # (B, W), (W, H), (W, H), ()
        q_s = jnp.take(scene.levels, idx_s, axis=0, mode="clip")  # (B, W, 2K)
        meets = None
        for k in range(q_s.shape[-1] // 2):
            m = (q_s[:, :, 2 * k + 1, None] >= top) & (q_s[:, :, 2 * k, None] < bottom)
            meets = m if meets is None else meets | m
        return jnp.minimum(first, jnp.where(meets, i, jnp.int16(steps))), None

    init = jnp.full((batch, width, height), steps, jnp.int16)
    ids = jnp.arange(steps, dtype=jnp.int16)
    first, _ = jax.lax.scan(step, init, (idx, scene.top_q, scene.bottom_q, ids))
    return first


@jax.jit
def render_batch(scene: Scene, ix, iy, heading_index) -> jax.Array:
    """uint8 `(B, H, W)` depth images for int arrays `(B,)` of cells and heading indices 0-3."""
    steps = scene.s_in.shape[1]
    idx = scene.flat_index(ix, iy)[:, None, None] + scene.offsets[heading_index]  # (B, W, S)
    first = _first_meeting_step(scene, jnp.moveaxis(idx, 2, 0))  # (B, W, H)
    first = jnp.swapaxes(first, 1, 2).astype(jnp.int32)  # (B, H, W)
    step = jnp.minimum(first, steps - 1)
    cols = jnp.arange(scene.image_shape[1])[None, None, :]
    hit_idx = jnp.take_along_axis(idx, jnp.swapaxes(step, 1, 2), axis=2)  # (B, W, H)
    hit_q = jnp.take(scene.levels, jnp.swapaxes(hit_idx, 1, 2), axis=0, mode="clip")
    hit_q = hit_q.astype(jnp.float32) * HEIGHT_STEP_M  # (B, H, W, 2K)
    s_obs = _entry_distance(scene.slope[..., None], scene.s_in[cols, step][..., None],
                            scene.s_out[cols, step][..., None], hit_q[..., 0::2],
                            hit_q[..., 1::2]).min(-1)
    s_obs = jnp.where(first < steps, s_obs, jnp.inf)
    s_ground = jnp.where(scene.slope > 0, FLIGHT_ALTITUDE_M / jnp.where(
        scene.slope > 0, scene.slope, 1.0), jnp.inf)
    depth = jnp.minimum(s_obs, s_ground) * scene.depth_per_s
    depth = jnp.clip(jnp.where(jnp.isfinite(depth), depth, DEPTH_MAX_M), DEPTH_MIN_M, DEPTH_MAX_M)
    return jnp.floor(depth + 0.5).astype(jnp.uint8)


def render_one(scene: Scene, ix: int, iy: int, heading_index: int) -> jax.Array:
    """uint8 `(H, W)` depth image for the camera at cell [ix, iy] facing heading index 0-3."""
    as_batch = lambda v: jnp.asarray([v], jnp.int32)
    return render_batch(scene, as_batch(ix), as_batch(iy), as_batch(heading_index))[0]
