"""Figures of closed-loop episode records, and exact replays of what the loop sent.

    trajectory_figure(world, records).save("trajectories.png")
    episode_figure(grid, world, record).save("episode.png")
    png = query_image(grid, world, record, 0)  # sha256 == record.queries[0].image_sha256

The replay rebuilds a query from the record alone: the ray-traced map is `raytrace_grid_update`
applied to the cached depth frame of every trajectory pose up to the query's step, and the
context (pose, path, goal, start, attempted waypoints) comes from the trajectory, the
goal and the earlier queries, so the PNG is byte for byte the one the model saw.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import astuple
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image, ImageDraw

from wayfinder_jax.base.config import get_preset
from wayfinder_jax.closedloop.driver import ground_truth_region
from wayfinder_jax.closedloop.records import EpisodeRecord
from wayfinder_jax.closedloop.settings import WayFinderConfig
from wayfinder_jax.highlevel.llm import QueryContext
from wayfinder_jax.highlevel.prompt import build_query_from_context, get_ablation
from wayfinder_jax.highlevel.raytrace import UNKNOWN, raytrace_grid_update
from wayfinder_jax.highlevel.statemap import bitmap_font
from wayfinder_jax.world.grid import Region
from wayfinder_jax.world.topview import (
    GOAL_RGB,
    OUTLINE_RGB,
    VIEW_START_RGB,
    WAYPOINT_RGB,
    crop_top_view,
)

TARGET_SIDE_PX = 1000
"""The automatic scale makes a figure's longer side about this long (whole pixels per
metre, nearest upscaling)."""
EPISODE_MARGIN_M = 10
"""`episode_figure` crops to the episode's extent plus this margin."""
SUCCESS_RGB = (40, 170, 60)
FAILURE_RGB = (220, 40, 40)
TRIGGER_RGB = (255, 0, 255)
REJECTED_RGB = (200, 0, 0)
PAPER_RGB = (255, 255, 255)
LEGEND = (
    ("success", "line_success"), ("failure", "line_failure"), ("start", "start"),
    ("goal", "goal"), ("trigger (stall)", "trigger"), ("accepted waypoint", "waypoint"),
    ("rejected waypoint", "rejected"),
)
LINE_PX = 12
"""Height of one legend text line (Pillow's bitmap font)."""


# ---------------------------------------------------------------- replay


def _region_of(record: EpisodeRecord) -> Region:
    return Region(*(int(v) for v in record.region))


def _check_grid(grid, record: EpisodeRecord) -> None:
    region = _region_of(record)
    if grid.region != region:
        raise ValueError(f"episode {record.index} ran on region {record.region}"
                         f" but the grid covers {grid.region}")
    if record.map != grid.map_name:
        raise ValueError(f"episode {record.index} ran on map {record.map!r} but the "
                         f"grid is of map {grid.map_name!r}")


@partial(jax.jit, static_argnames=("camera", "origin", "shape"))
def _replay(depth: jax.Array, poses: jax.Array, count: jax.Array, camera,
            origin: tuple[int, int], shape: tuple[int, int]) -> jax.Array:
    """int8 `shape` map after the first `count` frames of depth `(T, H, W)` at poses
    `(T, 3)` (T padded; frames past `count` are ignored)."""
    def body(i, global_map):
        return raytrace_grid_update(global_map, depth[i], poses[i], camera, origin)

    return jax.lax.fori_loop(0, count, body, jnp.full(shape, UNKNOWN, jnp.int8))


