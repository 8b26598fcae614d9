"""Plain-Python 4-connected BFS: the baseline of the planner's tests and benchmark."""

from __future__ import annotations

import collections

import numpy as np

NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1))


def bfs_reference(trav: np.ndarray, src: tuple[int, int]) -> np.ndarray:
    """BFS distances (in cells) from `src` over bool `(NX, NY)`, -1 where unreachable."""
    nx, ny = trav.shape
    dist = [[-1] * ny for _ in range(nx)]
    t = trav.tolist()
    dist[src[0]][src[1]] = 0
    q = collections.deque([src])
    while q:
        x, y = q.popleft()
        d = dist[x][y] + 1
        for dx, dy in NEIGHBOURS:
            a, b = x + dx, y + dy
            if 0 <= a < nx and 0 <= b < ny and t[a][b] and dist[a][b] < 0:
                dist[a][b] = d
                q.append((a, b))
    return np.asarray(dist, dtype=np.int32)
