"""`coastline` (AirSim Coastline): "the largest map with open oceans, and a road cutting
through the coast with trees, rocks, and small islands".

Open sea to the south-east behind an irregular shore with coves; land that rises inland in
terrain relief (dunes and slopes below the flight band, which the depth camera sees, and
hills, headlands and cliffs above it); a curved coastal road cut through the relief, lined by
forest edges of low-crowned pines whose crowns reach into the flight band; rocks on the beach
and in the shallows, and small islands with cliffs and trees.
"""

from __future__ import annotations

import numpy as np

from wayfinder_jax.world.canvas import Canvas, distance_from, smooth_noise
from wayfinder_jax.world.canvas import quantize as _q
from wayfinder_jax.world.maps import (
    TERRAIN_GRASS,
    TERRAIN_GROUND,
    TERRAIN_ROAD,
    TERRAIN_SAND,
    TERRAIN_WATER,
)

HILL_LEVEL = 0.36
"""Relief noise above which the land is a hill (blocks flight)."""
RELIEF_M = 1.7
"""Highest dune / slope below the flight band, metres."""
LOW_CROWN_SHARE = 0.15
"""Share of pines whose crowns reach down into the flight band."""
FOREST_SPACING = 22
WOODS_SPACING = 55
"""One tree per this many free cells of the forest edge / the inland woods."""


def _pine(c: Canvas, rng, x, y) -> None:
    """A conifer: trunk solid to the top, a narrow crown from 6.5-8 m up, or for
    `LOW_CROWN_SHARE` of them from 2.5-5 m (inside the band)."""
    top = _q(rng.uniform(9, 16))
    crown = c.disk(x, y, float(rng.uniform(1.5, 2.8)))
    low = rng.random() < LOW_CROWN_SHARE
    c.floating(crown, _q(rng.uniform(2.5, 5.0) if low else rng.uniform(6.5, 8.0)), top)
    c.solid((int(round(x)), int(round(y))), top)


def _broadleaf(c: Canvas, rng, x, y) -> None:
    """A coastal broadleaf: trunk, a wide crown above the band."""
    top = _q(rng.uniform(8, 13))
    c.floating(c.disk(x, y, float(rng.uniform(2.5, 4.5))), _q(rng.uniform(6.5, 7.5)), top)
    c.solid((int(round(x)), int(round(y))), top)


def _road_curve(rng, nx: int, ny: int, shore_y: np.ndarray, offset: float) -> np.ndarray:
    """float64 `(NX,)`: the road's y at each x, `offset` m inland of a smoothed shore."""
    k = 41
    padded = np.pad(shore_y, k, mode="edge")
    smooth = np.convolve(padded, np.ones(2 * k + 1) / (2 * k + 1), mode="same")[k:-k]
    wiggle = rng.uniform(6, 14) * np.sin(np.arange(nx) / rng.uniform(35, 60)
                                         + rng.uniform(0, 2 * np.pi))
    return smooth + offset + wiggle


def generate(rng: np.random.Generator, nx: int, ny: int) -> Canvas:
    """The coastline map: shore, relief, the road and its forest, trees, rocks, islands,
    boats, drawn in that order (each step draws from `rng` in turn)."""
    c = Canvas(nx, ny, TERRAIN_GRASS)
    iy = np.indices((nx, ny), dtype=np.float64)[1]
    shore_y, water = _shore(rng, nx, ny)
    land = ~water
    sea_dist = distance_from(water, 120)
    land_dist = distance_from(land, 40)
    c.paint(water, TERRAIN_WATER)
    c.paint(land & (sea_dist < rng.uniform(6, 10)), TERRAIN_SAND)
    relief = _relief(c, rng, land, sea_dist)
    cut, forest = _road_and_forest(c, rng, land, iy - _road_curve(
        rng, nx, ny, shore_y, rng.uniform(55, 75))[:, None])
    _inland_trees(c, rng, land & ~cut, forest, relief, sea_dist)
    _rocks(c, rng, (water & (land_dist < 25)) | (land & (sea_dist < 8)))
    _islands(c, rng, land_dist)
    _boats(c, rng, water & (land_dist > 20))
    return c


def _shore(rng, nx: int, ny: int) -> tuple[np.ndarray, np.ndarray]:
    """float64 `(NX,)` the shore line's y at each x (a diagonal with large bends) and bool
    `(NX, NY)` the water: south-east of it, with noisy coves."""
    ix, iy = np.indices((nx, ny), dtype=np.float64)
    base = (0.50 * ny - 0.40 * (ix[:, 0] - nx / 2)
            + rng.uniform(20, 35) * np.sin(ix[:, 0] / 60 + rng.uniform(0, 2 * np.pi)))
    s = iy - base[:, None] + 28 * smooth_noise(rng, nx, ny, 60, 4)
    return base, s < 0


