"""The grid cache: every free (cell, heading) state's depth image and its 20 transitions.

One idea: the grid cache, from the region it covers and its state table to building,
verifying and loading it (over 400 lines, not split: each part exists for the cache).

A state is one integer: `state = cell_id * 4 + heading_index`, with `cell_id` counting the
free cells of the region in `[ix, iy]` row-major order. Stored in the user cache directory
(`cachedir.cache_dir()`), keyed by map sha256 + preset + region + `CACHE_FORMAT_VERSION`,
and checked on load (shapes, dtypes, and the CRC-32 of every file whose size, mtime or inode
moved since its CRC last matched): a corrupt or stale cache is rebuilt with a warning, never
used. The quick check misses an edit in place that keeps size, mtime and inode;
`verify_cache` (`wayfinder cache verify`) recomputes every file's CRC-32.
"""

from __future__ import annotations

import errno
import functools
import hashlib
import json
import os
import shutil
import warnings
import zlib
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import jax
import numpy as np

from wayfinder_jax.base.cachedir import cache_dir
from wayfinder_jax.base.config import (
    FORWARD,
    MOVE_DISTANCES_M,
    NUM_ACTIONS,
    NUM_HEADINGS,
    ROTATE_CCW,
    ROTATE_CW,
    STRAFE_LEFT,
    STRAFE_RIGHT,
    Camera,
    Preset,
    get_preset,
)
from wayfinder_jax.base.devices import shard_leading
from wayfinder_jax.base.progress import Progress
from wayfinder_jax.base.rundir import write_atomic
from wayfinder_jax.world.maps import Map, load_map, path_slug
from wayfinder_jax.world.render import make_scene, render_batch

CACHE_FORMAT_VERSION = 2  # bump whenever rendering or transitions change
DIRECTIONS = np.array([(1, 0), (0, 1), (-1, 0), (0, -1)], np.int32)  # heading index -> (dx, dy)
RENDER_BATCH = 256
NO_DEPTH = Preset("no-depth", Camera(height=0, width=0))
"""The preset of a `transition_grid`: no camera, empty `(N, 0, 0)` depth."""
NO_CACHE = "none"
"""The `Grid.build_stamp` of a grid read from no cache."""


@dataclass(frozen=True)
class Region:
    """Inclusive world-coordinate box `x0 <= x <= x1`, `y0 <= y <= y1` of cell centres."""

    x0: int
    y0: int
    x1: int
    y1: int

    @classmethod
    def whole(cls, world: Map) -> Region:
        return cls(*world.bounds)

    def validate(self, world: Map) -> Region:
        bx0, by0, bx1, by1 = world.bounds
        if not (bx0 <= self.x0 <= self.x1 <= bx1 and by0 <= self.y0 <= self.y1 <= by1):
            raise ValueError(f"region {self} is not inside the map bounds x in [{bx0}, {bx1}], "
                             f"y in [{by0}, {by1}] (and needs x0 <= x1, y0 <= y1)")
        return self

    @property
    def shape(self) -> tuple[int, int]:
        """Cells along x and y, `(x1 - x0 + 1, y1 - y0 + 1)` (as `Map.shape`)."""
        return self.x1 - self.x0 + 1, self.y1 - self.y0 + 1

    @property
    def origin(self) -> tuple[int, int]:
        """World coordinates `(x0, y0)` of the region's first cell (as `Map.origin`)."""
        return self.x0, self.y0

    @property
    def bounds(self) -> tuple[int, int, int, int]:
        """Inclusive `(x0, y0, x1, y1)` (as `Map.bounds`)."""
        return self.x0, self.y0, self.x1, self.y1

    def key(self) -> str:
        return f"{self.x0}_{self.y0}_{self.x1}_{self.y1}"

    def mask(self, world: Map) -> np.ndarray:
        """bool `(NX, NY)`: cells inside the region."""
        x = np.arange(world.shape[0]) + world.origin[0]
        y = np.arange(world.shape[1]) + world.origin[1]
        inside_x = (x >= self.x0) & (x <= self.x1)
        inside_y = (y >= self.y0) & (y <= self.y1)
        return inside_x[:, None] & inside_y[None, :]


