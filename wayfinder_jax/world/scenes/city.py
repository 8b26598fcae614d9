"""`city` (AirSim CityEnviron): "a dense metropolitan map also featuring complex
intersections and larger buildings".

An irregular street network: avenues at several angles, a jittered street grid, radial
boulevards meeting in 5- and 6-way junctions around roundabouts, T-junctions where streets
stop, 4-8 m alleys and dead-end service lanes cut into the blocks. Blocks are built out
edge to edge with tall buildings whose footprints follow the irregular block (concave where
streets meet at angles); large blocks hold closed courtyards reached only through a gate
passage. At flight height, things that do not touch the ground: signal arms over junctions,
shop awnings, sign gantries, skywalks and the undersides of an overpass's ramps; buses and
trucks taller than 2 m stand in the streets.
"""

from __future__ import annotations

import numpy as np

from wayfinder_jax.world.canvas import Canvas, distance_from, label_components, smooth_noise
from wayfinder_jax.world.canvas import quantize as _q
from wayfinder_jax.world.maps import TERRAIN_GRASS, TERRAIN_GROUND, TERRAIN_ROAD

ALLEYS = 110
"""Alleys and service lanes cut into the blocks."""
AWNING_LEVEL = 0.4
"""Facade noise above which a shop front has an awning in the flight band."""


def _line(c: Canvas, x, y, angle: float, half_width: float, length: float) -> np.ndarray:
    """Cells within `half_width` of the segment of `length` from (x, y) along `angle`."""
    return c.segment(x, y, x + length * np.cos(angle), y + length * np.sin(angle), half_width)


def _street_network(c: Canvas, rng) -> tuple[np.ndarray, list]:
    """bool `(NX, NY)` roads and the hubs `(x, y, r)` of the roundabouts."""
    nx, ny = c.nx, c.ny
    road = np.zeros((nx, ny), bool)
    span = 2.0 * max(nx, ny)
    # a jittered street grid, turned a little; some streets stop at a cross street (T)
    turn = rng.uniform(-0.12, 0.12)
    for axis in (0, 1):
        pos = 10.0
        while pos < (nx if axis == 0 else ny) - 10:
            w = rng.uniform(3.5, 6.0)
            ang = turn + (np.pi / 2 if axis == 0 else 0.0) + rng.uniform(-0.05, 0.05)
            x, y = (pos, -nx / 2) if axis == 0 else (-ny / 2, pos)
            if rng.random() < 0.3:  # a street that ends at a T-junction
                start = rng.uniform(0, span / 2)
                x, y = x + start * np.cos(ang), y + start * np.sin(ang)
                road |= _line(c, x, y, ang, w, rng.uniform(60, 200))
            else:
                road |= _line(c, x, y, ang, w, span)
            pos += rng.uniform(40, 70)
    # avenues at odd angles across the whole map
    for _ in range(int(rng.integers(2, 4))):
        ang = rng.uniform(0, np.pi)
        x, y = rng.uniform(0.2, 0.8) * nx, rng.uniform(0.2, 0.8) * ny
        road |= _line(c, x - span * np.cos(ang) / 2, y - span * np.sin(ang) / 2, ang,
                      rng.uniform(6.5, 9.0), span)
    # hubs: 5- or 6-way junctions of radial boulevards around a roundabout
    hubs = []
    for _ in range(2):
        hx, hy = rng.uniform(0.25, 0.75) * nx, rng.uniform(0.25, 0.75) * ny
        r = rng.uniform(14, 20)
        spokes = int(rng.choice([5, 6]))
        a0 = rng.uniform(0, 2 * np.pi)
        for k in range(spokes):
            ang = a0 + 2 * np.pi * k / spokes + rng.uniform(-0.15, 0.15)
            road |= _line(c, hx, hy, ang, rng.uniform(4.5, 7.0), rng.uniform(90, 220))
        road |= c.disk(hx, hy, r)
        hubs.append((hx, hy, r))
    return road, hubs


def _alleys(c: Canvas, rng, road: np.ndarray) -> np.ndarray:
    """4-8 m alleys and dead-end service lanes cut from the streets into the blocks."""
    alley = np.zeros_like(road)
    edge = np.any(list(_road_edges(road).values()), axis=0)
    cells = np.argwhere(edge)
    dirs = ((1, 0), (-1, 0), (0, 1), (0, -1))
    for k in rng.choice(len(cells), ALLEYS, replace=False):
        x, y = cells[k]
        for dx, dy in dirs:  # go into the block, away from the road
            if 0 <= x + dx < c.nx and 0 <= y + dy < c.ny and not road[x + dx, y + dy]:
                break
        else:
            continue
        length = rng.uniform(15, 55)
        half = rng.uniform(2.0, 4.0)
        lane = c.segment(x, y, x + dx * length, y + dy * length, half)
        if rng.random() < 0.4:  # a lane with a side branch (an L-shaped service yard)
            bx, by = x + dx * length, y + dy * length
            lane |= c.segment(bx, by, bx + dy * length / 2, by + dx * length / 2, half)
        alley |= lane & ~road
    return alley


