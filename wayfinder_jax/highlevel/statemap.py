"""Visual state map M_t (paper section V-B): the ternary map plus markers, as PNG bytes.

Bottom to top: free black, obstacles white, unknown gray; path history (purple lines and
circles), previous waypoints (red triangles), start (green cross), robot (blue square), target
(yellow star); x and y axes with ticks every 40 m labelled in world metres; y up. Colours are
the released code's. Square (896 x 896 by default, Gemma 3's fixed input), opaque, Pillow's
bundled bitmap font. Drawn as palette indices (one byte a pixel; every colour is one of
`_COLOURS`) and written here as an indexed PNG (colour type 3: Up filter, zlib level 1,
run-length strategy): 3.6 ms a map instead of 13.3 ms for the same picture drawn and written
as RGB, and its pixels decode to exactly those RGB values (every PNG decoder expands the
palette: PIL, Ollama's Go image/png, vLLM's RGB conversion); the pixels depend only on the
inputs.
"""

from __future__ import annotations

import functools
import math
import struct
import zlib
from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from wayfinder_jax.base.config import STATE_MAP_SIZE_PX
from wayfinder_jax.world.topview import WAYPOINT_RGB

TICK_SPACING_M = 40
PNG_COMPRESS_LEVEL = 1

UNKNOWN_RGB = (128, 128, 128)
FREE_RGB = (0, 0, 0)
OCCUPIED_RGB = (255, 255, 255)
TRAJECTORY_RGB = (0x80, 0x00, 0x80)
START_RGB = (0x39, 0xFF, 0x14)
ROBOT_RGB = (0x00, 0x00, 0x8B)
TARGET_RGB = (0xFF, 0xFF, 0x00)
BACKGROUND_RGB = (255, 255, 255)
AXIS_RGB = (0, 0, 0)

_COLOURS = (UNKNOWN_RGB, FREE_RGB, OCCUPIED_RGB, TRAJECTORY_RGB, WAYPOINT_RGB, START_RGB, ROBOT_RGB,
            TARGET_RGB)
"""The palette: index = ternary value + 1 for the first three; every colour drawn is one of
these (the background is the obstacles' white, the axes the free cells' black)."""
UNKNOWN, FREE, OCCUPIED, TRAJECTORY, WAYPOINT, START, ROBOT, TARGET = range(len(_COLOURS))
BACKGROUND, AXIS = _COLOURS.index(BACKGROUND_RGB), _COLOURS.index(AXIS_RGB)
_PALETTE = [c for rgb in _COLOURS for c in rgb]


def bitmap_font() -> ImageFont.ImageFont:
    """Pillow's bundled bitmap font (pixels independent of the FreeType build)."""
    loader = getattr(ImageFont, "load_default_imagefont", None)
    return loader() if loader is not None else ImageFont.load_default()


