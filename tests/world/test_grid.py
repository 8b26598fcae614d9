"""Grid cache: hand-derived collision halting on `mini`, cache verification, regions."""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from wayfinder_jax import load_grid
from wayfinder_jax.base.config import ROTATE_CCW, ROTATE_CW
from wayfinder_jax.world.grid import (
    Region,
    free_runs,
    grid_path,
    remove_dead_builds,
    transition_grid,
    transitions,
    verify_cache,
)
from wayfinder_jax.world.maps import load_map, path_slug

ROT_CW, ROT_CCW = ROTATE_CW, ROTATE_CCW
RIGHT = {d: 2 + i for i, d in enumerate((1, 2, 4, 8, 16, 32))}
LEFT = {d: 8 + i for i, d in enumerate((1, 2, 4, 8, 16, 32))}
FORWARD = {d: 14 + i for i, d in enumerate((1, 2, 4, 8, 16, 32))}


def move(grid, pose, action):
    return grid.pose_of(int(grid.next_state[grid.state_of(*pose), action]))


@pytest.mark.parametrize(("pose", "action", "expected"), [
    # the long wall (y = 7, x -16..-2) halts a northward move at y = 6
    ((-9, 3, 90), FORWARD[1], (-9, 4, 90)),
    ((-9, 3, 90), FORWARD[2], (-9, 5, 90)),
    ((-9, 3, 90), FORWARD[4], (-9, 6, 90)),
    ((-9, 3, 90), FORWARD[32], (-9, 6, 90)),
    # inside the U (arms y = 1 and y = 11, back wall x = 16): every way out but west halts
    ((10, 6, 0), FORWARD[32], (15, 6, 0)),
    ((10, 6, 0), LEFT[8], (10, 10, 0)),  # facing east, left is north
    ((10, 6, 0), RIGHT[8], (10, 2, 0)),  # right is south
    ((10, 6, 0), RIGHT[2], (10, 4, 0)),
    ((10, 6, 180), FORWARD[16], (-6, 6, 180)),  # west is open: the whole 16 m
    # strafes relative to a north heading: right is east, left is west
    ((-9, 3, 90), RIGHT[4], (-5, 3, 90)),
    ((-9, 3, 90), LEFT[4], (-13, 3, 90)),
    # the map bound (x max = 20) halts like an obstacle
    ((18, -1, 0), FORWARD[8], (20, -1, 0)),
    # overhang (bridge deck at 7-8 m) and a low car (1.5 m) do not block
    ((-6, -9, 90), FORWARD[8], (-6, -1, 90)),
    ((-15, 11, 90), FORWARD[4], (-15, 15, 90)),
    # rotations: clockwise lowers the heading
    ((-9, 3, 90), ROT_CW, (-9, 3, 0)),
    ((-9, 3, 90), ROT_CCW, (-9, 3, 180)),
    ((-9, 3, 0), ROT_CW, (-9, 3, 270)),
    ((-9, 3, 270), ROT_CCW, (-9, 3, 0)),
])
def test_collision_halting(mini_grid, pose, action, expected):
    assert move(mini_grid, pose, action) == expected


def test_transitions_stay_on_free_cells(mini_grid):
    nxt = mini_grid.next_state
    assert nxt.min() >= 0 and nxt.max() < mini_grid.num_states
    # translations keep the heading; rotations keep the cell
    heading = np.arange(mini_grid.num_states) % 4
    np.testing.assert_array_equal(nxt[:, 2:] % 4, heading[:, None].repeat(18, 1))
    np.testing.assert_array_equal(nxt[:, :2] // 4, (np.arange(mini_grid.num_states) // 4)[:, None]
                                  .repeat(2, 1))


def test_free_runs_hand_case():
    free = np.array([[1, 1, 1, 0, 1]], bool).T  # x = 0..4, one row
    runs = free_runs(free, max_run=4)
    np.testing.assert_array_equal(runs[0, :, 0], [2, 1, 0, 1, 0])  # +x
    np.testing.assert_array_equal(runs[2, :, 0], [0, 1, 2, 3, 0])  # -x (blocked cells too)
    cell_index, cells, nxt = transitions(free)
    assert len(cells) == 4 and cell_index[3, 0] == -1


