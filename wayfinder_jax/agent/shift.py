"""The random-shift augmentation of the replay sampler (`replay.sample_batch`, `shift_pixels`).

DrQ's image augmentation (Kostrikov, Yarats and Fergus 2020, "Image Augmentation Is All You
Need"): each sampled observation's depth frames are moved together by a random whole number
of pixels, at most `pad` in each direction, the edges replicated. The paper trains without
it (docs/fidelity.md); candidate C3 of issue 38 tries it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def shift_offsets(key, batch: int, pad: int) -> jax.Array:
    """int32 `(2, B)`: each sample's row and column shift, uniform in -pad..pad."""
    return jax.random.randint(key, (2, batch), -pad, pad + 1)


def shift_frames(depth: jax.Array, dy: jax.Array, dx: jax.Array, pad: int) -> jax.Array:
    """`depth` `(B, tau, H, W)` with sample b's frames moved by `(dy_b, dx_b)` `(B,)`, each in
    -pad..pad: out[b, t, i, j] = depth[b, t, clip(i + dy_b), clip(j + dx_b)] (rows and
    columns clipped to the image: the edge replicated)."""
    height, width = depth.shape[-2:]
    padded = jnp.pad(depth, ((0, 0), (0, 0), (pad, pad), (pad, pad)), mode="edge")

    def crop(frames, y, x):
        return jax.lax.dynamic_slice(frames, (0, y + pad, x + pad),
                                     (frames.shape[0], height, width))

    return jax.vmap(crop)(padded, dy, dx)


def random_shift(key, depth: jax.Array, pad: int) -> jax.Array:
    """`depth` `(B, tau, H, W)`, each sample's frames moved together by a random shift of
    at most `pad` pixels a direction (`shift_offsets`, `shift_frames`); `pad` 0: unchanged."""
    if pad == 0:
        return depth
    dy, dx = shift_offsets(key, depth.shape[0], pad)
    return shift_frames(depth, dy, dx, pad)
