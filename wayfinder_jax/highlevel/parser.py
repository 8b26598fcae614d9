"""Parse the model's recovery waypoint and check it before the robot is sent there.

`parse_waypoint`: the last `[WAYPOINT]` tag wins (case-insensitive); markdown (`*`, `_`, back
ticks), a colon or `=`, brackets or parentheses around the pair, any spacing and Unicode minus
signs are tolerated; without a tag, the last JSON-style `"waypoint": [x, y]` pair is used. The
pair must be exactly two finite numbers. All regular expressions are linear (no nested
quantifiers), so megabyte responses parse in linear time.
"""

from __future__ import annotations

import enum
import math
import re
from collections.abc import Sequence

import numpy as np

from wayfinder_jax.base.config import REACH_RADIUS_M


class WaypointParseError(ValueError):
    """The response holds no well-formed waypoint."""


_MINUS = str.maketrans({"\u2212": "-", "\u2013": "-", "\u2014": "-", "\ufe63": "-",
                        "\uff0d": "-", "\u2010": "-", "\u2011": "-"})
_NUM = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_TAG = re.compile(r"\[\s*waypoint\s*\]", re.IGNORECASE)
_JSON_KEY = re.compile(r"[\"']waypoint[\"']\s*:", re.IGNORECASE)
_MARKUP = r"[\s*_`:=]*"
_PAIR = re.compile(
    _MARKUP + r"(?P<open>[\[(]?)[\s*_`]*(?P<x>" + _NUM + r")[\s*_`]*,[\s*_`]*(?P<y>" + _NUM
    + r")[\s*_`]*(?P<close>[\])]?)"
)
_WINDOW = 400
"""Characters after the tag that may hold the pair (keeps each attempt O(1))."""


def _pair_after(text: str, pos: int, what: str) -> tuple[float, float]:
    snippet = text[pos:pos + _WINDOW].translate(_MINUS)
    m = _PAIR.match(snippet)
    if m is None:
        raise WaypointParseError(f"{what} is not followed by an (x, y) pair: "
                                 f"{snippet[:60]!r}")
    opened, closed = m.group("open"), m.group("close")
    if opened and not closed:
        rest = snippet[m.end():].lstrip(" *_`")
        kind = "more than two numbers" if rest.startswith(",") else "an unclosed pair"
        raise WaypointParseError(f"{what} holds {kind}: {snippet[:60]!r}")
    if not opened:
        tail = snippet[m.end():]
        if re.match(r"\s*,\s*" + _NUM, tail):
            raise WaypointParseError(f"{what} holds more than two numbers: {snippet[:60]!r}")
    x, y = float(m.group("x")), float(m.group("y"))
    if not (math.isfinite(x) and math.isfinite(y)):
        raise WaypointParseError(f"{what} holds a non-finite number: {snippet[:60]!r}")
    return x, y


def parse_waypoint(text: str) -> tuple[float, float]:
    """`(x, y)` in world metres from the model's response; raises WaypointParseError."""
    if not isinstance(text, str):
        raise WaypointParseError(f"expected the response text, got {type(text).__name__}")
    last = None
    for last in _TAG.finditer(text):  # noqa: B007 - keep the last match
        pass
    if last is not None:
        return _pair_after(text, last.end(), "the last [WAYPOINT] tag")
    for last in _JSON_KEY.finditer(text):  # noqa: B007
        pass
    if last is not None:
        return _pair_after(text, last.end(), 'the last "waypoint" key')
    raise WaypointParseError("no [WAYPOINT] tag and no \"waypoint\" key in the response")


class Rejection(enum.Enum):
    """Why a parsed waypoint is not flown to."""

    OUT_OF_BOUNDS = "out of bounds"
    OBSTACLE = "on an obstacle"
    UNKNOWN = "on unknown space"
    NEAR_ROBOT = "within 4 m of the robot"
    NEAR_ATTEMPTED = "within 4 m of an earlier waypoint"


def validate_waypoint(xy: Sequence[float], global_map, robot_xy: Sequence[float],
                      attempted: Sequence[Sequence[float]], bounds: Sequence[int], *,
                      origin: Sequence[int] | None = None, allow_unknown: bool = False,
                      min_separation_m: float = REACH_RADIUS_M) -> tuple[int, int] | Rejection:
    """Round `xy` to its cell (`floor(v + 0.5)`) and return the cell's world `(x, y)`, or the
    first failing `Rejection` in this order: out of `bounds` (inclusive `(x_min, y_min, x_max,
    y_max)`, also off the map), obstacle, unknown (unless `allow_unknown`), within
    `min_separation_m` of the robot, within it of an earlier waypoint in `attempted`.
    `global_map` is the ternary `(NX, NY)` map with cell `[0, 0]` at `origin` (default: the
    bounds' minimum corner).
    """
    cx, cy = (int(math.floor(float(v) + 0.5)) for v in xy[:2])
    x_min, y_min, x_max, y_max = (int(b) for b in bounds)
    ox, oy = (x_min, y_min) if origin is None else (int(origin[0]), int(origin[1]))
    global_map = np.asarray(global_map)
    ix, iy = cx - ox, cy - oy
    if not (x_min <= cx <= x_max and y_min <= cy <= y_max
            and 0 <= ix < global_map.shape[0] and 0 <= iy < global_map.shape[1]):
        return Rejection.OUT_OF_BOUNDS
    value = int(global_map[ix, iy])
    if value > 0:
        return Rejection.OBSTACLE
    if value < 0 and not allow_unknown:
        return Rejection.UNKNOWN
    if math.hypot(cx - float(robot_xy[0]), cy - float(robot_xy[1])) <= min_separation_m:
        return Rejection.NEAR_ROBOT
    for w in attempted:
        if math.hypot(cx - float(w[0]), cy - float(w[1])) <= min_separation_m:
            return Rejection.NEAR_ATTEMPTED
    return cx, cy