def replay_global_map(grid, record: EpisodeRecord, step: int) -> np.ndarray:
    """int8 `(NX, NY)` ray-traced map the loop held at `step` (0 = after the start frame):
    every trajectory pose up to and including `step`, in order, from all-unknown."""
    _check_grid(grid, record)
    trajectory = np.asarray(record.trajectory, np.float64).reshape(-1, 3)
    if not 0 <= step < len(trajectory):
        raise ValueError(f"step {step} is out of range: episode {record.index} has "
                         f"steps 0..{len(trajectory) - 1}")
    poses = trajectory[:step + 1]
    states = grid.states_of(poses[:, 0], poses[:, 1], poses[:, 2])
    padded = max(8, 1 << (len(states) - 1).bit_length())  # few compiled lengths
    depth = np.zeros((padded, *grid.depth.shape[1:]), grid.depth.dtype)
    depth[:len(states)] = grid.depth[states]
    pose_pad = np.zeros((padded, 3), np.float32)
    pose_pad[:len(states)] = poses
    r = grid.region
    out = _replay(jnp.asarray(depth), jnp.asarray(pose_pad), jnp.int32(len(states)),
                  get_preset(grid.preset).camera, r.origin, r.shape)
    return np.asarray(out)


def _image_query_index(record: EpisodeRecord, query_index: int) -> int:
    """The query whose image `query_index` sent (a re-ask reuses the one before it)."""
    queries = record.queries
    if not 0 <= query_index < len(queries):
        raise ValueError(f"query {query_index} is out of range: episode {record.index} "
                         f"has {len(queries)} queries")
    if not get_ablation(record.ablation).sends_image:
        raise ValueError(f"query {query_index} of episode {record.index} sent no image "
                         f"(ablation {record.ablation} is text only)")
    k = query_index
    while k > 0 and queries[k].reask:
        k -= 1
    return k


def query_context(grid, world, record: EpisodeRecord, query_index: int) -> QueryContext:
    """The `QueryContext` of query `query_index` (0-based) of `record`, rebuilt from the
    record (map replayed or ground truth, trajectory, attempted waypoints)."""
    queries = record.queries
    if not 0 <= query_index < len(queries):
        raise ValueError(f"query {query_index} is out of range: episode {record.index} "
                         f"has {len(queries)} queries")
    _check_grid(grid, record)
    step = int(queries[query_index].step)
    r = grid.region
    full = record.observed == "full"
    global_map = ground_truth_region(world, r) if full else replay_global_map(grid, record, step)
    trajectory = np.asarray(record.trajectory, np.float64).reshape(-1, 3)
    attempted = tuple(tuple(q.waypoint) for q in queries[:query_index]
                      if q.waypoint is not None)
    return QueryContext(global_map=global_map, origin=r.origin, pose=tuple(trajectory[step]),
                        goal=(float(record.goal[0]), float(record.goal[1])),
                        start=(float(trajectory[0, 0]), float(trajectory[0, 1])),
                        trajectory=trajectory[:step + 1], attempted=attempted,
                        bounds=r.bounds)


def query_image(grid, world, record: EpisodeRecord, query_index: int) -> bytes:
    """PNG bytes the loop sent with query `query_index` (0-based) of `record`, rebuilt from
    the record; ValueError when the index is out of range or the query had no image."""
    k = _image_query_index(record, query_index)
    ctx = query_context(grid, world, record, k)
    ablation = WayFinderConfig(observed=record.observed,
                               ablation=record.ablation).prompt_ablation
    return build_query_from_context(ctx, ablation, size=int(record.image_size)).image_png


# ---------------------------------------------------------------- drawing


