"""`mini`: a hand-laid 41 x 41 test map (asymmetric; the seed changes nothing).

Tests name its exact cells (docs/maps.md tables them).
"""

from __future__ import annotations

import numpy as np

from wayfinder_jax.world.canvas import Canvas
from wayfinder_jax.world.maps import TERRAIN_GRASS, TERRAIN_ROAD


def generate(rng: np.random.Generator, nx: int, ny: int) -> Canvas:
    del rng  # mini is hand-laid so tests can reason about exact cells
    c = Canvas(nx, ny, TERRAIN_GRASS)
    c.paint(c.rect(0, 14, nx, 18), TERRAIN_ROAD)  # an east-west road
    c.paint(c.rect(22, 0, 25, ny), TERRAIN_ROAD)  # a north-south road
    c.solid(c.rect(4, 27, 19, 28), 8.0)  # long east-west wall in the north-west
    # U-shaped dead end in the east, open to the west (traps a policy heading east)
    c.solid(c.rect(27, 21, 37, 22), 5.0)  # south arm
    c.solid(c.rect(27, 31, 37, 32), 5.0)  # north arm
    c.solid(c.rect(36, 21, 37, 32), 5.0)  # back wall
    c.solid(c.rect(7, 6, 12, 11), 12.0)  # tall block in the south-west
    c.solid(c.rect(28, 5, 36, 6), 3.0)  # L-shaped wall in the south-east
    c.solid(c.rect(35, 5, 36, 12), 3.0)
    # overhang: a footbridge deck [7, 8] m over the east-west road, one pillar at its west end
    c.floating(c.rect(13, 13, 16, 19), 7.0, 8.0)
    c.solid(c.rect(12, 13, 13, 14), 8.0)
    c.solid(c.rect(4, 34, 7, 37), 1.5)  # low obstacle (a parked car): visible, not blocking
    c.tree(6, 20, 10.0, 6.5, 2.0)  # one tree: trunk blocks, canopy [6.5, 10] does not
    return c
