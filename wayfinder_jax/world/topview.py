"""Top-view drawings of maps (y up: image row 0 is the northern edge, max y)."""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from wayfinder_jax.base.config import FLIGHT_BAND_M
from wayfinder_jax.world.maps import TERRAIN_COLOURS, Map

BLOCK_LOW = np.array((120, 40, 30), np.float32)  # blocking, 2 m tall
BLOCK_HIGH = np.array((255, 235, 200), np.float32)  # blocking, >= 120 m tall
LOW_TINT = np.array((240, 200, 60), np.float32)  # non-blocking, below the flight band
OVER_TINT = np.array((40, 200, 200), np.float32)  # non-blocking, above the flight band
VIEW_START_RGB = (30, 80, 230)
GOAL_RGB = (255, 215, 0)
WAYPOINT_RGB = (255, 0, 0)
OUTLINE_RGB = (0, 0, 0)
VIEW_PATH_RGB = (40, 170, 60)
DRONE_RGB = (255, 255, 255)
"""Marker colours shared by every episode drawing for people (`episode_frame`,
closedloop.figures); the waypoint's red is the state map's too (`highlevel.statemap`
imports it). The start and the path are not the state map's (the paper's green start,
purple path, which the model is told of): a top view draws them
over terrain colours, and golden/gym_render_mini.png pins these."""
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
    low = (nonempty & (m.hi <= FLIGHT_BAND_M[0])).any(-1) & ~blocked
    over = (nonempty & (m.lo >= FLIGHT_BAND_M[1])).any(-1) & ~blocked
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
    rgb = top_view_rgb(m)  # uint8 (H, W, 3): Pillow reads RGB (a mode argument warns in 11.3)
    img = Image.fromarray(np.ascontiguousarray(rgb[:, ::-1].transpose(1, 0, 2)))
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


def crop_top_view(m: Map, box, scale: int) -> Image.Image:
    """The top view (no legend) of the inclusive world box `box` (a `Region`), `scale` px
    per metre, nearest upscaling."""
    bx0, _, _, by1 = m.bounds
    left, top = box.x0 - bx0, by1 - box.y1
    crop = render_top_view(m, legend=False).crop(
        (left, top, left + box.shape[0], top + box.shape[1]))
    return crop.resize((crop.width * scale, crop.height * scale), Image.NEAREST)


def episode_frame(view: Image.Image, box, scale: int, trajectory, goal, target) -> np.ndarray:
    """uint8 `(H, W, 3)`: `view` (a `crop_top_view` of `box` at `scale`) with the flown path
    (`trajectory` float `(T, 3)` x, y, heading_deg, oldest first; the first pose is the
    start), the goal, the target (when it is not the goal) and the drone, a triangle
    pointing along its heading."""
    image = view.copy()
    draw = ImageDraw.Draw(image)

    def px(x, y):
        return (x - box.x0 + 0.5) * scale, (box.y1 - y + 0.5) * scale

    r = max(3, scale)
    points = [px(x, y) for x, y, _ in trajectory]
    if len(points) > 1:
        draw.line(points, fill=VIEW_PATH_RGB, width=max(1, scale // 2))
    u, v = points[0]
    draw.rectangle((u - r, v - r, u + r, v + r), fill=VIEW_START_RGB, outline=OUTLINE_RGB)
    u, v = px(*goal)
    draw.ellipse((u - r, v - r, u + r, v + r), fill=GOAL_RGB, outline=OUTLINE_RGB)
    if not np.allclose(goal, target):
        u, v = px(*target)
        draw.polygon([(u, v - r), (u + r, v + r), (u - r, v + r)], fill=WAYPOINT_RGB,
                     outline=OUTLINE_RGB)
    x, y, heading = trajectory[-1]
    u, v = px(x, y)
    angle = np.deg2rad(heading)
    ahead = np.array([np.cos(angle), -np.sin(angle)])  # image rows grow southwards
    side = np.array([-ahead[1], ahead[0]])
    tip, base = np.array([u, v]) + 2 * r * ahead, np.array([u, v]) - r * ahead
    draw.polygon([tuple(tip), tuple(base + r * side), tuple(base - r * side)], fill=DRONE_RGB,
                 outline=OUTLINE_RGB)
    return np.asarray(image, np.uint8)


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
