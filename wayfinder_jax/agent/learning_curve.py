"""The learning-curve PNG of a training run (Pillow only): success, validation, loss, epsilon."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np


def read_metrics(file: Path) -> list[dict]:
    """The whole rows of a `metrics.jsonl` (objects with an integer `chunk`): a torn line
    (a run killed mid-write) or a foreign one is skipped, with a warning naming it."""
    file = Path(file)
    if not file.exists():
        return []
    rows = []
    for number, line in enumerate(file.read_bytes().splitlines(keepends=True), 1):
        try:
            row = json.loads(line) if line.endswith(b"\n") else None
        except ValueError:
            row = None
        if isinstance(row, dict) and isinstance(row.get("chunk"), int):
            rows.append(row)
        elif line.strip():
            warnings.warn(f"{file}: skipping line {number}, not a whole metrics row",
                          stacklevel=2)
    return rows


def plot_curve(metrics_file: Path, out: Path, width: int = 900, height: int = 600) -> Path:
    """Learning-curve PNG (Pillow): success per level, validation, loss, epsilon vs steps."""
    from PIL import Image, ImageDraw

    rows = read_metrics(metrics_file)
    if not rows:
        raise ValueError(f"{metrics_file} has no metrics")
    img = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(img)
    steps = np.array([r["env_steps"] for r in rows], float)
    x0, x1 = 60, width - 20
    panels = [("success rate (per level, thin; overall, black; validation, red)", 0, 1),
              ("loss (log10)", None, None), ("epsilon / level", 0, 1)]
    ph = (height - 40) // len(panels)
    sx = lambda s: x0 + (x1 - x0) * (s / max(steps.max(), 1))

    def line(points, color, w=1):
        pts = [(sx(s), y) for s, y in points if y is not None and np.isfinite(y)]
        if len(pts) >= 2:
            draw.line(pts, fill=color, width=w)

    for i, (title, lo, hi) in enumerate(panels):
        top, bottom = 20 + i * ph + 15, 20 + (i + 1) * ph - 10
        draw.rectangle([x0, top, x1, bottom], outline="black")
        draw.text((x0 + 4, top - 14), title, fill="black")
        if i == 1:
            vals = [np.log10(r["loss"]) if r.get("loss") else None for r in rows]
            finite = [v for v in vals if v is not None and np.isfinite(v)]
            lo, hi = (min(finite), max(finite) + 1e-6) if finite else (0, 1)
            draw.text((4, top), f"{hi:.1f}", fill="black")
            draw.text((4, bottom - 10), f"{lo:.1f}", fill="black")
        sy = lambda v, lo=lo, hi=hi, top=top, bottom=bottom: None if v is None else (
            bottom - (bottom - top) * (v - lo) / (hi - lo))
        if i == 0:
            levels = sorted({int(k) for r in rows for k in r["success_per_level"]})
            for j, lv in enumerate(levels):
                hue = int(255 * j / max(len(levels) - 1, 1))
                line([(s, sy(r["success_per_level"].get(str(lv), r["success_per_level"].get(
                    lv)))) for s, r in zip(steps, rows, strict=True)], (hue, 160, 255 - hue))
            line([(s, sy(r["success_rate"])) for s, r in zip(steps, rows, strict=True)],
                 "black", 2)
            line([(s, sy(r.get("val_accuracy"))) for s, r in zip(steps, rows, strict=True)
                  if r.get("val_accuracy") is not None], "red", 2)
        elif i == 1:
            line([(s, sy(v)) for s, v in zip(steps, vals, strict=True)], "blue", 2)
        else:
            line([(s, sy(r["epsilon"])) for s, r in zip(steps, rows, strict=True)], "green", 2)
            top_level = max(max(r["level"] for r in rows), 1)
            line([(s, sy(r["level"] / top_level)) for s, r in zip(steps, rows, strict=True)],
                 "orange", 2)
    draw.text((x0, height - 16), f"env steps 0 .. {int(steps.max()):,}", fill="black")
    out = Path(out)
    img.save(out)
    return out