class _Canvas:
    """World metres -> pixels of a region drawn at `scale` px per metre (y up)."""

    def __init__(self, world, box: Region, scale: int):
        self.image = crop_top_view(world, box, scale)
        self.draw = ImageDraw.Draw(self.image)
        self.box, self.scale = box, scale
        self.marker = min(10, max(3, scale // 3))
        self.line = min(4, max(1, scale // 6))

    def px(self, x: float, y: float) -> tuple[float, float]:
        return (x - self.box.x0 + 0.5) * self.scale, (self.box.y1 - y + 0.5) * self.scale


def _marker(draw: ImageDraw.ImageDraw, kind: str, u: float, v: float, r: int, line: int) -> None:
    """One marker of `kind` (a LEGEND kind) centred at pixel `(u, v)`, size `r`."""
    if kind.startswith("line_"):
        fill = SUCCESS_RGB if kind == "line_success" else FAILURE_RGB
        draw.line([(u - 2 * r, v), (u + 2 * r, v)], fill=fill, width=max(line, 2))
    elif kind == "start":
        s = max(2, 2 * r // 3)
        draw.rectangle((u - s, v - s, u + s, v + s), fill=VIEW_START_RGB, outline=OUTLINE_RGB)
    elif kind == "goal":
        draw.ellipse((u - r, v - r, u + r, v + r), fill=GOAL_RGB, outline=OUTLINE_RGB)
    elif kind == "trigger":
        draw.polygon([(u, v - r), (u + r, v), (u, v + r), (u - r, v)], fill=TRIGGER_RGB,
                     outline=OUTLINE_RGB)
    elif kind == "waypoint":
        draw.polygon([(u, v - r), (u + r, v + 0.8 * r), (u - r, v + 0.8 * r)],
                     fill=WAYPOINT_RGB, outline=OUTLINE_RGB)
    else:  # rejected
        s = max(2, 2 * r // 3)
        w = max(1, line - 1)
        draw.line([(u - s, v - s), (u + s, v + s)], fill=REJECTED_RGB, width=w)
        draw.line([(u - s, v + s), (u + s, v - s)], fill=REJECTED_RGB, width=w)


def _draw_episodes(canvas: _Canvas, records: Sequence[EpisodeRecord], label_triggers: bool) -> None:
    """Trajectories first, then each marker kind over all of them (triggers on top)."""
    draw, r, line = canvas.draw, canvas.marker, canvas.line
    for rec in records:
        pts = [canvas.px(x, y) for x, y, _ in rec.trajectory]
        if len(pts) > 1:
            draw.line(pts, fill=SUCCESS_RGB if rec.success else FAILURE_RGB, width=line,
                      joint="curve")
    layers = {
        "start": [rec.trajectory[0][:2] for rec in records],
        "goal": [tuple(rec.goal) for rec in records],
        "rejected": [q.waypoint for rec in records for q in rec.queries
                     if q.decision == "rejected"],
        "waypoint": [w for rec in records for w in rec.waypoints],
        "trigger": [rec.trajectory[t][:2] for rec in records for t, kind in rec.events
                    if kind == "trigger"],
    }
    for kind, points in layers.items():
        for x, y in points:
            _marker(draw, kind, *canvas.px(x, y), r, line)
    if label_triggers:
        for rec in records:
            steps: dict[tuple[int, int], list[int]] = {}
            for t, kind in rec.events:
                if kind == "trigger":
                    x, y, _ = rec.trajectory[t]
                    steps.setdefault((x, y), []).append(t)
            for (x, y), ts in steps.items():
                u, v = canvas.px(x, y)
                _label(draw, (u + r + 2, v - LINE_PX // 2), ",".join(str(t) for t in ts))


def _label(draw: ImageDraw.ImageDraw, xy: tuple[float, float], text: str) -> None:
    """Black text on a white box."""
    x0, y0, x1, y1 = draw.textbbox(xy, text, font=bitmap_font())
    draw.rectangle((x0 - 1, y0 - 1, x1 + 1, y1 + 1), fill=PAPER_RGB)
    draw.text(xy, text, fill=OUTLINE_RGB, font=bitmap_font())


def _with_legend(figure: Image.Image, title: str) -> Image.Image:
    """`figure` above a white strip: the title, then the markers (wrapped to the width)."""
    font = bitmap_font()
    measure = ImageDraw.Draw(figure)
    width = max(figure.width, 320)
    rows, x = [[]], 4
    for text, kind in LEGEND:
        item = 28 + round(measure.textlength(text, font=font)) + 14
        if x + item > width and rows[-1]:
            rows.append([])
            x = 4
        rows[-1].append((x, text, kind))
        x += item
    strip = 6 + LINE_PX * (1 + len(rows)) + 4 * len(rows)
    out = Image.new("RGB", (width, figure.height + strip), PAPER_RGB)
    out.paste(figure, (0, 0))
    draw = ImageDraw.Draw(out)
    y = figure.height + 4
    draw.text((4, y), title, fill=OUTLINE_RGB, font=font)
    for row in rows:
        y += LINE_PX + 4
        for x, text, kind in row:
            _marker(draw, kind, x + 12, y + LINE_PX // 2, 5, 2)
            draw.text((x + 28, y), text, fill=OUTLINE_RGB, font=font)
    return out


def _auto_scale(box: Region, scale: int | None) -> int:
    if scale is not None:
        if scale < 1:
            raise ValueError(f"scale must be >= 1 pixel per metre, got {scale}")
        return int(scale)
    return max(1, round(TARGET_SIDE_PX / max(box.shape)))


def _spread(records: Sequence[EpisodeRecord], count: int) -> list[EpisodeRecord]:
    """Up to `count` records evenly spread over the records sorted by `optimal`."""
    ordered = sorted(records, key=lambda rec: rec.optimal)
    picks = np.floor(np.linspace(0, len(ordered) - 1, min(count, len(ordered))) + 0.5)
    return [ordered[i] for i in np.unique(picks.astype(int))]


def trajectory_figure(world, records: Sequence[EpisodeRecord], *, region=None,
                      max_episodes: int = 16, scale: int | None = None) -> Image.Image:
    """RGB top view of `world` cropped to `region` (default: the box around the records'
    regions) at `scale` px per metre (default: about 1000 px on the longer side), with up
    to `max_episodes` trajectories spread over difficulty and a legend strip below."""
    records = list(records)
    if not records:
        raise ValueError("no episode records to draw")
    if max_episodes < 1:
        raise ValueError(f"max_episodes must be >= 1, got {max_episodes}")
    if region is None:
        boxes = np.array([astuple(_region_of(rec)) for rec in records])
        region = (*boxes[:, :2].min(0), *boxes[:, 2:].max(0))
    box = region if isinstance(region, Region) else Region(*(int(v) for v in region))
    box.validate(world)
    shown = _spread(records, max_episodes)
    canvas = _Canvas(world, box, _auto_scale(box, scale))
    _draw_episodes(canvas, shown, label_triggers=False)
    won = sum(bool(rec.success) for rec in shown)
    title = (f"{world.name} x [{box.x0}, {box.x1}] y [{box.y0}, {box.y1}]: {len(shown)} of "
             f"{len(records)} episodes shown, {won} succeeded")
    return _with_legend(canvas.image, title)


def _episode_box(grid, record: EpisodeRecord) -> Region:
    """The episode's extent (trajectory, goal, waypoints) plus a margin, inside its region."""
    r = grid.region
    points = [p[:2] for p in record.trajectory] + [tuple(record.goal)]
    points += [q.waypoint for q in record.queries if q.waypoint is not None]
    xy = np.array(points, np.float64)
    inside = ((xy[:, 0] >= r.x0) & (xy[:, 0] <= r.x1) & (xy[:, 1] >= r.y0)
              & (xy[:, 1] <= r.y1))
    lo = np.floor(xy[inside].min(0)).astype(int) - EPISODE_MARGIN_M
    hi = np.ceil(xy[inside].max(0)).astype(int) + EPISODE_MARGIN_M
    return Region(max(r.x0, int(lo[0])), max(r.y0, int(lo[1])), min(r.x1, int(hi[0])),
                  min(r.y1, int(hi[1])))


def episode_figure(grid, world, record: EpisodeRecord, *, scale: int | None = None) -> Image.Image:
    """One episode large: cropped to its extent, each trigger labelled with its step(s)."""
    _check_grid(grid, record)
    box = _episode_box(grid, record)
    canvas = _Canvas(world, box, _auto_scale(box, scale))
    _draw_episodes(canvas, [record], label_triggers=True)
    decisions = [q.decision for q in record.queries]
    title = (f"episode {record.index} {record.path} (optimal {record.optimal}): "
             f"{'success' if record.success else 'failure'} in {record.steps} steps, "
             f"{len(decisions)} queries, {decisions.count('accepted')} accepted")
    return _with_legend(canvas.image, title)