def free_runs(free: np.ndarray, max_run: int = max(MOVE_DISTANCES_M)) -> np.ndarray:
    """int32 `(4, NX, NY)`: free cells in a row from each cell's neighbour along each heading.

    A translation advances 1 m at a time and halts at the last free cell before an
    obstacle or the bound, so moving d metres lands `min(d, run)` cells away.
    """
    nx, ny = free.shape
    padded = np.zeros((nx + 2 * max_run, ny + 2 * max_run), bool)
    padded[max_run:max_run + nx, max_run:max_run + ny] = free
    runs = np.zeros((NUM_HEADINGS, nx, ny), np.int32)
    for h, (dx, dy) in enumerate(DIRECTIONS):
        alive = np.ones((nx, ny), bool)
        for step in range(1, max_run + 1):
            x0, y0 = max_run + dx * step, max_run + dy * step
            alive &= padded[x0:x0 + nx, y0:y0 + ny]
            runs[h] += alive
    return runs


def transitions(free: np.ndarray):
    """The state table of a free mask.

    Returns `cell_index` int32 `(NX, NY)` (-1 where not free), `cells` int32 `(C, 2)` grid
    indices, and `next_state` int32 `(4 C, 20)` in the released action order.
    """
    cells = np.argwhere(free).astype(np.int32)
    cell_index = np.full(free.shape, -1, np.int32)
    cell_index[cells[:, 0], cells[:, 1]] = np.arange(len(cells), dtype=np.int32)
    runs = free_runs(free)
    n_states = len(cells) * NUM_HEADINGS
    heading = np.tile(np.arange(NUM_HEADINGS, dtype=np.int32), len(cells))
    cx = np.repeat(cells[:, 0], NUM_HEADINGS)
    cy = np.repeat(cells[:, 1], NUM_HEADINGS)
    base = np.repeat(np.arange(len(cells), dtype=np.int32) * NUM_HEADINGS, NUM_HEADINGS)
    nxt = np.empty((n_states, NUM_ACTIONS), np.int32)
    nxt[:, ROTATE_CW] = base + (heading - 1) % NUM_HEADINGS
    nxt[:, ROTATE_CCW] = base + (heading + 1) % NUM_HEADINGS
    for actions, turn in ((STRAFE_RIGHT, -1), (STRAFE_LEFT, 1), (FORWARD, 0)):
        direction = (heading + turn) % NUM_HEADINGS
        run = runs[direction, cx, cy]
        for dist, action in actions.items():
            moved = np.minimum(dist, run)
            tx = cx + DIRECTIONS[direction, 0] * moved
            ty = cy + DIRECTIONS[direction, 1] * moved
            nxt[:, action] = cell_index[tx, ty] * NUM_HEADINGS + heading
    return cell_index, cells, nxt


def poses_of_states(state_xy, states):
    """World `(x, y, heading_deg)` `(..., 3)` of state indices `(...)`, NumPy or JAX (the one
    state-to-pose rule): the state's cell position (`state_xy` `(N, 2)`: `Grid.state_xy()`
    or `EnvParams.state_xy`) and heading 90 x (state mod 4); the dtype is `state_xy`'s."""
    xp = jax.numpy if isinstance(state_xy, jax.Array) or isinstance(states, jax.Array) else np
    xy = state_xy[states]
    heading = (xp.asarray(states) % NUM_HEADINGS * 90).astype(xy.dtype)
    return xp.concatenate([xy, heading[..., None]], axis=-1)