def _relief(c: Canvas, rng, land: np.ndarray, sea_dist: np.ndarray) -> np.ndarray:
    """Terrain relief: dunes near the beach, rolling slopes, hills and headland cliffs
    inland. Returns the relief noise, float `(NX, NY)`."""
    nx, ny = land.shape
    relief = smooth_noise(rng, nx, ny, 48, 4)
    rise = np.clip(sea_dist / 60.0, 0, 1)
    ground = np.where(land, RELIEF_M * (0.5 + 0.5 * smooth_noise(rng, nx, ny, 9, 2)) * rise, 0.0)
    hills = land & (relief > HILL_LEVEL) & (sea_dist > 6)
    hill_h = 6.0 + 60.0 * (relief - HILL_LEVEL) + 4.0 * rise
    cliff = land & (sea_dist <= 6) & (relief > 0.05)  # headlands end in cliffs at the sea
    c.solid_field(land, _q(ground, 0.25))
    c.solid_field(hills | cliff, _q(np.where(cliff & ~hills, 12.0 + 40 * relief, hill_h)))
    c.paint(hills | cliff, TERRAIN_GROUND)
    return relief


def _road_and_forest(c: Canvas, rng, land: np.ndarray,
                     across: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The coastal road, cut through the relief, with ragged forest edges (with clearings)
    on both sides; `across` is each cell's signed distance from the road's centre line, m.
    Returns bool `(NX, NY)` the cut and the forest edge."""
    nx, ny = land.shape
    road = land & (np.abs(across) <= 4)
    cut = land & (np.abs(across) <= 7)
    c.clear(cut)
    c.paint(road, TERRAIN_ROAD)
    edge = land & ~cut & (np.abs(across) <= 7 + rng.uniform(8, 14)) & (c.h0 < 2)
    forest = edge & (smooth_noise(rng, nx, ny, 14, 2) > -0.2)
    cells = np.argwhere(forest)
    picks = rng.choice(len(cells), min(len(cells) // FOREST_SPACING, 2400), replace=False)
    for tx, ty in cells[picks]:
        _pine(c, rng, tx + rng.uniform(-0.4, 0.4), ty + rng.uniform(-0.4, 0.4))
    return cut, forest


def _inland_trees(c: Canvas, rng, off_road: np.ndarray, forest: np.ndarray,
                  relief: np.ndarray, sea_dist: np.ndarray) -> None:
    """Inland woods of pines, then scattered broadleaves, on the `off_road` land (outside
    the road cut) where nothing stands above 2 m yet."""
    woods = off_road & (c.h0 < 2) & (relief > 0.05) & (relief < HILL_LEVEL) & (sea_dist > 25)
    cells = np.argwhere(woods)
    picks = rng.choice(len(cells), min(len(cells) // WOODS_SPACING, 2200), replace=False)
    for tx, ty in cells[picks]:
        _pine(c, rng, tx, ty)
    cells = np.argwhere(off_road & (c.h0 < 2) & ~woods & ~forest & (sea_dist > 10))
    for tx, ty in cells[rng.choice(len(cells), 260, replace=False)]:
        _broadleaf(c, rng, tx, ty)


def _rocks(c: Canvas, rng, shallows: np.ndarray) -> None:
    """Clusters of rocks on the beach and in the `shallows`: some below the band, some
    blocking."""
    cells = np.argwhere(shallows)
    for _ in range(int(rng.integers(30, 45))):
        kx, ky = cells[int(rng.integers(0, len(cells)))]
        for _ in range(int(rng.integers(3, 12))):
            rx, ry = kx + rng.normal(0, 6), ky + rng.normal(0, 6)
            c.solid(c.disk(rx, ry, rng.uniform(1.0, 4.5)), _q(rng.uniform(0.5, 9)))


def _islands(c: Canvas, rng, land_dist: np.ndarray) -> None:
    """Up to 9 small islands offshore, apart from the land and each other: sand rim, a
    rocky cliff core, a few trees."""
    nx, ny = land_dist.shape
    islands: list[tuple[float, float, float]] = []
    for _ in range(80):
        if len(islands) >= 9:
            break
        ox, oy, r = rng.uniform(20, nx - 20), rng.uniform(20, ny - 20), rng.uniform(6, 20)
        if land_dist[int(ox), int(oy)] > r + 20 and all(
                np.hypot(ox - a, oy - b) > r + q + 15 for a, b, q in islands):
            islands.append((ox, oy, r))
    for ox, oy, r in islands:
        dx, dy = c.offsets(ox, oy)
        wobble = 1 + 0.3 * smooth_noise(rng, nx, ny, 8, 2)
        d = np.hypot(dx, dy) / (r * wobble)
        isle = d <= 1
        c.paint(isle, TERRAIN_SAND)
        c.paint(d <= 0.7, TERRAIN_GRASS)
        c.solid_field(isle, _q(np.where(d < 0.45, 8 + 20 * (0.45 - d), 1.2 * (1 - d)), 0.25))
        ring = np.argwhere(isle & (d > 0.5) & (d < 0.8))
        for tx, ty in ring[rng.choice(len(ring), min(len(ring), int(r)), replace=False)]:
            _pine(c, rng, tx, ty)


def _boats(c: Canvas, rng, open_sea: np.ndarray) -> None:
    """16 boats on the `open_sea`: hulls below the band, masts (most of them) that block."""
    sea = np.argwhere(open_sea)
    for bx, by in sea[rng.choice(len(sea), 16, replace=False)]:
        c.solid(c.rect(bx, by, bx + 3, by + 8), 1.2)
        if rng.random() < 0.6:
            c.solid((bx + 1, by + 4), 12.0)
