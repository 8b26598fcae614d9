"""Global map after a fixed trajectory on the `mini` reference map (depth from the renderer)."""

import numpy as np
import pytest
from hl_support import GOLDEN, REGEN

from wayfinder_jax.base.config import PRESETS
from wayfinder_jax.highlevel.raytrace import empty_map, ground_truth_map, raytrace_update
from wayfinder_jax.world.maps import load_map
from wayfinder_jax.world.render import make_scene, render_one

TRAJECTORY = [(0, -3, 0), (0, -3, 90), (0, -3, 180), (0, -3, 270), (10, 5, 0), (10, 5, 90),
              (-15, 12, 270), (5, -10, 0)]
"""(x, y, heading_deg) on free cells of `mini`: a turn on the spot, inside the U, two more."""


@pytest.fixture(scope="module")
def traced():
    world = load_map("mini")
    cam = PRESETS["cpu"].camera
    scene = make_scene(world, cam)
    g = empty_map(world.shape)
    for x, y, h in TRAJECTORY:
        ix, iy = world.cell_of(x, y)
        depth = render_one(scene, ix, iy, h // 90)
        g = raytrace_update(g, depth, (x, y, h), cam, origin=world.origin)
    return world, np.asarray(g)


def test_golden_global_map_on_mini(traced):
    _, g = traced
    path = GOLDEN / "mini_global_map.npy"
    if REGEN:
        np.save(path, g, allow_pickle=False)
    want = np.load(path, allow_pickle=False)
    assert want.dtype == np.int8 and want.shape == g.shape
    np.testing.assert_array_equal(g, want)


def test_mini_map_agrees_with_ground_truth(traced):
    world, g = traced
    gt = np.asarray(ground_truth_map(world))
    assert ((g == 0) & (gt == 1)).sum() == 0  # nothing blocking is ever called free
    # occupied cells lie within 2 cells of something the camera sees: an interval overlapping
    # altitudes (1, 7) m, the (-3, 3) m height filter around the 4 m camera, widened by 0.5 m
    # because uint8 depth moves a point's height (the overhang at 7-8 m over the road is seen)
    seen = ((world.hi > world.lo) & (world.lo < 7.5) & (world.hi > 0.5)).any(-1)
    near = np.zeros_like(seen)
    for dx in range(-2, 3):
        for dy in range(-2, 3):
            near |= np.roll(np.roll(seen, dx, 0), dy, 1)
    assert near[g == 1].all()
    assert (g == 0).sum() > 500 and (g == 1).sum() > 100
    ix, iy = world.cell_of(16, 5)  # the U's east wall seen from (10, 5) facing east
    assert g[ix, iy] == 1 and g[world.cell_of(12, 5)] == 0