def _buildings(c: Canvas, rng, road: np.ndarray, open_space: np.ndarray) -> np.ndarray:
    """Fill the blocks edge to edge (1-3 m pavement) with parcels of different heights.

    Large blocks get a closed courtyard joined to the street by one gate passage (a deck
    above the band over the passage). Returns the built mask."""
    nx, ny = c.nx, c.ny
    kerb = distance_from(road | open_space, 4)
    pavement = rng.uniform(1.0, 3.0)
    built = ~road & ~open_space & (kerb > pavement)
    height = 20 + 110 * np.clip(0.5 + 0.5 * smooth_noise(rng, nx, ny, 120, 2), 0, 1) ** 2
    parcel = (smooth_noise(rng, nx, ny, 18, 1) * 4).round()  # parcels of their own height
    height = height * (1 + 0.15 * parcel)
    blocks = label_components(built)
    depth_in = distance_from(~built, 40)
    n_blocks = int(blocks.max()) + 1
    sizes = np.bincount(blocks[built], minlength=n_blocks)
    court = np.zeros((nx, ny), bool)
    for b in np.flatnonzero(sizes > 2500)[:40]:
        inner = (blocks == b) & (depth_in >= rng.uniform(9, 13))
        if inner.sum() < 120:
            continue
        court |= inner
        # a gate passage from the courtyard's nearest point to the street
        pts = np.argwhere(inner)
        gx, gy = pts[int(rng.integers(0, len(pts)))]
        best = None
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            for k in range(1, 40):
                x, y = gx + dx * k, gy + dy * k
                if not (0 <= x < nx and 0 <= y < ny):
                    break
                if not built[x, y] and not inner[x, y]:
                    if best is None or k < best[0]:
                        best = (k, dx, dy)
                    break
        if best is not None:
            k, dx, dy = best
            gate = c.segment(gx, gy, gx + dx * k, gy + dy * k, 1.5) & built & ~inner
            c.floating(gate, _q(rng.uniform(7, 9)), _q(rng.uniform(12, 20)))
            built &= ~gate
    built &= ~court
    c.solid_field(built, _q(height))
    c.paint(court, TERRAIN_GRASS)
    trees = np.argwhere(court)
    for tx, ty in trees[rng.choice(len(trees), min(len(trees) // 60, 200), replace=False)]:
        c.floating(c.disk(tx, ty, 2.5), 6.5, 11.0)
        c.solid((tx, ty), 11.0)
    return built


def _road_edges(road: np.ndarray) -> dict:
    p = np.pad(road, 1, constant_values=True)
    return {(1, 0): road & ~p[:-2, 1:-1], (-1, 0): road & ~p[2:, 1:-1],
            (0, 1): road & ~p[1:-1, :-2], (0, -1): road & ~p[1:-1, 2:]}


def _flight_height_clutter(c: Canvas, rng, road: np.ndarray, built: np.ndarray,
                           hubs: list) -> None:
    """Awnings, signal arms, gantries, skywalks: things in the air above the streets."""
    nx, ny = c.nx, c.ny
    near_built = distance_from(built, 3)
    # shop awnings: 2-3 m deep along a third of the facades, underside 2.5-3 m (blocking)
    facade = road & (near_built <= 2) & (smooth_noise(rng, nx, ny, 20, 1) > AWNING_LEVEL)
    c.floating(facade, 2.5, 3.5)
    # signal arms: a pole at a junction corner and an arm at 5 m reaching over the road
    edges = _road_edges(road)
    for (dx, dy), mask in edges.items():
        cells = np.argwhere(mask)
        for x, y in cells[rng.choice(len(cells), 30, replace=False)]:
            length = rng.uniform(4, 8)
            arm = c.segment(x, y, x - dx * length, y - dy * length, 0.5) & road
            c.floating(arm, 5.0, 5.6)
            c.solid((x, y), 7.0)
    # sign gantries across the streets: most above the band, some down in it
    for _ in range(40):
        x, y = (int(v) for v in np.argwhere(road)[int(rng.integers(0, road.sum()))])
        horizontal = rng.random() < 0.5
        run = road[:, y] if horizontal else road[x, :]
        k = x if horizontal else y
        lo_k, hi_k = k, k
        while lo_k > 0 and run[lo_k - 1]:
            lo_k -= 1
        while hi_k < len(run) - 1 and run[hi_k + 1]:
            hi_k += 1
        if hi_k - lo_k > 30:
            continue
        sel = (slice(lo_k, hi_k + 1), slice(y, y + 2)) if horizontal else (
            slice(x, x + 2), slice(lo_k, hi_k + 1))
        low = rng.random() < 0.35
        c.floating(sel, 5.2 if low else 6.5, 7.5 if low else 8.5)
    # skywalks between facing buildings across streets and alleys
    for _ in range(60):
        x, y = (int(v) for v in np.argwhere(road)[int(rng.integers(0, road.sum()))])
        dx, dy = ((1, 0), (0, 1))[int(rng.integers(0, 2))]
        a, b = 0, 0
        while b < 35 and 0 <= x + dx * b < nx and 0 <= y + dy * b < ny and \
                not built[x + dx * b, y + dy * b]:
            b += 1
        while a > -35 and 0 <= x + dx * a < nx and 0 <= y + dy * a < ny and \
                not built[x + dx * a, y + dy * a]:
            a -= 1
        if b - a >= 35 or b - a < 5:
            continue
        walk = c.segment(x + dx * a, y + dy * a, x + dx * b, y + dy * b, 1.5) & ~built
        lo = _q(rng.choice([rng.uniform(4.5, 5.5), rng.uniform(7, 12)]))
        c.floating(walk, lo, lo + 3.5)
    for hx, hy, r in hubs:  # a monument on each roundabout island
        c.paint(c.disk(hx, hy, r - 7), TERRAIN_GRASS)
        c.solid(c.disk(hx, hy, r - 8), 2.0)
        c.solid(c.disk(hx, hy, 2.5), 30.0)


def _overpass(c: Canvas, rng, road: np.ndarray) -> None:
    """An elevated road over one street: deck at 7-8.5 m on pillars, and ramps whose
    undersides descend through the flight band to the ground at both ends."""
    nx, ny = c.nx, c.ny
    horizontal = rng.random() < 0.5
    line = road.sum(axis=0 if horizontal else 1)  # road cells per row / column
    k = int(np.argmax(line))
    length = int(rng.uniform(150, 260))
    start = int(rng.uniform(20, (nx if horizontal else ny) - length - 20))
    t = np.arange(length)
    ramp = 45
    lo = np.minimum(7.0, 7.0 * np.minimum(t, length - 1 - t) / ramp)
    for j in range(-3, 4):
        xs, ys = (start + t, np.full(length, k + j)) if horizontal else (
            np.full(length, k + j), start + t)
        ok = (xs >= 0) & (xs < nx) & (ys >= 0) & (ys < ny)
        xs, ys, lo_ok = xs[ok], ys[ok], lo[ok]
        deck = np.zeros((nx, ny), bool)
        deck[xs, ys] = True
        field_lo = np.zeros((nx, ny), np.float32)
        field_lo[xs, ys] = _q(lo_ok)
        ground = deck & (field_lo <= 0.5)
        c.solid_field(ground, np.float32(8.5))
        c.floating_field(deck & ~ground, field_lo, field_lo + 1.5)
    for p in range(ramp, length - ramp, 22):
        x, y = (start + p, k) if horizontal else (k, start + p)
        c.solid(c.rect(x - 1, y - 1, x + 1, y + 1), 8.5)


def _vehicles(c: Canvas, rng, road: np.ndarray) -> None:
    """Cars (below the band) and buses / trucks (3-4.5 m, blocking) at the kerbs."""
    for (dx, dy), mask in _road_edges(road).items():
        cells = np.argwhere(mask)
        for x, y in cells[rng.choice(len(cells), 90, replace=False)]:
            big = rng.random() < 0.35
            n = 10 if big else 4
            ux, uy = dy, dx  # along the kerb
            x0, y0 = x - dx * 1, y - dy * 1
            sel = c.segment(x0, y0, x0 + ux * n, y0 + uy * n, 1.0) & road
            c.solid(sel, _q(rng.uniform(3.0, 4.5)) if big else _q(rng.uniform(1.4, 1.8), 0.1))


def generate(rng: np.random.Generator, nx: int, ny: int) -> Canvas:
    c = Canvas(nx, ny, TERRAIN_GROUND)
    road, hubs = _street_network(c, rng)
    road |= _alleys(c, rng, road)
    plaza = np.zeros_like(road)
    for _ in range(4):  # small plazas / pocket parks
        px, py = rng.uniform(30, nx - 30), rng.uniform(30, ny - 30)
        plaza |= c.box(px, py, rng.uniform(10, 20), rng.uniform(8, 16), rng.uniform(0, np.pi))
    c.paint(road, TERRAIN_ROAD)
    c.paint(plaza & ~road, TERRAIN_GRASS)
    built = _buildings(c, rng, road, plaza)
    _flight_height_clutter(c, rng, road | plaza, built, hubs)
    _overpass(c, rng, road)
    _vehicles(c, rng, road)
    return c
