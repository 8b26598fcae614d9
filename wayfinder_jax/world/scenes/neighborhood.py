"""`neighborhood` (AirSimNH, the training map): suburban streets, house lots with fenced
yards, cul-de-sacs, parks, schools, street trees, parked cars and power lines.

Its output must stay bit-identical (the shipped policy was trained on it).
"""

from __future__ import annotations

import numpy as np

from wayfinder_jax.world.canvas import Canvas
from wayfinder_jax.world.canvas import quantize as _q
from wayfinder_jax.world.maps import TERRAIN_GRASS, TERRAIN_GROUND, TERRAIN_ROAD, TERRAIN_WATER

FRONT_TURNS = {"S": 0, "E": 1, "N": 2, "W": 3}
"""np.rot90 turns that put a local canvas's front edge (local v = 0) on that side."""


def _partition(rng, start: int, stop: int, n: int, road: int, jitter: float):
    """n block intervals [a, b) in [start, stop) separated by roads `road` cells wide."""
    total = stop - start - road * (n - 1)
    w = total / n + rng.uniform(-jitter, jitter, n)
    edges = np.round(np.cumsum(np.concatenate([[0.0], w * total / w.sum()]))).astype(int)
    return [(start + int(edges[i]) + road * i, start + int(edges[i + 1]) + road * i)
            for i in range(n)]


def _tree(c: Canvas, rng, x, y, scale: float = 1.0) -> None:
    top = _q(rng.uniform(9, 14) * scale)
    c.tree(x, y, top, _q(rng.uniform(6.5, 7.5)), float(rng.uniform(2, 4) * scale))


