"""Helpers shared by the high-level tests (imported as a top-level module, like main's tests)."""

import os
from pathlib import Path

import numpy as np

GOLDEN = Path(__file__).resolve().parents[2] / "golden" / "highlevel"
REGEN = os.environ.get("WAYFINDER_REGEN_GOLDEN") == "1"
"""Set WAYFINDER_REGEN_GOLDEN=1 to rewrite the golden files instead of comparing."""


def wall_depth(camera, planar, no_return_cols=None):
    """Perspective depth of a fronto-parallel wall at per-column planar distance `planar`
    (scalar or `(W,)`), D = z * sqrt(xn^2 + yn^2 + 1); columns in `no_return_cols` read 255."""
    xn = camera.normalized_columns()[None, :]
    yn = camera.normalized_rows()[:, None]
    z = np.broadcast_to(np.asarray(planar, np.float64), (camera.width,))[None, :]
    d = z * np.sqrt(xn**2 + yn**2 + 1.0)
    d = np.minimum(d, 255.0)
    if no_return_cols is not None:
        d[:, no_return_cols] = 255.0
    return d.astype(np.float32)
