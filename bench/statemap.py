"""Benchmark one high-level query: `render_state_map` (896 x 896 PNG) + `build_prompt`.

    PYTHONPATH=. python bench/statemap.py --quick

The baseline, measured in the same run, is a straightforward Pillow version of the same
picture: NumPy nearest upscaling, axes and labels drawn on every call, Pillow's default PNG
compression. Ends with one JSON line (value and baseline in ms per query, ratio = speed-up).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import time

import numpy as np
from PIL import Image, ImageDraw

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from wayfinder_jax.highlevel import statemap as sm  # noqa: E402
from wayfinder_jax.highlevel.prompt import build_prompt  # noqa: E402

ORIGIN = (-240, -240)  # the scenario map's cell [0, 0]


def scenario(rng):
    g = np.full((481, 481), -1, np.int8)
    g[120:380, 100:400] = 0
    g[rng.random(g.shape) < 0.02] = 1
    g[200:210, 150:350] = 1
    xy = np.cumsum(rng.integers(-4, 5, (300, 2)), axis=0) - 60
    trajectory = [(float(x), float(y), float(90 * (k % 4))) for k, (x, y) in enumerate(xy)]
    x, y, h = trajectory[-1]
    return g, dict(robot=(x, y, h), target=(150.0, 120.0), start=trajectory[0][:2],
                   trajectory=trajectory,
                   waypoints=[(10.0, 20.0), (-40.0, 60.0), (80.0, -30.0)])


def naive_render(global_map, *, robot, target, start, trajectory, waypoints, size=896):
    frame = sm._Frame(global_map.shape, ORIGIN, size)
    lut = np.array([sm.UNKNOWN_RGB, sm.FREE_RGB, sm.OCCUPIED_RGB], np.uint8)
    img = lut[(global_map.astype(np.int16) + 1).T[::-1]]
    cols = ((2 * np.arange(frame.pw) + 1) * frame.nx) // (2 * frame.pw)
    rows = ((2 * np.arange(frame.ph) + 1) * frame.ny) // (2 * frame.ph)
    canvas = Image.new("RGB", (size, size), sm.BACKGROUND_RGB)
    canvas.paste(Image.fromarray(img[rows[:, None], cols[None, :]], "RGB"),
                 (frame.left, frame.top))
    draw = ImageDraw.Draw(canvas)
    pts = [frame.px(p[0], p[1]) for p in trajectory]
    draw.line(pts, fill=sm.TRAJECTORY_RGB, width=2)
    for u, v in pts:
        draw.ellipse([u - 3, v - 3, u + 3, v + 3], fill=sm.TRAJECTORY_RGB)
    for w in waypoints:
        u, v = frame.px(*w[:2])
        draw.polygon([(u, v - 8), (u - 8, v + 6), (u + 8, v + 6)], fill=sm.WAYPOINT_RGB)
    for p, rgb in ((start, sm.START_RGB), (robot, sm.ROBOT_RGB), (target, sm.TARGET_RGB)):
        u, v = frame.px(p[0], p[1])
        draw.rectangle([u - 6, v - 6, u + 6, v + 6], fill=rgb)
    sm._axes(canvas, draw, frame)
    buf = io.BytesIO()
    canvas.save(buf, format="PNG")
    return buf.getvalue()


def per_query_ms(fn, seconds):
    fn()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds or n < 5:
        fn()
        n += 1
    return (time.perf_counter() - t0) / n * 1e3


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="short run (< 60 s)")
    ap.add_argument("--size", type=int, default=896)
    args = ap.parse_args(argv)
    seconds = 3.0 if args.quick else 15.0
    global_map, kw = scenario(np.random.default_rng(0))

    def query():
        png = sm.render_state_map(global_map, size=args.size, origin=ORIGIN, **kw)
        text = build_prompt(**kw)
        return len(png) + len(text)

    def baseline():
        return len(naive_render(global_map, size=args.size, **kw)) + len(build_prompt(**kw))

    ms = per_query_ms(query, seconds)
    base = per_query_ms(baseline, seconds)
    png = sm.render_state_map(global_map, size=args.size, origin=ORIGIN, **kw)
    print(f"state map {args.size}x{args.size} ({len(png)} bytes PNG) + prompt "
          f"({len(build_prompt(**kw))} chars, {len(kw['trajectory'])} trajectory poses)")
    print(f"render_state_map + build_prompt: {ms:7.2f} ms/query (target <= 20 ms)")
    print(f"naive Pillow baseline:           {base:7.2f} ms/query")
    print(f"ratio (speed-up): {base / ms:.2f}x")
    print(json.dumps({"metric": f"state_map_plus_prompt_ms_{args.size}", "value": round(ms, 2),
                      "unit": "ms/query", "baseline": round(base, 2),
                      "ratio": round(base / ms, 2)}))


if __name__ == "__main__":
    main()