def _house_lot(rng, u_len: int, v_len: int) -> Canvas:
    """One lot, front (street side) at v = 0: house, driveway, U-shaped fenced yard, trees."""
    c = Canvas(u_len, v_len, TERRAIN_GRASS)
    fs, side = int(rng.integers(5, 9)), int(rng.integers(3, 5))
    hw = int(min(u_len - 2 * side, rng.integers(12, 21)))
    hd = int(min(v_len - fs - 8, rng.integers(13, 22)))
    back = _house(c, rng, fs, side, hw, hd) if hw >= 5 and hd >= 5 else fs
    if rng.random() < 0.9:  # side and back fence: a yard open only towards the house
        fh = _q(rng.uniform(1.5, 2.5), 0.25)
        start = fs + int(rng.integers(0, max(hd, 1)))
        c.solid(c.rect(0, start, 1, v_len), fh)
        c.solid(c.rect(0, v_len - 1, u_len, v_len), fh)
        if rng.random() < 0.35:  # a tall hedge inside the back fence
            c.solid(c.rect(1, v_len - 3, u_len - int(rng.integers(0, 6)), v_len - 1),
                    _q(rng.uniform(2.5, 3.5)))
        if rng.random() < 0.25:  # a gate through the back fence
            gx = int(rng.integers(2, max(3, u_len - 3)))
            c.h0[gx:gx + 2, v_len - 1] = 0
    if rng.random() < 0.35:  # low front hedge
        hedge_end = int(rng.integers(3, max(4, u_len // 2)))
        c.solid(c.rect(1, 0, hedge_end, 1), _q(rng.uniform(0.8, 1.4)))
    for _ in range(int(rng.integers(0, 4))):
        if back + 3 < v_len - 3:
            _tree(c, rng, rng.uniform(2, u_len - 3), rng.uniform(back + 3, v_len - 3))
    if rng.random() < 0.5 and u_len > 12:  # shed in a back corner
        sw, sd = (int(v) for v in rng.integers(3, 7, 2))
        c.solid(c.rect(u_len - 3 - sw, v_len - 4 - sd, u_len - 3, v_len - 4),
                _q(rng.uniform(2.5, 3.5)))
    if rng.random() < 0.15 and v_len - back > 14:  # pool
        c.paint(c.rect(3, back + 3, min(u_len - 3, 11), back + 7), TERRAIN_WATER)
    return c


def _house(c: Canvas, rng, fs: int, side: int, hw: int, hd: int) -> int:
    """The lot's house, `hw` wide and `hd` deep, `fs` back from the front and at least
    `side` from the sides (plain, L- or U-shaped, eaves when tall), an attached garage,
    the driveway with a car, the mailbox. Returns the v where the back yard starts."""
    u_len, v_len = c.nx, c.ny
    hx0 = side + int(rng.integers(0, u_len - 2 * side - hw + 1))
    h = _q(rng.uniform(4, 9))
    c.solid(c.rect(hx0, fs, hx0 + hw, fs + hd), h)
    shape = rng.choice(3, p=[0.55, 0.3, 0.15])
    if shape == 1:  # L-shaped: a wing out into the back yard
        ww, wd = max(3, hw // 2), int(rng.integers(4, 8))
        wx0 = hx0 if rng.random() < 0.5 else hx0 + hw - ww
        c.solid(c.rect(wx0, fs + hd, wx0 + ww, min(fs + hd + wd, v_len - 4)), h)
    elif shape == 2 and hw >= 10:  # U-shaped house around a patio open to the back
        c.h0[c.rect(hx0 + 3, fs + hd // 2, hx0 + hw - 3, fs + hd)] = 0
    if h >= 7.5:  # eaves: roof overhang above the flight band
        ring = c.rect(hx0 - 1, fs - 1, hx0 + hw + 1, fs + hd + 1)
        eaves = c.h0[ring] == 0
        c.lo1[ring] = np.where(eaves, 6.5, c.lo1[ring])
        c.hi1[ring] = np.where(eaves, h, c.hi1[ring])
    left = rng.random() < 0.5
    dx = hx0 + (0 if left else hw - 3)
    if rng.random() < 0.7:  # attached garage on the driveway side, driveway in front of it
        gw = int(rng.integers(6, 9))
        gx0 = max(hx0 - gw, 1) if left else hx0 + hw
        gx1 = hx0 if left else min(hx0 + hw + gw, u_len - 1)
        if gx1 - gx0 >= 4:
            c.solid(c.rect(gx0, fs, gx1, fs + min(hd, 8)), _q(rng.uniform(3, 4.5)))
            dx = gx0 + 1
    c.paint(c.rect(dx, 0, dx + 3, fs), TERRAIN_GROUND)  # driveway
    if rng.random() < 0.5:
        c.solid(c.rect(dx, 1, dx + 2, min(fs, 5)), _q(rng.uniform(1.4, 1.8), 0.1))  # car
    c.solid(c.rect(max(dx - 1, 0), 0, max(dx, 1), 1), 1.2)  # mailbox
    return fs + hd


def _lot_row(c: Canvas, rng, x0, y0, x1, y1, front: str, skip) -> None:
    """Split the box into lots along its front and draw each facing `front`."""
    along = (x0, x1) if front in "SN" else (y0, y1)
    n = max(1, round((along[1] - along[0]) / rng.uniform(19, 25)))
    cuts = np.round(np.linspace(along[0], along[1], n + 1)).astype(int)
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        gx0, gy0, gx1, gy1 = (a, y0, b, y1) if front in "SN" else (x0, a, x1, b)
        u_len, v_len = (gx1 - gx0, gy1 - gy0) if front in "SN" else (gy1 - gy0, gx1 - gx0)
        c.paste(_house_lot(rng, u_len, v_len), gx0, gy0, FRONT_TURNS[front], skip)


def _park(c: Canvas, rng, x0, y0, x1, y1) -> None:
    c.paint(c.rect(x0, y0, x1, y1), TERRAIN_GRASS)
    w, h = x1 - x0, y1 - y0
    c.paint(c.segment(x0, y0, x1 - 1, y1 - 1, 1.5), TERRAIN_GROUND)
    c.paint(c.segment(x0, y1 - 1, x1 - 1, y0, 1.5), TERRAIN_GROUND)
    px, py = x0 + w * rng.uniform(0.25, 0.75), y0 + h * rng.uniform(0.25, 0.75)
    ix, iy = np.indices((c.nx, c.ny))
    rx, ry = rng.uniform(8, 14), rng.uniform(6, 11)
    pond = ((ix - px) / rx) ** 2 + ((iy - py) / ry) ** 2 <= 1
    c.paint(pond, TERRAIN_WATER)
    for _ in range(int(rng.integers(25, 45))):
        tx, ty = rng.uniform(x0 + 3, x1 - 3), rng.uniform(y0 + 3, y1 - 3)
        if not pond[int(tx), int(ty)]:
            _tree(c, rng, tx, ty, scale=rng.uniform(0.9, 1.3))
    for _ in range(int(rng.integers(6, 12))):  # benches
        bx, by = int(rng.integers(x0 + 2, x1 - 3)), int(rng.integers(y0 + 2, y1 - 3))
        if not pond[bx, by]:
            c.solid(c.rect(bx, by, bx + 1, by + 2), 0.5)
    gx, gy = x0 + w * rng.uniform(0.2, 0.8), y0 + h * rng.uniform(0.2, 0.8)
    c.floating(c.disk(gx, gy, 4), 6.5, 7.5)  # gazebo roof on four posts
    for ox, oy in ((-3, -3), (-3, 3), (3, -3), (3, 3)):
        c.solid((int(gx) + ox, int(gy) + oy), 7.5)
    c.solid(c.rect(x0 + 4, y0 + 4, x0 + 12, y0 + 10), 1.2)  # playground frame, below the band


def _school(c: Canvas, rng, x0, y0, x1, y1) -> None:
    """A U-shaped building around a courtyard open on one side (a dead end), trees inside."""
    c.paint(c.rect(x0, y0, x1, y1), TERRAIN_GROUND)
    m, t = int(rng.integers(7, 11)), int(rng.integers(9, 13))
    ox0, oy0, ox1, oy1 = x0 + m, y0 + m, x1 - m, y1 - m
    h = _q(rng.uniform(7, 11))
    c.solid(c.rect(ox0, oy0, ox1, oy1), h)
    open_side = rng.choice(list("SENW"))
    ix0, iy0, ix1, iy1 = ox0 + t, oy0 + t, ox1 - t, oy1 - t
    ix0, iy0, ix1, iy1 = {"S": (ix0, oy0, ix1, iy1), "N": (ix0, iy0, ix1, oy1),
                          "W": (ox0, iy0, ix1, iy1), "E": (ix0, iy0, ox1, iy1)}[open_side]
    c.clear(c.rect(ix0, iy0, ix1, iy1))
    c.paint(c.rect(ix0, iy0, ix1, iy1), TERRAIN_GRASS)
    for _ in range(int(rng.integers(3, 7))):
        _tree(c, rng, rng.uniform(ix0 + 3, ix1 - 3), rng.uniform(iy0 + 3, iy1 - 3))
    for k in range(int(rng.integers(4, 10))):  # parked cars along the outside of the block
        cx = x0 + 2 + 3 * k
        if cx + 2 < x1 - 2:
            c.solid(c.rect(cx, y0 + 1, cx + 2, y0 + 5), _q(rng.uniform(1.4, 1.8), 0.1))


def generate(rng: np.random.Generator, nx: int, ny: int) -> Canvas:
    """The neighborhood map: a road grid with a few segments removed, its blocks filled
    with parks, schools, cul-de-sacs and rows of house lots, then the street furniture."""
    c = Canvas(nx, ny, TERRAIN_GRASS)
    edge, road = 8, 10
    xb = _partition(rng, edge, nx - edge, 5, road, 12)
    yb = _partition(rng, edge, ny - edge, 5, road, 12)
    is_road = np.ones((nx, ny), bool)
    for ax0, ax1 in xb:
        for ay0, ay1 in yb:
            is_road[ax0:ax1, ay0:ay1] = False
    blocks = _merge_blocks(rng, xb, yb, is_road)
    wide = [b[2] - b[0] > 120 for b in blocks]
    pool = ["park"] * 2 + ["school"] * 2 + ["culdesac"] * 6
    pool += ["lots"] * (wide.count(False) - len(pool))
    pool = [pool[k] for k in rng.permutation(len(pool))]
    kinds = ["lots" if w else pool.pop() for w in wide]
    for (bx0, by0, bx1, by1), kind in zip(blocks, kinds, strict=True):
        if kind == "culdesac":  # a stub road in from the south (or north), ending in a circle
            mid = (bx0 + bx1) // 2 + int(rng.integers(-6, 7))
            from_south = rng.random() < 0.5
            length = (by1 - by0) - int(rng.integers(14, 22))
            sy0, sy1 = (by0, by0 + length) if from_south else (by1 - length, by1)
            is_road[mid - 4:mid + 4, sy0:sy1] = True
            r = float(rng.choice([0.0, 9.0, 10.0]))
            if r:
                is_road |= c.disk(mid, sy1 if from_south else sy0, r)
    c.paint(is_road, TERRAIN_ROAD)
    for block, kind in zip(blocks, kinds, strict=True):
        _fill_block(c, rng, block, kind, is_road)
    c.clear(is_road)
    _street_furniture(c, rng, is_road)
    return c


def _merge_blocks(rng, xb: list, yb: list, is_road: np.ndarray) -> list[tuple]:
    """Remove a few north-south road segments from `is_road` (T-junctions and wide blocks);
    the blocks `(x0, y0, x1, y1)` between the roads left, row by row."""
    merged = set()
    for _ in range(4):
        i, j = int(rng.integers(0, len(xb) - 1)), int(rng.integers(0, len(yb)))
        merged.add((i, j))
    for i, j in merged:
        is_road[xb[i][1]:xb[i + 1][0], yb[j][0]:yb[j][1]] = False
    blocks = []
    for j, (ay0, ay1) in enumerate(yb):
        i = 0
        while i < len(xb):
            k = i
            while (k, j) in merged:
                k += 1
            blocks.append((xb[i][0], ay0, xb[k][1], ay1))
            i = k + 1
    return blocks


def _fill_block(c: Canvas, rng, block: tuple, kind: str, is_road: np.ndarray) -> None:
    """Draw one block `(x0, y0, x1, y1)` as its `kind`: a park, a school, house lots both
    sides of a cul-de-sac's stub, or two rows of lots back to back."""
    bx0, by0, bx1, by1 = block
    if kind == "park":
        _park(c, rng, bx0, by0, bx1, by1)
    elif kind == "school":
        _school(c, rng, bx0, by0, bx1, by1)
    elif kind == "culdesac":
        stub = is_road[bx0:bx1, by0:by1].any(axis=1)
        cols = np.flatnonzero(stub)
        sx0, sx1 = bx0 + int(cols.min()), bx0 + int(cols.max()) + 1
        core = [x for x in range(sx0, sx1) if is_road[x, by0:by1].sum() > (by1 - by0) // 3]
        mx0, mx1 = core[0], core[-1] + 1
        _lot_row(c, rng, bx0, by0, mx0, by1, "E", is_road)
        _lot_row(c, rng, mx1, by0, bx1, by1, "W", is_road)
    else:
        mid = (by0 + by1) // 2
        _lot_row(c, rng, bx0, by0, bx1, mid, "S", is_road)
        _lot_row(c, rng, bx0, mid, bx1, by1, "N", is_road)


def _road_edges(is_road: np.ndarray):
    """Road cells with a non-road neighbour, per side: dict side -> bool mask."""
    p = np.pad(is_road, 1, constant_values=True)
    return {"W": is_road & ~p[:-2, 1:-1], "E": is_road & ~p[2:, 1:-1],
            "S": is_road & ~p[1:-1, :-2], "N": is_road & ~p[1:-1, 2:]}


def _street_furniture(c: Canvas, rng, is_road, cars: int = 260, trees: int = 120,
                      lines: int = 3, car_h=(1.4, 1.8)) -> None:
    """Parked cars at the kerb, street trees on the verge, power lines on poles."""
    edges = _road_edges(is_road)
    for side, mask in edges.items():
        cells = np.argwhere(mask)
        for ix, iy in cells[rng.choice(len(cells), size=min(cars // 4, len(cells)), replace=False)]:
            if side in "WE":
                x0 = ix + 1 if side == "W" else ix - 2
                sel = c.rect(x0, iy, x0 + 2, iy + 4)
            else:
                y0 = iy + 1 if side == "S" else iy - 2
                sel = c.rect(ix, y0, ix + 4, y0 + 2)
            if is_road[sel].all() and not c.h0[sel].any() and is_road[sel].size == 8:
                c.solid(sel, _q(rng.uniform(*car_h), 0.1))
        verge = {"W": (-1, 0), "E": (1, 0), "S": (0, -1), "N": (0, 1)}[side]
        picks = rng.choice(len(cells), size=min(trees // 4, len(cells)), replace=False)
        for ix, iy in cells[picks]:
            vx, vy = ix + verge[0], iy + verge[1]
            if 0 <= vx < c.nx and 0 <= vy < c.ny and c.h0[vx, vy] == 0 and not is_road[vx, vy]:
                _tree(c, rng, vx, vy)
    for _ in range(lines):  # a power line along one kerb: poles block, the wire does not
        side = ("W", "S")[int(rng.integers(0, 2))]
        cells = np.argwhere(edges[side])
        ix, iy = cells[int(rng.integers(0, len(cells)))]
        run = edges[side][ix, :] if side == "W" else edges[side][:, iy]
        span = np.flatnonzero(run)
        for k in span[::30]:
            c.solid((ix, k) if side == "W" else (k, iy), 9.0)
        wire = np.zeros_like(is_road)
        if side == "W":
            wire[ix, span] = True
        else:
            wire[span, iy] = True
        c.floating(wire & (c.h0 < 8.0), 8.0, 8.5)