def test_pose_errors(mini_grid):
    with pytest.raises(ValueError, match="not a free cell"):
        mini_grid.state_of(-9, 7, 90)  # the wall
    with pytest.raises(ValueError, match="not a free cell"):
        mini_grid.state_of(100, 0, 0)
    with pytest.raises(ValueError, match="heading"):
        mini_grid.state_of(-9, 3, 45)
    with pytest.raises(ValueError, match="out of range"):
        mini_grid.pose_of(mini_grid.num_states)


def test_cache_is_reused(mini_map, mini_grid):
    again = load_grid(mini_map, "cpu", show_progress=False)
    assert again.path == mini_grid.path
    np.testing.assert_array_equal(again.depth[:50], mini_grid.depth[:50])


def test_corrupt_cache_is_rebuilt(mini_map, tmp_path, monkeypatch):
    monkeypatch.setenv("WAYFINDER_CACHE", str(tmp_path))
    region = Region(-20, -20, -5, -5)
    grid = load_grid(mini_map, "cpu", region=region, show_progress=False)
    original = np.array(grid.depth)
    path = grid_path(mini_map, grid.preset, region)
    assert path.parent.parent == tmp_path / "grids" or str(path).startswith(str(tmp_path))
    raw = bytearray((path / "depth.npy").read_bytes())
    raw[-100] ^= 0xFF  # flip one pixel's bits
    (path / "depth.npy").write_bytes(bytes(raw))
    with pytest.warns(UserWarning, match="CRC-32"):
        rebuilt = load_grid(mini_map, "cpu", region=region, show_progress=False)
    np.testing.assert_array_equal(np.asarray(rebuilt.depth), original)
    (path / "next_state.npy").write_bytes(b"garbage")
    with pytest.warns(UserWarning, match="next_state"):
        load_grid(mini_map, "cpu", region=region, show_progress=False)
    with pytest.raises(ValueError, match="no usable grid cache"):
        (path / "meta.json").write_text("{")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            load_grid(mini_map, "cpu", region=region, build=False)


def test_a_full_disk_is_one_clear_error_not_a_bus_error(mini_map, tmp_path, monkeypatch):
    """The depth file is a sparse memmap: on a full disk its pages fail as a bus error
    (rc 135) mid-build, so the build reserves the blocks first."""
    import errno
    import os

    monkeypatch.setenv("WAYFINDER_CACHE", str(tmp_path))

    def full(fd, offset, length):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "posix_fallocate", full)
    with pytest.raises(ValueError, match=r"the disk has no room for its 0.0\d GB of depth "
                                         r"images.*WAYFINDER_CACHE"):
        load_grid(mini_map, "cpu", region=Region(-20, -20, -5, -5), show_progress=False)
    assert not list(tmp_path.rglob("*.tmp*"))  # the temporary build is gone

    def unsupported(fd, offset, length):
        raise OSError(errno.EOPNOTSUPP, "Operation not supported")

    monkeypatch.setattr(os, "posix_fallocate", unsupported)  # e.g. some network disks
    grid = load_grid(mini_map, "cpu", region=Region(-20, -20, -5, -5), show_progress=False)
    assert grid.num_states > 0


def test_region_crop(mini_map, tmp_path, monkeypatch):
    monkeypatch.setenv("WAYFINDER_CACHE", str(tmp_path))
    region = Region(-20, -20, -5, -5)
    grid = load_grid(mini_map, "cpu", region=region, show_progress=False)
    xy = grid.state_xy()
    assert xy[:, 0].max() <= -5 and xy[:, 1].max() <= -5
    # the region bound halts moves like the map bound
    assert move(grid, (-8, -10, 0), FORWARD[32]) == (-5, -10, 0)
    with pytest.raises(ValueError, match="not inside the map bounds"):
        load_grid(mini_map, "cpu", region=(-30, 0, 0, 0))