@dataclass(frozen=True, eq=False)
class Grid:
    """A loaded grid cache (NumPy; `depth` may be a read-only memory map).

    depth: uint8 `(N, H, W)`; next_state: int32 `(N, 20)`; cells: int32 `(C, 2)` grid
    indices of the free cells, N = 4 C; cell_index: int32 `(NX, NY)`; bound_distance:
    float32 `(N,)` metres from the state's cell to the region bound along its heading.
    build_stamp: which build of the cache this is (`build_stamp`), `NO_CACHE` for a grid
    read from no cache (`transition_grid`).
    """

    map_name: str
    map_sha256: str
    preset: Preset
    region: Region
    origin: tuple[int, int]
    depth: np.ndarray
    next_state: np.ndarray
    cells: np.ndarray
    cell_index: np.ndarray
    bound_distance: np.ndarray
    path: Path | None = None
    build_stamp: str = NO_CACHE

    @property
    def num_states(self) -> int:
        return self.next_state.shape[0]

    def state_xy(self) -> np.ndarray:
        """float32 `(N, 2)` world position of each state (computed once, read-only)."""
        return self._state_xy

    @functools.cached_property
    def _state_xy(self) -> np.ndarray:
        xy = self.cells + np.asarray(self.origin, np.int32)
        table = np.repeat(xy, NUM_HEADINGS, axis=0).astype(np.float32)
        table.flags.writeable = False
        return table

    def state_of(self, x: float, y: float, heading_deg: float) -> int:
        """The state index of a pose; ValueError when it is off the grid or blocked."""
        return int(self.states_of(x, y, heading_deg))

    def states_of(self, x, y, heading_deg) -> np.ndarray:
        """int32 state indices of arrays of poses (vectorized `state_of`)."""
        x, y, heading = (np.asarray(v, np.float64) for v in (x, y, heading_deg))
        ix = np.floor(x + 0.5).astype(np.int64) - self.origin[0]
        iy = np.floor(y + 0.5).astype(np.int64) - self.origin[1]
        nx, ny = self.cell_index.shape
        on_grid = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        cell = np.where(on_grid, self.cell_index[np.clip(ix, 0, nx - 1), np.clip(iy, 0, ny - 1)],
                        -1)
        if (cell < 0).any():
            i = np.flatnonzero((cell < 0).ravel())[0]
            r = self.region
            raise ValueError(f"pose ({x.ravel()[i]:g}, {y.ravel()[i]:g}) is not a free cell of "
                             f"the grid (region x in [{r.x0}, {r.x1}], y in [{r.y0}, {r.y1}] "
                             f"of map {self.map_name!r})")
        if (heading % 90 != 0).any():
            bad = heading.ravel()[np.flatnonzero((heading % 90 != 0).ravel())[0]]
            raise ValueError(f"heading {bad:g} is not one of 0, 90, 180, 270 degrees")
        return (cell * NUM_HEADINGS + (heading // 90).astype(np.int64) % 4).astype(np.int32)

    def pose_of(self, state: int) -> tuple[int, int, int]:
        """World `(x, y, heading_deg)` of a state index."""
        if not 0 <= state < self.num_states:
            raise ValueError(f"state {state} is out of range [0, {self.num_states})")
        return tuple(int(v) for v in poses_of_states(self.state_xy(), int(state)))


def region_tables(world: Map, region: Region):
    """Free mask of the region and its state table: (free, cell_index, cells, next_state)."""
    free = ~world.blocked() & region.mask(world)
    return (free, *transitions(free))


def transition_grid(world: Map | str,
                    region: Region | tuple[int, int, int, int] | None = None) -> Grid:
    """The grid of a map's transitions alone: no images are rendered, read or written.

    Its `depth` is an empty uint8 `(N, 0, 0)` and its preset `NO_DEPTH`, so it serves
    policies that never look at depth (the greedy low level) and the path tools; a
    depth-reading policy or the ray-traced map needs `load_grid`.
    """
    world = load_map(world) if isinstance(world, str) else world
    region = Region.whole(world) if region is None else (
        region if isinstance(region, Region) else Region(*(int(v) for v in region)))
    region.validate(world)
    _, cell_index, cells, nxt = region_tables(world, region)
    return Grid(world.name, world.sha256(), NO_DEPTH, region, world.origin,
                depth=np.zeros((nxt.shape[0], 0, 0), np.uint8), next_state=nxt, cells=cells,
                cell_index=cell_index, bound_distance=bound_distances(world, region, cells))


def bound_distances(world: Map, region: Region, cells: np.ndarray) -> np.ndarray:
    """float32 `(4 C,)`: metres from each state's cell to the region bound along its heading."""
    x = cells[:, 0] + world.origin[0]
    y = cells[:, 1] + world.origin[1]
    per_heading = np.stack([region.x1 - x, region.y1 - y, x - region.x0, y - region.y0], 1)
    return per_heading.reshape(-1).astype(np.float32)


def _cache_key(world: Map, preset: Preset, region: Region) -> str:
    text = f"{world.sha256()}|{preset.name}|{preset.camera}|{region.key()}|v{CACHE_FORMAT_VERSION}"
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def grid_path(world: Map, preset: Preset, region: Region) -> Path:
    key = _cache_key(world, preset, region)
    return cache_dir() / "grids" / f"{path_slug(world.name)}-{preset.name}-{region.key()}-{key}"


def _crc_file(file: Path, advance=None, chunk: int = 1 << 24) -> int:
    """The CRC-32 of a file's bytes; `advance(n)` after each block read (a progress bar)."""
    crc = 0
    with open(file, "rb") as f:
        while block := f.read(chunk):
            crc = zlib.crc32(block, crc)
            if advance is not None:
                advance(len(block))
    return crc


ARRAYS = ("depth", "next_state", "cells", "cell_index", "bound_distance")
VERIFIED_FILE = "verified.json"
"""Each array file's `_stamp` when its CRC-32 last matched: a load recomputes the CRC only of
a file whose size, modification time or inode moved since (a whole-map depth file's CRC
costs 0.7 s, on every command)."""


def _stamp(file: Path) -> list[int]:
    info = file.stat()
    return [info.st_size, info.st_mtime_ns, info.st_ino]


def _write_stamps(cache: Path, stamps: dict) -> None:
    write_atomic(cache / VERIFIED_FILE, json.dumps(stamps, sort_keys=True).encode())


def _read_stamps(cache: Path) -> dict:
    try:
        stamps = json.loads((cache / VERIFIED_FILE).read_text())
    except (OSError, ValueError):
        return {}
    return stamps if isinstance(stamps, dict) else {}


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's live process
    return True


def _build_pid(folder: Path) -> int | None:
    """The PID of the process building into `folder` (`<cache>.tmp<PID>`), else None."""
    pid = folder.name.rpartition(".tmp")[2]
    return int(pid) if ".tmp" in folder.name and pid.isdigit() else None


def remove_dead_builds(folder: Path) -> list[Path]:
    """Delete the `<cache>.tmp<PID>` folders in `folder` whose building process is gone (an
    interrupted build leaves one, hundreds of MB); the removed paths."""
    removed = []
    for tmp in folder.glob("*.tmp*"):
        pid = _build_pid(tmp)
        if tmp.is_dir() and pid is not None and not _pid_alive(pid):
            shutil.rmtree(tmp, ignore_errors=True)
            removed.append(tmp)
    return removed


def reserve_disk(file: Path, out: Path) -> None:
    """Allocate the blocks of the (sparse) file `file` now; ValueError naming the cache and
    the space it needs when the disk cannot hold it (the temporary build is removed).
    Filesystems without `posix_fallocate` keep the sparse file."""
    size = file.stat().st_size
    try:
        with open(file, "r+b") as f:
            os.posix_fallocate(f.fileno(), 0, size)
    except (AttributeError, OSError) as err:
        if isinstance(err, OSError) and err.errno == errno.ENOSPC:
            shutil.rmtree(file.parent, ignore_errors=True)
            raise ValueError(f"cache {out}: the disk has no room for its {size / 1e9:.2f} GB "
                             f"of depth images in {out.parent}; free space, or point "
                             f"WAYFINDER_CACHE at another disk") from err
        # no posix_fallocate here (or not on this filesystem): build into the sparse file


def build_grid(world: Map, preset: Preset, region: Region, out: Path,
               show_progress: bool = True) -> None:
    """Render every state and write the cache to `out` (atomically: temp dir, then rename;
    the temp dirs of dead builds in the same folder are removed first)."""
    if out.parent.is_dir():
        remove_dead_builds(out.parent)
    _, cell_index, cells, nxt = region_tables(world, region)
    h, w = preset.camera.height, preset.camera.width
    tmp = out.with_name(out.name + f".tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    n = nxt.shape[0]
    depth = np.lib.format.open_memmap(tmp / "depth.npy", mode="w+", dtype=np.uint8,
                                      shape=(n, h, w))
    reserve_disk(tmp / "depth.npy", out)  # else a full disk is a bus error mid-build
    scene = make_scene(world, preset.camera)
    states = np.arange(n, dtype=np.int32)
    batch = RENDER_BATCH * len(jax.local_devices())
    label = f"cache {world.name}/{preset.name}"
    with Progress(n, label, unit="images", enabled=show_progress) as bar:
        pending = None
        for start in range(0, n, batch):
            chunk = states[start:start + batch]
            padded = np.pad(chunk, (0, batch - len(chunk)), mode="edge")
            c = cells[padded // NUM_HEADINGS]
            images = render_batch(scene, *shard_leading(c[:, 0], c[:, 1],
                                                        padded % NUM_HEADINGS))
            if pending is not None:  # write the previous batch while this one computes
                depth[pending[0]:pending[0] + pending[1]] = np.asarray(pending[2])[:pending[1]]
                bar.update(pending[1])
            pending = (start, len(chunk), images)
        if pending is not None:
            depth[pending[0]:pending[0] + pending[1]] = np.asarray(pending[2])[:pending[1]]
            bar.update(pending[1])
    depth.flush()
    del depth
    np.save(tmp / "next_state.npy", nxt)
    np.save(tmp / "cells.npy", cells)
    np.save(tmp / "cell_index.npy", cell_index)
    np.save(tmp / "bound_distance.npy", bound_distances(world, region, cells))
    meta = {
        "format_version": CACHE_FORMAT_VERSION,
        "map": world.name,
        "map_sha256": world.sha256(),
        "preset": preset.name,
        "image_shape": [h, w],
        "region": list(region.bounds),
        "origin": list(world.origin),
        "num_states": int(n),
        "crc32": {name: _crc_file(tmp / f"{name}.npy") for name in ARRAYS},
        "built": datetime.now(UTC).isoformat(),  # each build its own build_stamp
    }
    (tmp / "meta.json").write_text(json.dumps(meta, indent=2))
    _write_stamps(tmp, {name: _stamp(tmp / f"{name}.npy") for name in ARRAYS})
    shutil.rmtree(out, ignore_errors=True)
    tmp.rename(out)


def _verify(cache: Path, world: Map, preset: Preset, region: Region) -> str | None:
    """None when the cache `cache` is complete and intact, else what is wrong."""
    try:
        meta = json.loads((cache / "meta.json").read_text())
    except (OSError, ValueError) as err:
        return f"unreadable meta.json ({err})"
    if not isinstance(meta, dict) or not isinstance(meta.get("crc32"), dict) or not isinstance(
            meta.get("num_states"), int):
        return "meta.json is not a cache description (an object with num_states and crc32)"
    expected = {"format_version": CACHE_FORMAT_VERSION, "map_sha256": world.sha256(),
                "preset": preset.name, "region": list(region.bounds),
                "image_shape": [preset.camera.height, preset.camera.width]}
    for key, value in expected.items():
        if meta.get(key) != value:
            return f"stale cache: {key} is {meta.get(key)!r}, expected {value!r}"
    n = meta["num_states"]
    stamps, checked = _read_stamps(cache), {}
    shapes = {"depth": ((n, *expected["image_shape"]), np.uint8),
              "next_state": ((n, NUM_ACTIONS), np.int32),
              "cells": ((n // NUM_HEADINGS, 2), np.int32),
              "cell_index": (world.shape, np.int32),
              "bound_distance": ((n,), np.float32)}
    for name, (shape, dtype) in shapes.items():
        file = cache / f"{name}.npy"
        try:
            arr = np.load(file, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as err:
            return f"{name}.npy unreadable ({err})"
        if arr.shape != tuple(shape) or arr.dtype != dtype:
            return f"{name}.npy has shape {arr.shape} {arr.dtype}, expected {shape} {dtype}"
        checked[name] = _stamp(file)
        if stamps.get(name) != checked[name] and _crc_file(file) != meta["crc32"].get(name):
            return f"{name}.npy fails its CRC-32 check (corrupt)"
    if checked != stamps:
        try:
            _write_stamps(cache, checked)
        except OSError:
            pass  # a read-only cache is checked in full every time
    return None


def load_grid(world: Map | str, preset: Preset | str = "cpu",
              region: Region | tuple[int, int, int, int] | None = None, *,
              build: bool = True, show_progress: bool = True) -> Grid:
    """Load (building when missing, stale or corrupt) the grid cache of a map and preset."""
    world = load_map(world) if isinstance(world, str | Path) else world
    if not isinstance(world, Map):
        raise ValueError(f"load_grid needs a Map or a map name or .npz path, got "
                         f"{type(world).__name__}")
    preset = get_preset(preset)
    if region is None:
        region = Region.whole(world)
    elif not isinstance(region, Region):
        values = list(region) if isinstance(region, list | tuple) else None
        if values is None or len(values) != 4 or not all(
                isinstance(v, int | np.integer) and not isinstance(v, bool) for v in values):
            raise ValueError(f"a region is four integers (x0, y0, x1, y1), got {region!r}")
        region = Region(*(int(v) for v in values))
    region.validate(world)
    cache = grid_path(world, preset, region)
    problem = _verify(cache, world, preset, region) if cache.exists() else "missing"
    if problem is not None:
        if not build:
            raise ValueError(f"no usable grid cache at {cache}: {problem}")
        if problem != "missing":
            warnings.warn(f"rebuilding the grid cache at {cache}: {problem}", stacklevel=2)
        build_grid(world, preset, region, cache, show_progress=show_progress)
    arrays = {name: np.load(cache / f"{name}.npy", mmap_mode="r" if name == "depth" else None,
                            allow_pickle=False) for name in ARRAYS}
    return Grid(world.name, world.sha256(), preset, region, world.origin, path=cache,
                build_stamp=build_stamp(cache), **arrays)


def build_stamp(cache: Path) -> str:
    """16 hex digits of the sha256 of the cache's meta.json, which holds its build time and
    CRCs: every build of a cache has its own, so outcomes keyed by it (`LowLevelStore`) never
    mix two builds."""
    return hashlib.sha256((cache / "meta.json").read_bytes()).hexdigest()[:16]


def grid_caches(root: Path) -> list[Path]:
    """The finished grid caches in `root` (`cache_dir()/grids`), sorted (no builds in
    progress: those are `<cache>.tmp<PID>`)."""
    return sorted(p for p in root.glob("*") if p.is_dir() and _build_pid(p) is None)


def cache_bytes(cache: Path) -> int:
    """The bytes `verify_cache` reads: the array files of the cache `cache`."""
    return sum(f.stat().st_size for name in ARRAYS if (f := cache / f"{name}.npy").is_file())


def verify_cache(cache: Path, advance=None) -> list[str]:
    """The full check of the cache `cache`: every array file's CRC-32 recomputed against
    the one meta.json recorded at the build (`advance(n)` per block read). Returns the bad
    files, each with what is wrong (none: intact); a bad cache's verified.json is removed,
    so the next load checks it in full and rebuilds it."""
    try:
        recorded = json.loads((cache / "meta.json").read_text())["crc32"]
        problems = [f"{cache / f'{name}.npy'} fails its CRC-32 check (corrupt)"
                    for name in ARRAYS
                    if _crc_file(cache / f"{name}.npy", advance) != recorded[name]]
    except (OSError, ValueError, KeyError, TypeError) as err:
        problems = [f"{cache} is unreadable ({type(err).__name__}: {err})"]
    if problems:
        (cache / VERIFIED_FILE).unlink(missing_ok=True)
    return problems
