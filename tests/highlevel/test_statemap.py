import io

import hl_scenario as scenario
import numpy as np
import pytest
from hl_support import GOLDEN, REGEN
from PIL import Image

from wayfinder_jax.highlevel import statemap as sm
from wayfinder_jax.highlevel.statemap import render_state_map


def _decode(png: bytes) -> np.ndarray:
    """RGB pixels of a state map: an opaque palette PNG (no transparency), as every decoder
    expands it (PIL's convert("RGB"), Ollama's Go image/png, vLLM's RGB mode)."""
    img = Image.open(io.BytesIO(png))
    assert img.format == "PNG" and img.mode == "P" and "transparency" not in img.info
    assert len(img.getpalette()) == 3 * len(sm._COLOURS)
    return np.asarray(img.convert("RGB"))


def test_golden_state_map_pixel_by_pixel():
    png = render_state_map(scenario.scenario_map(), origin=scenario.ORIGIN, **scenario.kwargs())
    path = GOLDEN / "state_map.png"
    if REGEN:
        path.write_bytes(png)
    want = np.asarray(Image.open(path).convert("RGB"))
    got = _decode(png)
    assert got.shape == (896, 896, 3)
    mismatch = np.argwhere((got != want).any(axis=-1))
    assert mismatch.size == 0, f"{len(mismatch)} pixels differ, first at {mismatch[:3].tolist()}"


def test_deterministic_bytes():
    a = render_state_map(scenario.scenario_map(), origin=scenario.ORIGIN, **scenario.kwargs())
    b = render_state_map(scenario.scenario_map(), origin=scenario.ORIGIN, **scenario.kwargs())
    assert a == b


def _px(grid_shape, x, y, size=896):
    u, v = sm._Frame(grid_shape, scenario.ORIGIN, size).px(x, y)
    return int(v), int(u)  # row, column of the pixel


def test_colours_and_y_up():
    g = np.full((481, 481), -1, np.int8)
    g[240 + 100, 240 + 150] = 1  # (100, 150): north-east
    g[240 - 100, 240 - 150] = 0  # (-100, -150): south-west
    png = render_state_map(g, robot=(0, 0, 0), target=(5, 5), start=(-5, -5), axes=True,
                           origin=scenario.ORIGIN)
    img = _decode(png)
    assert tuple(img[_px(g.shape, 100, 150)]) == sm.OCCUPIED_RGB
    assert tuple(img[_px(g.shape, -100, -150)]) == sm.FREE_RGB
    assert tuple(img[_px(g.shape, 100, -150)]) == sm.UNKNOWN_RGB
    r_ne, _ = _px(g.shape, 100, 150)
    r_sw, _ = _px(g.shape, -100, -150)
    assert r_ne < r_sw  # north is up
    assert tuple(img[_px(g.shape, 0, 0)]) == sm.ROBOT_RGB
    assert tuple(img[_px(g.shape, 5, 5)]) == sm.TARGET_RGB
    assert tuple(img[_px(g.shape, -5, -5)]) == sm.START_RGB
    assert tuple(img[0, 0]) == sm.BACKGROUND_RGB


def test_draw_order_target_over_robot_over_start_over_waypoint_over_trajectory():
    g = np.zeros((481, 481), np.int8)
    p = (30.0, 30.0)
    kw = dict(trajectory=[(0, 0, 0), p + (0,)], waypoints=[p])
    colour = lambda **extra: tuple(_decode(render_state_map(g, origin=scenario.ORIGIN, **{**dict(
        robot=(-100, -100), target=(-120, -100), start=(-140, -100)), **kw, **extra}))[
        _px(g.shape, *p)])
    assert colour() == sm.WAYPOINT_RGB
    assert colour(start=p) == sm.START_RGB
    assert colour(start=p, robot=p) == sm.ROBOT_RGB
    assert colour(start=p, robot=p, target=p) == sm.TARGET_RGB
    assert colour(waypoints=[]) == sm.TRAJECTORY_RGB


@pytest.mark.parametrize("size", [448, 512])
def test_other_sizes_are_square(size):
    img = _decode(render_state_map(scenario.scenario_map(), size=size, origin=scenario.ORIGIN,
                                 **scenario.kwargs()))
    assert img.shape == (size, size, 3)


def test_rejects_non_2d_map():
    with pytest.raises(ValueError, match="2-D"):
        render_state_map(np.zeros((3, 4, 5)), robot=(0, 0), target=(0, 0), start=(0, 0),
                         origin=(0, 0))
