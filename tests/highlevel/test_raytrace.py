import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hl_support import wall_depth
from raytrace_reference import raytrace_update_reference

from wayfinder_jax.base.config import FLIGHT_BAND_M, PRESETS, Camera
from wayfinder_jax.highlevel.raytrace import (
    SENSED_BAND_M,
    column_obstacles,
    empty_map,
    ground_truth_map,
    raytrace_grid_update,
    raytrace_update,
    view_tiles,
)
from wayfinder_jax.world.maps import Map

ORIGIN = (-240, -240)
SHAPE = (481, 481)  # the reference maps' extent: cell [0, 0] at ORIGIN
DIRS = {0: (1, 0), 90: (0, 1), 180: (-1, 0), 270: (0, -1)}


def _local(shape, pose, origin=ORIGIN):
    """Integer forward / rightward offsets of every cell from an axis-aligned pose."""
    fx, fy = DIRS[pose[2]]
    x = np.arange(shape[0])[:, None] + origin[0] - pose[0]
    y = np.arange(shape[1])[None, :] + origin[1] - pose[1]
    return x * fx + y * fy, x * fy - y * fx


def _update(global_map, depth, pose, camera, origin=ORIGIN):
    return np.asarray(raytrace_update(jnp.asarray(global_map), jnp.asarray(depth),
                                      jnp.asarray(pose, jnp.float32), camera, origin))


@pytest.mark.parametrize("heading", [0, 90, 180, 270])
def test_flat_wall_20m_ahead(cpu_camera, heading):
    pose = (13, -7, heading)
    out = _update(empty_map(SHAPE), wall_depth(cpu_camera, 20.0), pose, cpu_camera)
    f, r = _local(out.shape, pose)
    seen = (np.abs(r) <= f) & (f >= 1)
    want = np.full(out.shape, -1, np.int8)
    want[seen & (f <= 18)] = 0
    want[seen & (f >= 19) & (f <= 21)] = 1
    np.testing.assert_array_equal(out, want)
    dx, dy = DIRS[heading]

    def cell(k, side=0):  # k metres ahead, `side` metres to the left
        return pose[0] + k * dx - side * dy + 240, pose[1] + k * dy + side * dx + 240

    assert [int(out[cell(k)]) for k in (1, 18, 19, 20, 21, 22, 30)] == [0, 0, 1, 1, 1, -1, -1]
    assert int(out[cell(19, 19)]) == 1 and int(out[cell(19, -19)]) == 1  # both FOV edges
    assert int(out[cell(10, 11)]) == -1 and int(out[cell(-3)]) == -1  # outside the FOV, behind
    assert int(out[cell(0)]) == -1  # the robot's own cell is not observed