@pytest.mark.slow
def test_two_cpu_devices_build_the_same_cache(mini_map, tmp_path):
    """Batches sharded over two CPU devices render exactly what one device renders."""
    import json
    import os
    import subprocess
    import sys

    script = (
        "import jax, json; jax.config.update('jax_num_cpu_devices', 2)\n"
        "from wayfinder_jax import load_grid\n"
        "g = load_grid('mini', 'cpu', region=(-20, -20, 0, 0), show_progress=False)\n"
        "print(json.dumps({'devices': len(jax.devices()), 'crc': json.load(open(g.path / "
        "'meta.json'))['crc32']['depth']}))\n")
    env = dict(os.environ, WAYFINDER_CACHE=str(tmp_path / "two"))
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, check=True, timeout=300)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    single = load_grid(mini_map, "cpu", region=(-20, -20, 0, 0), show_progress=False)
    assert result["devices"] == 2
    assert result["crc"] == json.loads((single.path / "meta.json").read_text())["crc32"]["depth"]


def test_named_actions_are_the_released_order():
    from wayfinder_jax.base.config import FORWARD, STRAFE_LEFT, STRAFE_RIGHT, action_name

    assert (ROTATE_CW, ROTATE_CCW) == (0, 1)
    assert list(STRAFE_RIGHT.values()) == [2, 3, 4, 5, 6, 7]
    assert list(STRAFE_LEFT.values()) == [8, 9, 10, 11, 12, 13]
    assert FORWARD == {1: 14, 2: 15, 4: 16, 8: 17, 16: 18, 32: 19}
    assert action_name(17) == "forward 8 m" and action_name(9) == "strafe left 2 m"
    with pytest.raises(ValueError, match="action 20 is out of range"):
        action_name(20)


@pytest.mark.parametrize("region, match", [([1, 2], "four integers"), ((0, 0, 5.5, 5), "four "
                                          "integers"), ("0,0,5,5", "four integers")])
def test_a_bad_region_is_one_clear_error(mini_map, region, match):
    with pytest.raises(ValueError, match=match):
        load_grid(mini_map, "cpu", region=region)


def test_load_grid_needs_a_map():
    with pytest.raises(ValueError, match="load_grid needs a Map or a map name"):
        load_grid(None)


def test_region_shape_origin_bounds_match_the_map_conventions(mini_map):
    region = Region(-20, -10, -5, 3)
    assert region.shape == (16, 14) and region.origin == (-20, -10)
    assert region.bounds == (-20, -10, -5, 3)
    whole = Region.whole(mini_map)
    assert (whole.shape, whole.origin, whole.bounds) == (mini_map.shape, mini_map.origin,
                                                         mini_map.bounds)
    assert region.mask(mini_map).sum() == region.shape[0] * region.shape[1]


