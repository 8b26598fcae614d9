"""Top-view drawings of maps (y up: image row 0 is the northern edge, max y)."""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from wayfinder_jax.world.maps import TERRAIN_COLOURS, Map

BLOCK_LOW = np.array((120, 40, 30), np.float32)  # blocking, 2 m tall
BLOCK_HIGH = np.array((255, 235, 200), np.float32)  # blocking, >= 120 m tall
LOW_TINT = np.array((240, 200, 60), np.float32)  # non-blocking, below the flight band
OVER_TINT = np.array((40, 200, 200), np.float32)  # non-blocking, above the flight band
LEGEND = (
    ("blocks flight (dark = low, light = tall)", (180, 100, 70)),
    ("overhang above 6 m (does not block)", tuple(OVER_TINT.astype(int))),
    ("low obstacle below 2 m (does not block)", tuple(LOW_TINT.astype(int))),
)


def top_view_rgb(m: Map) -> np.ndarray:
    """uint8 (NX, NY, 3) colours indexed `[ix, iy]` (not yet flipped for display)."""
    lut = np.zeros((256, 3), np.float32)
    for k, rgb in TERRAIN_COLOURS.items():
        lut[k] = rgb
    rgb = lut[m.terrain]
    nonempty = m.hi > m.lo
    blocked = m.blocked()
    low = (nonempty & (m.hi <= 2.0)).any(-1) & ~blocked
    over = (nonempty & (m.lo >= 6.0)).any(-1) & ~blocked
    rgb[low] = 0.35 * rgb[low] + 0.65 * LOW_TINT
    # overhangs: tint, with a checker so they read as "see-through" next to solids
    ix, iy = np.indices(m.shape)
    checker = ((ix + iy) % 2 == 0)[..., None]
    rgb[over] = np.where(checker[over], 0.3 * rgb[over] + 0.7 * OVER_TINT,
                         0.6 * rgb[over] + 0.4 * OVER_TINT)
    top = m.height_top()
    t = np.clip(np.log(np.maximum(top, 2.0) / 2.0) / np.log(60.0), 0, 1)[..., None]
    shade = (1 - t) * BLOCK_LOW + t * BLOCK_HIGH
    rgb = np.where(blocked[..., None], shade, rgb)
    return np.clip(rgb, 0, 255).astype(np.uint8)


def render_top_view(m: Map, scale: int = 1, legend: bool = True) -> Image.Image:
    """PIL RGB image of `m` seen from above: north up, east right, `scale` px per metre.

    Terrain uses `TERRAIN_COLOURS`; blocking cells are shaded dark red (2 m) to pale
    (tall); overhangs (non-blocking, above 6 m) are cyan-checkered; low obstacles
    (non-blocking, below 2 m) are yellow. With `legend`, a strip below names the colours
    and the world bounds.
    """
    rgb = top_view_rgb(m)
    img = Image.fromarray(np.ascontiguousarray(rgb[:, ::-1].transpose(1, 0, 2)), "RGB")
    if scale != 1:
        img = img.resize((img.width * scale, img.height * scale), Image.NEAREST)
    if not legend:
        return img
    line = 12
    strip = line * (len(LEGEND) + 1) + 6
    out = Image.new("RGB", (max(img.width, 260), img.height + strip), (255, 255, 255))
    out.paste(img, (0, 0))
    draw = ImageDraw.Draw(out)
    y = img.height + 3
    x0, y0, x1, y1 = m.bounds
    draw.text((2, y), f"{m.name}: x [{x0}, {x1}] east, y [{y0}, {y1}] north (up), 1 cell = 1 m",
              fill=(0, 0, 0))
    for label, colour in LEGEND:
        y += line
        draw.rectangle((2, y + 1, 10, y + 9), fill=colour, outline=(0, 0, 0))
        draw.text((14, y), label, fill=(0, 0, 0))
    return out


def depth_strip(images: np.ndarray, upscale: int = 4) -> Image.Image:
    """uint8 depth images `(B, H, W)` (metres, 255 = no return) side by side, near = bright
    on a log scale, each with a 2-pixel black border, upscaled `upscale` x."""
    tiles = []
    for d in np.asarray(images, np.float32):
        shade = (255 * (1 - np.log(np.maximum(d, 1.0)) / np.log(255))).astype(np.uint8)
        tiles.append(np.pad(shade, 2))
    strip = np.concatenate(tiles, axis=1)
    return Image.fromarray(strip).resize((strip.shape[1] * upscale, strip.shape[0] * upscale),
                                         Image.NEAREST)