class _Frame:
    """World metres -> canvas pixels for a map of `(nx, ny)` cells drawn into a square plot."""

    def __init__(self, shape: tuple[int, int], origin: tuple[int, int], size: int):
        self.nx, self.ny = shape
        self.x0, self.y0 = origin
        scale = max(size // 112, 1)  # 8 at 896
        self.left, self.right = 8 * scale, 3 * scale
        self.top, self.bottom = 2 * scale, 8 * scale
        plot = size - max(self.left + self.right, self.top + self.bottom)
        cell = plot / max(self.nx, self.ny)
        self.pw, self.ph = max(round(self.nx * cell), 1), max(round(self.ny * cell), 1)
        self.top += plot - self.ph  # keep the plot flush with the x axis
        self.marker = max(size / 112.0, 2.0)  # 8 px at 896
        self.text_scale = 2 if size >= 640 else 1  # bitmap font upscaling (nearest)

    def px(self, x: float, y: float) -> tuple[float, float]:
        u = self.left + (x - self.x0 + 0.5) * self.pw / self.nx
        v = self.top + self.ph - (y - self.y0 + 0.5) * self.ph / self.ny
        return u, v


def _map_image(global_map: np.ndarray, frame: _Frame) -> Image.Image:
    """The ternary map `[ix, iy]` as a palette plot image `pw x ph` with y up (nearest
    sampling)."""
    codes = np.clip(np.asarray(global_map).astype(np.int16) + 1, 0, 2).astype(np.uint8)
    small = Image.fromarray(np.ascontiguousarray(codes.T[::-1]))  # uint8 2-D: "L"; north first
    return small.resize((frame.pw, frame.ph), Image.Resampling.NEAREST)


def _text(canvas: Image.Image, xy: tuple[float, float], s: str, anchor: str,
          scale: int) -> None:
    """Pillow's bitmap font, upscaled by `scale` (nearest); anchor 'n' (top centre) or 'e'
    (right middle)."""
    font = bitmap_font()
    x0, y0, x1, y1 = font.getbbox(s)
    w, h = x1, y1
    stamp = Image.new("L", (w, h), 0)
    ImageDraw.Draw(stamp).text((0, 0), s, fill=255, font=font)
    stamp = stamp.resize((w * scale, h * scale), Image.Resampling.NEAREST)
    sw, sh = stamp.size
    if anchor == "n":
        pos = (round(xy[0] - sw / 2), round(xy[1]))
    else:
        pos = (round(xy[0] - sw), round(xy[1] - sh / 2))
    canvas.paste(AXIS, (*pos, pos[0] + sw, pos[1] + sh), stamp)


def _axes(canvas: Image.Image, draw: ImageDraw.ImageDraw, frame: _Frame) -> None:
    left, top, right, bottom = frame.left, frame.top, frame.left + frame.pw, frame.top + frame.ph
    draw.line([(left - 1, top), (left - 1, bottom), (right, bottom)], fill=AXIS, width=2)
    tick = max(round(frame.marker * 0.75), 3)
    for v in range(math.ceil(frame.x0 / TICK_SPACING_M) * TICK_SPACING_M,
                   frame.x0 + frame.nx, TICK_SPACING_M):
        u = round(frame.px(v, frame.y0)[0])
        draw.line([(u, bottom), (u, bottom + tick)], fill=AXIS, width=2)
        _text(canvas, (u, bottom + tick + 2), str(v), "n", frame.text_scale)
    for v in range(math.ceil(frame.y0 / TICK_SPACING_M) * TICK_SPACING_M,
                   frame.y0 + frame.ny, TICK_SPACING_M):
        w = round(frame.px(frame.x0, v)[1])
        draw.line([(left - 1 - tick, w), (left - 1, w)], fill=AXIS, width=2)
        _text(canvas, (left - tick - 4, w), str(v), "e", frame.text_scale)


@functools.lru_cache(maxsize=8)
def _background(shape: tuple[int, int], x0: int, y0: int, size: int, axes: bool) -> Image.Image:
    """The white canvas with the axes and tick labels (cached; callers copy it)."""
    frame = _Frame(shape, (x0, y0), size)
    canvas = Image.new("L", (size, size), BACKGROUND)  # palette indices
    if axes:
        _axes(canvas, ImageDraw.Draw(canvas), frame)
    return canvas


def _star(cx: float, cy: float, r_out: float, r_in: float) -> list[tuple[float, float]]:
    pts = []
    for k in range(10):
        r = r_out if k % 2 == 0 else r_in
        a = math.pi / 2 + k * math.pi / 5
        pts.append((cx + r * math.cos(a), cy - r * math.sin(a)))
    return pts


def render_state_map(global_map, *, robot: Sequence[float], target: Sequence[float],
                     start: Sequence[float] | None,
                     trajectory: Sequence[Sequence[float]] | None = (),
                     waypoints: Sequence[Sequence[float]] | None = (),
                     origin: tuple[int, int], size: int = STATE_MAP_SIZE_PX,
                     axes: bool = True) -> bytes:
    """PNG bytes of the state map.

    `global_map`: ternary int8 `(NX, NY)` indexed `[x - origin[0], y - origin[1]]`;
    `robot`: `(x, y[, heading])`; `target`, `start`: `(x, y)`; `trajectory` (the path
    history): `(x, y[, theta])` poses oldest first; `waypoints`: earlier waypoints `(x, y)`;
    all in world metres. Pass empty (or None) `trajectory` / `waypoints` to leave them off
    (ablations V and VII), and `start=None` to leave the cross off. Markers off the map are
    drawn where they fall.
    """
    global_map = np.asarray(global_map)
    if global_map.ndim != 2:
        raise ValueError(f"global_map must be 2-D (NX, NY), got shape {global_map.shape}")
    frame = _Frame(global_map.shape, (int(origin[0]), int(origin[1])), int(size))
    canvas = _background(global_map.shape, frame.x0, frame.y0, int(size), axes).copy()
    canvas.paste(_map_image(global_map, frame), (frame.left, frame.top))
    draw = ImageDraw.Draw(canvas)
    m = frame.marker

    pts = [frame.px(p[0], p[1]) for p in (() if trajectory is None else trajectory)]
    if len(pts) > 1:
        draw.line(pts, fill=TRAJECTORY, width=max(round(m / 4), 1), joint="curve")
    r = max(m * 0.4, 1.5)
    for u, v in pts:
        draw.ellipse([u - r, v - r, u + r, v + r], fill=TRAJECTORY)
    for w in () if waypoints is None else waypoints:
        u, v = frame.px(w[0], w[1])
        draw.polygon([(u, v - m), (u - m, v + 0.8 * m), (u + m, v + 0.8 * m)], fill=WAYPOINT)
    if start is not None:
        u, v = frame.px(start[0], start[1])
        arm, half = m * 1.1, max(m * 0.3, 1.0)
        draw.rectangle([u - arm, v - half, u + arm, v + half], fill=START)
        draw.rectangle([u - half, v - arm, u + half, v + arm], fill=START)
    u, v = frame.px(robot[0], robot[1])
    draw.rectangle([u - m * 0.8, v - m * 0.8, u + m * 0.8, v + m * 0.8], fill=ROBOT)
    u, v = frame.px(target[0], target[1])
    draw.polygon(_star(u, v, m * 1.5, m * 0.6), fill=TARGET)

    return encode_png(np.asarray(canvas), _PALETTE)


def _chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(
        ">I", zlib.crc32(tag + data) & 0xFFFFFFFF)


def encode_png(indices: np.ndarray, palette: Sequence[int],
               level: int = PNG_COMPRESS_LEVEL) -> bytes:
    """A standard 8-bit indexed PNG of `indices (H, W) uint8` into `palette` (flat RGB
    triples): "Up" filter on every row but the first, zlib at `level` with the run-length
    strategy (the map is mostly flat colour)."""
    rows = np.ascontiguousarray(indices, np.uint8)
    h, w = rows.shape
    raw = np.empty((h, w + 1), np.uint8)
    raw[:, 0] = 2  # filter type Up
    raw[0, 0] = 0
    raw[0, 1:] = rows[0]
    np.subtract(rows[1:], rows[:-1], out=raw[1:, 1:])  # uint8 wrap-around, as PNG specifies
    z = zlib.compressobj(level, zlib.DEFLATED, 15, 9, zlib.Z_RLE)
    idat = z.compress(raw) + z.flush()
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 3, 0, 0, 0)  # 8-bit indexed colour, no interlace
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"PLTE", bytes(palette))
            + _chunk(b"IDAT", idat) + _chunk(b"IEND", b""))
