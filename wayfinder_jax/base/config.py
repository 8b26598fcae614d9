"""World constants, the pinhole camera, and the `paper` / `cpu` presets.

Conventions (see docs/architecture.md): metres and degrees at every public boundary,
x east, y north, heading 0 = +x, 90 = +y (counter-clockwise positive), grids indexed
`[ix, iy]` with `ix = x - x_min`, `iy = y - y_min` on 1 m cells.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FLIGHT_ALTITUDE_M = 4.0
"""The drone flies at a fixed 4 m (released code)."""

FLIGHT_BAND_M = (2.0, 6.0)
"""A cell blocks flight when one of its obstacle intervals overlaps this band (2 m clearance)."""

DEPTH_MIN_M = 1.0
DEPTH_MAX_M = 255.0
"""Depth is clipped to [1, 255] m and stored as uint8; 255 means no return within the horizon."""

REACH_RADIUS_M = 4.0
"""A target or goal counts as reached within this 2D distance."""

STATE_MAP_SIZE_PX = 896
"""Side of the square state map sent to the model (Gemma 3's fixed input size)."""

LOW_LEVELS = ("dqn", "greedy")
"""The low levels an evaluation can fly: the DQN policy and the greedy baseline."""
EVAL_MULTIPLIER = 8.0
"""Step limit of an evaluation episode: L = ceil(EVAL_MULTIPLIER x optimal)."""
EVAL_SLOTS = 256
"""Episodes stepped together by a batched evaluation (low level or closed loop)."""
DEFAULT_WINDOW = 8
"""N in eq. 4: the stall window spans steps t - N .. t, i.e. N + 1 distances."""
DEFAULT_EPSILON_M = 1.0
"""The stall threshold of eq. 5, metres."""

HEADINGS_DEG = (0, 90, 180, 270)
NUM_HEADINGS = 4
NUM_ACTIONS = 20
MOVE_DISTANCES_M = (1, 2, 4, 8, 16, 32)
"""Action order (released): 0 rotate clockwise 90, 1 rotate counter-clockwise 90,
2-7 strafe right, 8-13 strafe left, 14-19 forward, each by MOVE_DISTANCES_M."""

ROTATE_CW, ROTATE_CCW = 0, 1
STRAFE_RIGHT = {d: 2 + i for i, d in enumerate(MOVE_DISTANCES_M)}
STRAFE_LEFT = {d: 8 + i for i, d in enumerate(MOVE_DISTANCES_M)}
FORWARD = {d: 14 + i for i, d in enumerate(MOVE_DISTANCES_M)}
"""Named actions: `FORWARD[8]` is 17 (fly 8 m ahead), `STRAFE_LEFT[1]` 8, `ROTATE_CW` 0."""


def action_name(action: int) -> str:
    """`"rotate cw"`, `"forward 8 m"`, ... of an action index in [0, 20)."""
    names = {ROTATE_CW: "rotate cw", ROTATE_CCW: "rotate ccw"}
    for label, table in (("strafe right", STRAFE_RIGHT), ("strafe left", STRAFE_LEFT),
                         ("forward", FORWARD)):
        names.update({a: f"{label} {d} m" for d, a in table.items()})
    if action not in names:
        raise ValueError(f"action {action} is out of range [0, {NUM_ACTIONS})")
    return names[action]

HISTORY_LEN = 3
"""tau: frames in the observation stack, newest first."""


@dataclass(frozen=True)
class Camera:
    """Pinhole depth camera with square pixels and the principal point at the image centre.

    `fx = fy = width / (2 tan(fov/2))`; pixel (u, v) has its centre at (u + 0.5, v + 0.5);
    camera frame: x right, y down, z forward (the optical axis).
    """

    height: int
    width: int
    fov_deg: float = 90.0

    @property
    def fx(self) -> float:
        return self.width / (2.0 * math.tan(math.radians(self.fov_deg) / 2.0))

    @property
    def fy(self) -> float:
        return self.fx

    @property
    def cx(self) -> float:
        return self.width / 2.0

    @property
    def cy(self) -> float:
        return self.height / 2.0

    def normalized_columns(self) -> np.ndarray:
        """x_norm = (u + 0.5 - cx) / fx for each column, shape (W,), float64."""
        return (np.arange(self.width) + 0.5 - self.cx) / self.fx

    def normalized_rows(self) -> np.ndarray:
        """y_norm = (v + 0.5 - cy) / fy for each row (positive = below the axis), shape (H,)."""
        return (np.arange(self.height) + 0.5 - self.cy) / self.fy


@dataclass(frozen=True)
class Preset:
    """A named sensor configuration."""

    name: str
    camera: Camera


PRESETS: dict[str, Preset] = {
    "paper": Preset("paper", Camera(height=144, width=256)),
    "cpu": Preset("cpu", Camera(height=36, width=64)),
}


def get_preset(name: str | Preset) -> Preset:
    """Look a preset up by name (or pass one through); unknown names raise ValueError."""
    if isinstance(name, Preset):
        return name
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name]
