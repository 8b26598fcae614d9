"""Depth rendering: golden images on `mini`, hand-derived depths, the NumPy reference."""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from render_reference import render_reference

from wayfinder_jax import PRESETS
from wayfinder_jax.world.maps import Map, load_map
from wayfinder_jax.world.raytable import column_ray_table
from wayfinder_jax.world.render import make_scene, render_batch, render_one, step_bands

GOLDEN = Path(__file__).resolve().parents[2] / "golden" / "depth_mini_cpu.npz"
GOLDEN_POSES = [  # world (x, y, heading_deg)
    (-9, 3, 90),  # the long wall 3.5 m ahead
    (-1, 4, 90),  # the wall's east end on the left only (asymmetric)
    (10, 6, 0),  # inside the U-shaped dead end
    (-6, -9, 90),  # under the footbridge deck
    (0, 0, 180),  # the tree and its canopy to the west
    (-15, 12, 270),  # the parked car below the flight band
]


def _render_poses(world: Map, poses, preset="cpu"):
    scene = make_scene(world, PRESETS[preset].camera)
    ix = jnp.asarray([x - world.origin[0] for x, _, _ in poses])
    iy = jnp.asarray([y - world.origin[1] for _, y, _ in poses])
    hd = jnp.asarray([h // 90 for _, _, h in poses])
    return np.asarray(render_batch(scene, ix, iy, hd))


def test_golden_depth_images(mini_map):
    images = _render_poses(mini_map, GOLDEN_POSES)
    golden = np.load(GOLDEN, allow_pickle=False)
    assert golden["poses"].tolist() == [list(p) for p in GOLDEN_POSES]
    np.testing.assert_array_equal(images, golden["depth"])


def test_step_bands_hand_derived():
    # rows' last useful steps 2, 5, 9, 5, 2 of 10: rows 1-3 live past step 2, row 2 past 5
    last = np.array([2, 5, 9, 5, 2])
    assert step_bands(last, 10, count=1) == ((0, 10, 0, 5),)  # 50 row-steps
    # [0, 3) + [3, 10) costs 15 + 21 = 36; [0, 6) + [6, 10) costs 30 + 4 = 34
    assert step_bands(last, 10, count=2) == ((0, 6, 0, 5), (6, 10, 2, 3))
    assert step_bands(last, 10, count=3) == ((0, 3, 0, 5), (3, 6, 1, 4), (6, 10, 2, 3))
    assert step_bands(np.array([-1, 4, -1]), 10) == ((0, 5, 1, 2),)  # rows 0, 2 meet nothing


@pytest.mark.parametrize("name, preset, share", [
    ("neighborhood", "cpu", 0.37),
    pytest.param("city", "paper", 0.62, marks=pytest.mark.slow)])  # city: the largest scene
def test_step_bands_render_what_the_full_march_does(name, preset, share):
    """Marching only the rows that can still meet something changes no pixel (city's tower
    keeps its upward rows marching further than neighborhood's roofs)."""
    world = load_map(name)
    scene = make_scene(world, PRESETS[preset].camera)
    steps, height = scene.top_q.shape[0], scene.image_shape[0]
    marched = sum((s1 - s0) * (r1 - r0) for s0, s1, r0, r1 in scene.bands)
    assert marched < share * steps * height
    full = scene.replace(bands=((0, steps, 0, height),))
    rng = np.random.default_rng(4)
    free = np.argwhere(~world.blocked())
    cells = free[rng.choice(len(free), 24, replace=False)]
    ix, iy = jnp.asarray(cells[:, 0]), jnp.asarray(cells[:, 1])
    hd = jnp.asarray(rng.integers(0, 4, 24))
    images = np.asarray(render_batch(scene, ix, iy, hd))
    np.testing.assert_array_equal(images, np.asarray(render_batch(full, ix, iy, hd)))
    assert (images < 255).mean() > 0.3 and (images == 255).any()  # near hits and open sky


def test_matches_numpy_reference(mini_map):
    camera = PRESETS["cpu"].camera
    images = _render_poses(mini_map, GOLDEN_POSES[:3])
    for img, (x, y, h) in zip(images, GOLDEN_POSES[:3], strict=True):
        ref = render_reference(mini_map.lo, mini_map.hi, x - mini_map.origin[0],
                               y - mini_map.origin[1], h // 90, camera)
        np.testing.assert_array_equal(img, ref)


@pytest.mark.slow
def test_random_world_matches_reference():
    """Random heights, overhangs and low bars; off-grid heights exercise the quantization."""
    rng = np.random.default_rng(3)
    n = 25
    lo = np.zeros((n, n, 2), np.float32)
    hi = np.zeros((n, n, 2), np.float32)
    solid = rng.random((n, n)) < 0.1
    hi[..., 0] = np.where(solid, rng.integers(1, 60, (n, n)) * 0.5, 0)
    floating = rng.random((n, n)) < 0.08
    lo[..., 1] = np.where(floating, rng.integers(9, 20, (n, n)) * 0.5, 0)
    hi[..., 1] = np.where(floating, lo[..., 1] + rng.integers(1, 6, (n, n)) * 0.5, 0)
    world = Map("random", lo, hi, np.zeros((n, n), np.uint8), (-12, -12))
    free = np.argwhere(~world.blocked())[rng.choice(int((~world.blocked()).sum()), 4)]
    poses = [(int(ix) - 12, int(iy) - 12, int(h) * 90) for (ix, iy), h in
             zip(free, rng.integers(0, 4, 4), strict=True)]
    images = _render_poses(world, poses)
    camera = PRESETS["cpu"].camera
    for img, (x, y, h) in zip(images, poses, strict=True):
        np.testing.assert_array_equal(img, render_reference(lo, hi, x + 12, y + 12, h // 90,
                                                            camera))


def test_wall_ahead_hand_derived(mini_map):
    """Facing north 3.5 m from the long wall's face (y = 6.5): depth = 3.5 m / cos."""
    img = _render_poses(mini_map, [(-9, 3, 90)])[0].astype(float)
    camera = PRESETS["cpu"].camera
    xn, yn = camera.normalized_columns(), camera.normalized_rows()
    expected = 3.5 * np.sqrt(1 + xn[None] ** 2 + yn[:, None] ** 2)
    rows = slice(10, 20)  # the wall is 8 m tall: all these rows see it
    cols = slice(22, 42)  # rays that meet y = 6.5 within the wall's x range
    assert np.abs(img[rows, cols] - expected[rows, cols]).max() <= 0.5 + 1e-6


def test_ground_and_sky_hand_derived():
    world = Map("empty", np.zeros((61, 61, 1), np.float32), np.zeros((61, 61, 1), np.float32),
                np.zeros((61, 61), np.uint8), (-30, -30))
    img = _render_poses(world, [(0, 0, 0)])[0].astype(float)
    camera = PRESETS["cpu"].camera
    yn = camera.normalized_rows()
    assert (img[: camera.height // 2] == 255).all()  # above the horizon: no return
    v = camera.height - 1  # bottom row, centre column: ground at 4 / yn metres forward
    xn = camera.normalized_columns()[31]
    expected = 4.0 / yn[v] * np.sqrt(1 + xn**2 + yn[v] ** 2)
    assert abs(img[v, 31] - expected) <= 0.5 + 1e-6


def test_asymmetric_scene_fails_a_mirror(mini_map):
    """The wall's east end is on the left of a north-facing camera at (-1, 4)."""
    img = _render_poses(mini_map, [(-1, 4, 90)])[0].astype(int)
    horizon = img[16:20]
    assert (horizon[:, :24] <= 5).all()  # the wall, 2.5-3.5 m ahead on the left
    assert (horizon[:, 40:] > 5).all()  # open on the right
    assert not np.array_equal(img, img[:, ::-1])


def test_render_one_matches_batch(mini_map):
    scene = make_scene(mini_map, PRESETS["cpu"].camera)
    single = np.asarray(render_one(scene, 11, 23, 1))
    batch = _render_poses(mini_map, [(-9, 3, 90)])[0]
    np.testing.assert_array_equal(single, batch)


@pytest.mark.parametrize("preset", ["cpu", "paper"])
def test_ray_table_reaches_horizon(preset):
    rays = column_ray_table(PRESETS[preset].camera)
    finite = np.isfinite(rays.s_in)
    last = np.where(finite, rays.s_out, 0).max(axis=1)
    np.testing.assert_allclose(last, 255.0)
    # consecutive cells share a boundary: exit of one is the entry of the next
    s_out, s_in = rays.s_out[:, :-1], rays.s_in[:, 1:]
    ok = np.isfinite(s_in)
    np.testing.assert_allclose(s_out[ok], s_in[ok])
    steps = np.abs(np.diff(rays.fwd, axis=1)) + np.abs(np.diff(rays.left, axis=1))
    assert (steps[ok] == 1).all()  # 4-connected traversal, no skipped cells


def test_paper_preset_shape(mini_map):
    img = _render_poses(mini_map, [(-9, 3, 90)], preset="paper")[0]
    assert img.shape == (144, 256) and img.dtype == np.uint8
    assert img.min() >= 1


@pytest.mark.slow
def test_random_mini_states_match_reference(mini_map, mini_grid):
    """Cached images of random states equal the NumPy renderer (canopies, deck, car)."""
    rng = np.random.default_rng(11)
    camera = PRESETS["cpu"].camera
    for s in rng.choice(mini_grid.num_states, 8, replace=False):
        ix, iy = mini_grid.cells[s // 4]
        ref = render_reference(mini_map.lo, mini_map.hi, ix, iy, s % 4, camera)
        np.testing.assert_array_equal(mini_grid.depth[s], ref)