@pytest.mark.parametrize("heading", [0, 90, 180, 270])
def test_asymmetric_scene_left_wall_only(cpu_camera, heading):
    """Left image half sees a wall 10 m ahead, the right half sees nothing (255)."""
    w = cpu_camera.width
    depth = wall_depth(cpu_camera, 10.0, no_return_cols=np.arange(w // 2, w))
    pose = (0, 0, heading)
    out = _update(empty_map(SHAPE), depth, pose, cpu_camera)
    dx, dy = DIRS[heading]
    left = (-dy, dx)  # 90 degrees counter-clockwise of the heading
    at = lambda k, side: (k * dx + side * left[0] + 240, k * dy + side * left[1] + 240)
    assert int(out[at(10, 5)]) == 1  # wall on the left
    assert int(out[at(5, 3)]) == 0
    assert int(out[at(30, 5)]) == -1  # behind the wall
    assert int(out[at(10, -5)]) == 0 and int(out[at(100, -50)]) == 0  # open right side
    assert int(out[at(200, -150)]) == 0


def test_no_return_is_free_to_the_horizon(cpu_camera):
    pose = (-240, 0, 0)
    out = _update(empty_map(SHAPE), np.full((cpu_camera.height, cpu_camera.width), 255.0), pose,
                  cpu_camera)
    assert int(out[255, 240]) == 0  # x = 15: 255 m ahead
    assert int(out[256, 240]) == -1  # beyond the 255 m horizon
    assert (out != 1).all()


def test_height_filter_drops_ground_and_overhead(cpu_camera):
    cam = cpu_camera
    yn = cam.normalized_rows()[:, None] * np.ones((1, cam.width))
    xn = cam.normalized_columns()[None, :] * np.ones((cam.height, 1))
    ray = np.sqrt(xn**2 + yn**2 + 1)
    ground = np.where(yn > 0, 4.0 / np.maximum(yn, 1e-9), 255.0)  # plane 4 m below: y = 4
    depth = np.minimum(ground * ray, 255.0)
    upper = yn < 0  # an overhang 3.5 m above the camera, 8 m ahead
    depth[upper & (-yn * 8.0 > 3.0)] = (8.0 * ray)[upper & (-yn * 8.0 > 3.0)]
    obs = np.asarray(column_obstacles(jnp.asarray(depth, jnp.float32), cam))
    assert np.isinf(obs).all()
    depth2 = depth.copy()
    band = np.abs(yn * 12.0) < 2.9  # something within (-3, 3) m at 12 m
    depth2[band] = (12.0 * ray)[band]
    obs2 = np.asarray(column_obstacles(jnp.asarray(depth2, jnp.float32), cam))
    np.testing.assert_allclose(obs2, 12.0, rtol=1e-5)


def test_only_known_cells_overwrite(cpu_camera):
    global_map = np.ones((481, 481), np.int8)
    global_map[0, 0] = 0
    pose = (0, 0, 0)
    out = _update(global_map, wall_depth(cpu_camera, 20.0), pose, cpu_camera)
    f, r = _local(out.shape, pose)
    seen = (np.abs(r) <= f) & (f >= 1)
    assert (out[seen & (f <= 18)] == 0).all()
    assert (out[~(seen & (f <= 18))] == global_map[~(seen & (f <= 18))]).all()


def test_occupied_wins_where_free_and_occupied_overlap(cpu_camera):
    out = _update(empty_map(SHAPE), wall_depth(cpu_camera, 20.3), (0, 0, 0), cpu_camera)
    # cell 19: 19 < 20.3 - 1 (free) and |19 - 20.3| <= 1.5 (occupied) -> occupied
    assert [int(out[240 + k, 240]) for k in (18, 19, 20, 21, 22)] == [0, 1, 1, 1, -1]


def test_accepts_preset_name_and_uint8_depth(cpu_camera):
    depth = wall_depth(cpu_camera, 20.0)
    a = _update(empty_map(SHAPE), depth, (0, 0, 90), cpu_camera)
    b = _update(empty_map(SHAPE), np.rint(depth).astype(np.uint8), (0, 0, 90), "cpu")
    c = _update(empty_map(SHAPE), depth, (0, 0, 90), PRESETS["cpu"])
    np.testing.assert_array_equal(a, c)
    assert (a != b).sum() < 0.01 * a.size


def _random_scene(rng, camera):
    h, w = camera.height, camera.width
    kind = rng.integers(3)
    if kind == 0:  # independent per-pixel depths, some no-returns
        d = rng.uniform(0.5, 300.0, (h, w))
    elif kind == 1:  # per-column walls at random distances, some columns empty
        d = wall_depth(camera, rng.uniform(1.0, 320.0, w)).astype(np.float64)
    else:  # walls plus holes and gaps in height
        d = wall_depth(camera, rng.uniform(2.0, 120.0, w)).astype(np.float64)
        d[rng.random((h, w)) < 0.3] = 255.0
    return np.minimum(d, 255.0).astype(np.float32)


@pytest.mark.parametrize("preset", ["cpu", "paper"])
def test_matches_released_style_numpy_reference(preset):
    camera = PRESETS[preset].camera
    rng = np.random.default_rng(1 if preset == "cpu" else 2)
    b = 12
    maps = rng.integers(-1, 2, (b, 481, 481)).astype(np.int8)
    depths = np.stack([_random_scene(rng, camera) for _ in range(b)])
    poses = np.stack([rng.integers(-260, 261, b), rng.integers(-260, 261, b),
                      rng.integers(0, 4, b) * 90], axis=1)
    batched = jax.jit(jax.vmap(functools.partial(raytrace_update, origin=ORIGIN),
                               in_axes=(0, 0, 0, None)), static_argnums=3)
    got = np.asarray(batched(jnp.asarray(maps), jnp.asarray(depths),
                             jnp.asarray(poses, jnp.float32), camera))
    changed = 0
    for k in range(b):
        want = raytrace_update_reference(maps[k], depths[k], tuple(poses[k]), camera, ORIGIN)
        np.testing.assert_array_equal(got[k], want, err_msg=f"pose {poses[k]}")
        changed += int((want != maps[k]).sum())
    assert changed > 1000


@pytest.mark.parametrize("preset", ["cpu", "paper"])
@pytest.mark.parametrize("shape, origin", [((481, 481), ORIGIN), ((100, 100), (-50, -50)),
                                           ((121, 90), (-30, -70)), ((40, 300), (-5, -150))])
def test_grid_update_equals_the_whole_map_update(preset, shape, origin):
    """The tiled update marks exactly the cells the whole-map one does, for grid poses in
    and around maps smaller and larger than a tile (the last round up to 300 cells
    outside, where the column table's windows are clamped), three updates in a row."""
    camera = PRESETS[preset].camera
    rng = np.random.default_rng(sum(shape))
    b = 8
    maps = jnp.asarray(rng.integers(-1, 2, (b, *shape)).astype(np.int8))
    whole = jax.jit(jax.vmap(lambda g, d, p: raytrace_update(g, d, p, camera, origin)))
    tiled = jax.jit(jax.vmap(lambda g, d, p: raytrace_grid_update(g, d, p, camera, origin)))
    want, got, changed = maps, maps, 0
    for outside in (20, 20, 300):
        depths = jnp.asarray(np.stack([_random_scene(rng, camera) for _ in range(b)]))
        poses = jnp.asarray(np.stack(
            [rng.integers(origin[0] - outside, origin[0] + shape[0] + outside, b),
             rng.integers(origin[1] - outside, origin[1] + shape[1] + outside, b),
             rng.integers(0, 4, b) * 90], axis=1), jnp.float32)
        before = want
        want, got = whole(want, depths, poses), tiled(got, depths, poses)
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
        changed += int((want != before).sum())
    assert changed > 100


def test_view_tiles_cover_the_90_degree_wedge_only():
    # forward tile 0 (0..127 m ahead) sees laterally up to 127 m: lateral tile 1 is skipped
    assert view_tiles("cpu") == view_tiles("paper") == ((0, 0), (1, 0), (1, 1))
    wide = Camera(height=36, width=64, fov_deg=120.0)
    assert view_tiles(wide) is None  # reaches 442 m to a side: the whole map instead
    rng = np.random.default_rng(5)
    global_map = jnp.asarray(rng.integers(-1, 2, (481, 481)).astype(np.int8))
    depth = jnp.asarray(_random_scene(rng, wide))
    pose = jnp.asarray([12.0, -7.0, 90.0])
    np.testing.assert_array_equal(
        np.asarray(raytrace_grid_update(global_map, depth, pose, wide, ORIGIN)),
        np.asarray(raytrace_update(global_map, depth, pose, wide, ORIGIN)))


def test_vmap_equals_single_calls(cpu_camera):
    rng = np.random.default_rng(3)
    maps = jnp.asarray(rng.integers(-1, 2, (3, 481, 481)).astype(np.int8))
    depths = jnp.asarray(np.stack([wall_depth(cpu_camera, rng.uniform(5, 60, 64))
                                   for _ in range(3)]))
    poses = jnp.asarray([[0, 0, 0], [10.0, -20.0, 90.0], [-100, 40, 270]], jnp.float32)
    batch = jax.vmap(lambda g, d, p: raytrace_update(g, d, p, cpu_camera, ORIGIN))(maps, depths,
                                                                                  poses)
    for k in range(3):
        single = raytrace_update(maps[k], depths[k], poses[k], cpu_camera, ORIGIN)
        np.testing.assert_array_equal(np.asarray(batch[k]), np.asarray(single))


def test_custom_origin_and_shape(cpu_camera):
    global_map = np.full((60, 40), -1, np.int8)
    out = _update(global_map, wall_depth(cpu_camera, 20.0), (5, 3, 0), cpu_camera,
                  origin=(-10, -20))
    assert out.shape == (60, 40)
    assert int(out[5 + 19 + 10, 3 + 20]) == 1 and int(out[5 + 18 + 10, 3 + 20]) == 0


def test_ground_truth_map_uses_the_ray_tracers_band():
    lo = np.zeros((5, 4, 1), np.float32)
    hi = np.zeros((5, 4, 1), np.float32)
    hi[1, 2, 0] = 10.0  # tall building: in both bands
    hi[3, 1, 0] = 1.5  # low wall: under the 2-6 m flight band, inside the (1, 7) m sensed band
    hi[2, 0, 0] = 1.0  # kerb touching 1 m: in neither (open bands)
    lo[4, 3, 0], hi[4, 3, 0] = 7.0, 9.0  # overhang above 7 m: in neither
    lo[2, 3, 0], hi[2, 3, 0] = 6.5, 9.0  # canopy from 6.5 m: sensed, not blocking
    lo[0, 0, 0], hi[0, 0, 0] = 5.0, 8.0  # overlaps both
    m = Map("t", lo, hi, np.zeros((5, 4), np.uint8), (-2, -2))
    assert SENSED_BAND_M == (1.0, 7.0)
    gt = np.asarray(ground_truth_map(m))
    assert gt.dtype == np.int8
    want = np.zeros((5, 4), np.int8)
    want[1, 2] = want[0, 0] = want[3, 1] = want[2, 3] = 1
    np.testing.assert_array_equal(gt, want)
    flight = np.asarray(ground_truth_map(m, band=FLIGHT_BAND_M))
    want[3, 1] = want[2, 3] = 0  # the flight-blocking cells
    np.testing.assert_array_equal(flight, want)
    np.testing.assert_array_equal(flight, m.blocked())


def test_one_garbage_pixel_voids_its_column_only():
    depth = np.full((36, 64), 30.0, np.float32)  # an obstacle in every column
    depth[0, 3] = np.nan   # first row
    depth[35, 7] = -1.0    # last row
    depth[17, 60] = np.inf
    got = np.asarray(column_obstacles(depth, "cpu"))
    want = np.asarray(column_obstacles(np.full((36, 64), 30.0, np.float32), "cpu"))
    assert np.isnan(got[[3, 7, 60]]).all()
    keep = np.setdiff1d(np.arange(64), [3, 7, 60])
    assert np.isfinite(want[keep]).all()
    np.testing.assert_array_equal(got[keep], want[keep])


def test_garbage_depth_leaves_the_map_unknown():
    depth = np.full((36, 64), 30.0, np.float32)
    depth[:, 20:30] = np.nan
    depth[:, 40:45] = -5.0
    depth[:, 50:52] = np.inf
    out = np.asarray(raytrace_update(empty_map((81, 81)), depth, (0.0, 0.0, 0.0), "cpu",
                                     origin=(-40, -40)))
    clean = depth.copy()
    clean[:, 20:52] = 30.0
    ref = np.asarray(raytrace_update(empty_map((81, 81)), clean, (0.0, 0.0, 0.0), "cpu",
                                     origin=(-40, -40)))
    assert (out != -1).sum() < (ref != -1).sum()  # the garbage columns added nothing
    assert ((out != -1) <= (ref != -1)).all()     # and changed nothing the clean ones saw
    assert (out[out != -1] == ref[out != -1]).all()
    all_nan = np.asarray(raytrace_update(empty_map((81, 81)), np.full((36, 64), np.nan),
                                         (0.0, 0.0, 0.0), "cpu", origin=(-40, -40)))
    assert (all_nan == -1).all()