def test_a_hostile_map_name_stays_inside_the_cache(write_small_map, tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("WAYFINDER_CACHE", str(cache))
    world = load_map(write_small_map(tmp_path / "evil.npz", "../../x/pwn"))
    assert world.name == "../../x/pwn" and path_slug(world.name) == "x-pwn"
    grid = load_grid(world, "cpu", show_progress=False)
    assert grid.path.resolve().is_relative_to(cache.resolve())
    assert not (tmp_path / "x").exists() and not (cache.parent.parent / "x").exists()


def test_dead_build_temp_dirs_are_removed(tmp_path):
    dead = tmp_path / "mini-cpu-x.tmp999999999"
    dead.mkdir()
    (dead / "depth.npy").write_bytes(b"x" * 1000)
    alive = tmp_path / f"mini-cpu-y.tmp{os.getpid()}"
    alive.mkdir()
    assert remove_dead_builds(tmp_path) == [dead]
    assert not dead.exists() and alive.exists()


def test_a_cache_meta_of_the_wrong_structure_is_rebuilt(write_small_map, tmp_path,
                                                        monkeypatch):
    monkeypatch.setenv("WAYFINDER_CACHE", str(tmp_path / "cache"))
    world = load_map(write_small_map(tmp_path / "small.npz", "small"))
    grid = load_grid(world, "cpu", show_progress=False)
    (grid.path / "meta.json").write_text("[]")
    with pytest.warns(UserWarning, match="meta.json is not a cache description"):
        again = load_grid(world, "cpu", show_progress=False)
    assert np.array_equal(again.depth, grid.depth)
    assert json.loads((grid.path / "meta.json").read_text())["num_states"] == grid.num_states


def test_a_cache_checked_once_is_not_checked_again_until_a_file_moves(mini_map, tmp_path,
                                                                       monkeypatch):
    """verified.json: the CRC-32 runs again only for a file whose size, mtime or inode moved."""
    import wayfinder_jax.world.grid as grid_module

    monkeypatch.setenv("WAYFINDER_CACHE", str(tmp_path))
    region = Region(-20, -20, -5, -5)
    grid = load_grid(mini_map, "cpu", region=region, show_progress=False)
    path = grid_path(mini_map, grid.preset, region)
    stamps = json.loads((path / "verified.json").read_text())
    assert sorted(stamps) == sorted(grid_module.ARRAYS)
    crcs = []
    real = grid_module._crc_file
    monkeypatch.setattr(grid_module, "_crc_file", lambda f: crcs.append(f.name) or real(f))
    load_grid(mini_map, "cpu", region=region, show_progress=False)
    assert crcs == []
    data = (path / "cells.npy").read_bytes()
    (path / "cells.npy").unlink()
    (path / "cells.npy").write_bytes(data)  # the same bytes in a new file: checked again
    load_grid(mini_map, "cpu", region=region, show_progress=False)
    assert crcs == ["cells.npy"]


def _corrupt_in_place(file: Path) -> None:
    """Flip one byte through a writable memory map and put the mtime back."""
    before = file.stat()
    data = np.load(file, mmap_mode="r+")
    data.reshape(-1)[-100] ^= 0xFF
    data.flush()
    del data
    os.utime(file, ns=(before.st_atime_ns, before.st_mtime_ns))


def test_the_full_check_finds_an_edit_in_place_the_quick_check_misses(mini_map,
                                                                       mini_cache_copy):
    """Accepted at load (the trade-off: size + mtime + inode stamps); `verify_cache` names
    the file, and the next load checks in full (a stale stamp can no longer pass it)."""
    assert load_grid(mini_map, "cpu", show_progress=False).path == mini_cache_copy
    assert verify_cache(mini_cache_copy) == []
    _corrupt_in_place(mini_cache_copy / "depth.npy")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_grid(mini_map, "cpu", show_progress=False)  # the quick check passes it
    read = []
    assert verify_cache(mini_cache_copy, read.append) == [
        f"{mini_cache_copy / 'depth.npy'} fails its CRC-32 check (corrupt)"]
    assert sum(read) == sum(f.stat().st_size for f in mini_cache_copy.glob("*.npy"))
    with pytest.raises(ValueError, match="depth.npy fails its CRC-32 check"):
        load_grid(mini_map, "cpu", build=False)


def test_each_build_of_a_cache_has_its_own_stamp(mini_map, mini_grid, tmp_path, monkeypatch):
    """The outcome store keys outcomes by it: a rebuilt cache's are not the old one's."""
    assert load_grid(mini_map, "cpu", show_progress=False).build_stamp == mini_grid.build_stamp
    monkeypatch.setenv("WAYFINDER_CACHE", str(tmp_path))
    region = Region(-20, -20, -16, -16)
    first = load_grid(mini_map, "cpu", region=region, show_progress=False)
    (first.path / "meta.json").write_text("{")
    with pytest.warns(UserWarning, match="rebuilding"):
        second = load_grid(mini_map, "cpu", region=region, show_progress=False)
    assert len(first.build_stamp) == 16 and second.build_stamp != first.build_stamp
    assert transition_grid(mini_map).build_stamp == "none"
