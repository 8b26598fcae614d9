"""Several layouts in one env: their grid caches stacked into one `EnvParams`.

    stack = stack_layouts([grid_a, grid_b], [paths_a, paths_b])   # each grid's own PathSet
    stack.params    # EnvParams over N_a + N_b states: jit, reset and step as for one grid
    stack.offsets   # int (K + 1,): layout k owns the states [offsets[k], offsets[k + 1])

A layout keeps its states in their order, shifted by its offset, and its `next_state` rows
point into its own block only, so an episode (and every transition the replay buffer keeps
as state indices) stays in the layout it started in. The path sets are merged and stay sorted
by optimal count, so every curriculum level draws from all layouts, each in proportion to its
paths at that level. The stacked depth is one read-only host array handed to the device
without a second copy (`env.device_array`); memory: `layout_bytes`.

    reference_of("runs/copy.npz")   # "neighborhood-s24" when the file holds that map

A layout is known by its content: `map_sha256` of a reference name is the manifest's, of a
file its arrays' (`Map.sha256`), so a reference map passed by path or copied under another
name is that reference map to the training guards (`experiments.runner.check_trainable`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from wayfinder_jax.base.progress import Progress
from wayfinder_jax.envs.env import EnvParams, check_episode_inputs, params_from_tables
from wayfinder_jax.paths.pathset import PathSet, level_offsets
from wayfinder_jax.world.grid import Grid


@dataclass(frozen=True)
class LayoutStack:
    """`stack_layouts`' result: the env params over every layout, each layout's first state
    `offsets` int64 `(K + 1,)` (the last entry is the total) and the layouts' map names."""

    params: EnvParams
    offsets: np.ndarray
    names: tuple[str, ...]

    def layout_of(self, states) -> np.ndarray:
        """int `(...)`: the layout index of each (stacked) state index."""
        return np.searchsorted(self.offsets, np.asarray(states), side="right") - 1


def _manifest_maps() -> dict[str, dict]:
    from wayfinder_jax.world.maps import MANIFEST, REFERENCE_DIR

    file = REFERENCE_DIR / MANIFEST
    return json.loads(file.read_text())["maps"] if file.is_file() else {}


def map_sha256(name: str) -> str:
    """The content sha256 of a map: a reference name's from the manifest, a map file's from
    its arrays (`Map.sha256`, its name aside); ValueError when it is neither."""
    from wayfinder_jax.world.maps import load_map

    entry = _manifest_maps().get(str(name))
    return entry["sha256"] if entry is not None else load_map(name).sha256()


def reference_of(name: str) -> str | None:
    """The reference map whose content `name` (a reference name or a map file) holds, or
    None for a map of one's own."""
    sha = map_sha256(name)
    return next((ref for ref, entry in sorted(_manifest_maps().items())
                 if entry["sha256"] == sha), None)


def layout_bytes(grid: Grid) -> int:
    """Host bytes one layout adds to a stack: its depth, transition, position and bound
    tables."""
    return (grid.depth.nbytes + grid.next_state.nbytes + grid.state_xy().nbytes
            + grid.bound_distance.nbytes)


DEVICE_ALIGNMENT = 64
"""Bytes: the CPU backend aliases a read-only host array only when its data starts on such a
boundary, and copies it otherwise (`np.concatenate` gives 16)."""


def aligned_stack(arrays: Sequence[np.ndarray], show_progress: bool = False) -> np.ndarray:
    """The arrays `(N_k, ...)` (one dtype, one trailing shape) one after another, `(sum N_k,
    ...)`, read-only, starting on a `DEVICE_ALIGNMENT` boundary and filled in place, so that
    `env.device_array` hands it over without a copy (8 whole layouts: 13.6 GB once, not
    twice). `show_progress`: a bar over the MiB copied (memory-mapped caches are read from
    disk here)."""
    dtype, tail = arrays[0].dtype, arrays[0].shape[1:]
    rows_in_all = sum(len(a) for a in arrays)
    row_bytes = int(np.prod(tail, dtype=np.int64)) * dtype.itemsize
    raw = np.empty(rows_in_all * row_bytes + DEVICE_ALIGNMENT, np.uint8)
    start = -raw.ctypes.data % DEVICE_ALIGNMENT
    out = raw[start:start + rows_in_all * row_bytes].view(dtype).reshape(rows_in_all, *tail)
    block = max(1, (64 << 20) // max(row_bytes, 1))  # rows a bar step: about 64 MiB
    row = 0
    with Progress(rows_in_all * row_bytes >> 20, "stack layouts", unit="MiB",
                  enabled=show_progress) as bar:
        for a in arrays:
            for lo in range(0, len(a), block):
                rows = a[lo:lo + block]
                out[row:row + len(rows)] = rows
                row += len(rows)
                bar.update((row * row_bytes >> 20) - bar.done)  # whole MiB copied so far
    out.flags.writeable = False
    return out


def merge_pathsets(pathsets: Sequence[PathSet], offsets: Sequence[int]) -> PathSet:
    """One `PathSet` of several layouts' sets, starts shifted by their layout's offset, sorted
    by optimal count (stable: layout order, then each set's own order, within a level)."""
    start = np.concatenate([np.asarray(p.start, np.int64) + off
                            for p, off in zip(pathsets, offsets, strict=True)])
    goal = np.concatenate([np.asarray(p.goal) for p in pathsets])
    optimal = np.concatenate([np.asarray(p.optimal) for p in pathsets])
    order = np.argsort(optimal, kind="stable")
    optimal = optimal[order].astype(np.int32)
    return PathSet(jnp.asarray(start[order].astype(np.int32)), jnp.asarray(goal[order]),
                   jnp.asarray(optimal), jnp.asarray(level_offsets(optimal)))


def stack_layouts(grids: Sequence[Grid], pathsets: Sequence[PathSet],
                  show_progress: bool = False, **constants) -> LayoutStack:
    """The env params of several layouts (grids of one preset) with their path sets (each in
    its own grid's state indices); `constants` as `WayFinderEnv.make_params`;
    `show_progress`: a bar while the depth is stacked (`aligned_stack`). ValueError when
    the grids' images differ in size, a path set does not fit its grid, or the stack would
    overflow int32 state indices."""
    if not grids or len(grids) != len(pathsets):
        raise ValueError(f"stack_layouts needs one path set per grid, got {len(grids)} grids "
                         f"and {len(pathsets)} path sets")
    shapes = {g.depth.shape[1:] for g in grids}
    if len(shapes) > 1:
        raise ValueError(f"layouts must share one sensor preset; their images are "
                         f"{sorted(shapes)} ({[g.map_name for g in grids]})")
    sizes = [g.num_states for g in grids]
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    if offsets[-1] >= 2 ** 31:
        raise ValueError(f"{offsets[-1]:,} states in all do not fit int32 state indices")
    for grid, paths in zip(grids, pathsets, strict=True):
        check_episode_inputs(grid.num_states, paths, constants)
    depth = aligned_stack([g.depth for g in grids], show_progress)
    next_state = np.concatenate([g.next_state + np.int32(off)
                                 for g, off in zip(grids, offsets[:-1], strict=True)])
    params = params_from_tables(depth, next_state,
                                np.concatenate([g.state_xy() for g in grids]),
                                np.concatenate([g.bound_distance for g in grids]),
                                merge_pathsets(pathsets, offsets[:-1]), **constants)
    return LayoutStack(params, offsets, tuple(g.map_name for g in grids))
