import time

import numpy as np
import pytest

from wayfinder_jax.highlevel.parser import (
    Rejection,
    WaypointParseError,
    parse_waypoint,
    validate_waypoint,
)


@pytest.mark.parametrize("text, xy", [
    ("[STRATEGY]: go around. [WAYPOINT]: (12, -34)", (12.0, -34.0)),
    ("[waypoint]: (12, -34)", (12.0, -34.0)),
    ("[ WayPoint ] : ( 12 ,-34 )", (12.0, -34.0)),
    ("**[WAYPOINT]:** (12.5, -3.25)", (12.5, -3.25)),
    ("**[WAYPOINT]**: **(12, 3)**", (12.0, 3.0)),
    ("[WAYPOINT]: `[7, 8]`", (7.0, 8.0)),
    ("[WAYPOINT]: 7,8.", (7.0, 8.0)),
    ("[WAYPOINT]:\n\n(\u221212, \u22123)", (-12.0, -3.0)),
    ("[WAYPOINT]: (+1e1, .5)", (10.0, 0.5)),
    ("[WAYPOINT]: (1, 1)\nActually better: [WAYPOINT]: (40, 60)", (40.0, 60.0)),
    ('```json\n{"strategy": "left", "waypoint": [3, -4]}\n```', (3.0, -4.0)),
    ("{'Waypoint': (5.5, 6)}", (5.5, 6.0)),
])
def test_accepts(text, xy):
    assert parse_waypoint(text) == xy


@pytest.mark.parametrize("text, match", [
    ("I suggest going to (12, 34).", "no \\[WAYPOINT\\] tag"),
    ("[WAYPOINT]: (x, y)", "not followed"),
    ("[WAYPOINT]: (1, 2, 3)", "more than two"),
    ("[WAYPOINT]: 1, 2, 3", "more than two"),
    ("[WAYPOINT]: (1, 2", "unclosed"),
    ("[WAYPOINT]: (12)", "not followed"),
    ("[WAYPOINT]: (inf, 2)", "not followed"),
    ("[WAYPOINT]: (nan, 2)", "not followed"),
    ("[WAYPOINT]: (1e400, 2)", "non-finite"),
    ("[WAYPOINT]: (3, 4) [WAYPOINT]: none", "not followed"),  # the last tag wins, even broken
])
def test_rejects(text, match):
    with pytest.raises(WaypointParseError, match=match):
        parse_waypoint(text)


def test_parse_error_is_a_value_error():
    assert issubclass(WaypointParseError, ValueError)
    with pytest.raises(ValueError):
        parse_waypoint(None)  # type: ignore[arg-type]


@pytest.mark.parametrize("junk", ["[" * 2_000_000, "[ waypoint " * 200_000, "1," * 1_000_000,
                                  "[WAYPOINT]" + " " * 2_000_000 + "(1, 2)"])
def test_linear_time_on_megabyte_inputs(junk):
    t = time.perf_counter()
    with pytest.raises(WaypointParseError):
        parse_waypoint(junk)
    ok = parse_waypoint(junk + "[WAYPOINT]: (1, 2)")
    assert ok == (1.0, 2.0)
    assert time.perf_counter() - t < 2.0


GRID = np.zeros((481, 481), np.int8)
GRID[240 + 50, 240 + 50] = 1
GRID[240 - 50, 240 + 50] = -1
BOUNDS = (-240, -240, 240, 240)


@pytest.mark.parametrize("xy, want", [
    ((20.4, -30.5), (20, -30)),  # floor(v + 0.5): -30.5 -> -30
    ((-240.4, 0), (-240, 0)),
    ((240.6, 0), Rejection.OUT_OF_BOUNDS),
    ((0, -241), Rejection.OUT_OF_BOUNDS),
    ((50.2, 49.8), Rejection.OBSTACLE),
    ((-50, 50), Rejection.UNKNOWN),
    ((3, 2), Rejection.NEAR_ROBOT),  # 3.6 m from the robot at (0, 0)
    ((4, 0), Rejection.NEAR_ROBOT),  # exactly 4 m counts as reached
    ((0, 4.6), (0, 5)),
    ((102, 98), Rejection.NEAR_ATTEMPTED),
])
def test_validate(xy, want):
    got = validate_waypoint(xy, GRID, (0.0, 0.0), [(100, 100), (-30, -30)], BOUNDS)
    assert got == want


def test_validate_unknown_allowed_and_custom_origin():
    assert validate_waypoint((-50, 50), GRID, (0, 0), [], BOUNDS, allow_unknown=True) == (-50, 50)
    small = np.zeros((10, 10), np.int8)
    assert validate_waypoint((105, 7), small, (0, 0), [], (100, 0, 109, 9)) == (105, 7)
    assert validate_waypoint((105, 7), small, (0, 0), [], (100, 0, 120, 9)) == (105, 7)
    assert validate_waypoint((115, 7), small, (0, 0), [], (100, 0, 120, 9)) is \
        Rejection.OUT_OF_BOUNDS  # inside the bounds but off the grid
    assert Rejection.NEAR_ROBOT.value == "within 4 m of the robot"
