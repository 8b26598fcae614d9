"""A classical high-level baseline that answers in the MLLM's text format.

Shortest 4-connected path on the ternary map from the robot to the goal (unknown cells
traversable, occupied cells not; the robot's and the goal's cells always traversable);
the waypoint is the farthest point along it that is known free, within `reach_m` of the
robot but farther than `min_robot_distance_m` from it (the 4 m the loop's validation
rejects), inside the bounds and farther than `attempt_radius_m` from every attempted
waypoint.

The distance transform is a bit-packed wavefront in one jitted `lax.while_loop`: the
traversable mask is packed 32 cells to a uint32 word along y, each iteration dilates the
frontier with whole-array shifts, and only the levels of the (2R+3)^2 window around the
robot are kept (the waypoint cannot lie outside it). The loop stops once the wavefront
from the goal reaches the robot. Ties along equal-length paths go to the neighbour
nearest the goal in Euclidean distance, then to the order +x, -x, +y, -y.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from wayfinder_jax.highlevel.llm import LLMResponse, LLMUnsupported, QueryContext

REACH_M = 32.0
ATTEMPT_RADIUS_M = 4.0
MIN_ROBOT_DISTANCE_M = 4.0
"""Waypoints this close to the robot are rejected by `validate_waypoint`; never propose one."""
_NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1))


@dataclass(frozen=True)
class Plan:
    """waypoint: world `(x, y)`; route: world cells from the robot along the shortest path
    while within reach `(P, 2)`; path_length: 4-connected steps robot -> goal (None when
    unreachable); method: "path", "progress", "nearest" or "goal" (fallbacks in order)."""

    waypoint: tuple[int, int]
    route: np.ndarray
    path_length: int | None
    method: str


def _window_half(reach_m: float) -> int:
    return int(math.ceil(reach_m)) + 1


@partial(jax.jit, static_argnames=("half",))
def _wavefront(packed: jax.Array, goal: jax.Array, robot: jax.Array, *, half: int):
    """Levels of the window `(2*half+1, 2*half+1)` around `robot` (-1 = not reached)
    of a 4-connected wavefront from `goal` over the traversable bits `packed`
    `(NXp, NW)` uint32; stops when the robot is reached or the front dies out."""
    size = 2 * half + 1
    nwin = (size + 31) // 32 + 1
    x0 = robot[0] - half
    y0 = robot[1] - half
    w0 = y0 // 32
    b0 = y0 % 32
    shifts = jnp.arange(32, dtype=jnp.uint32)
    one, s31 = jnp.uint32(1), jnp.uint32(31)
    zrow = jnp.zeros_like(packed[:1])
    zcol = jnp.zeros_like(packed[:, :1])

    def window_bits(front):
        sub = lax.dynamic_slice(front, (x0, w0), (size, nwin))
        bits = ((sub[:, :, None] >> shifts) & one).reshape(size, nwin * 32)
        return lax.dynamic_slice(bits, (0, b0), (size, size)).astype(bool)

    start = jnp.zeros_like(packed).at[goal[0], goal[1] // 32].set(
        one << (goal[1] % 32).astype(jnp.uint32))
    free = packed & ~start
    win = jnp.where(window_bits(start), 0, -1).astype(jnp.int32)

    def cond(c):
        _, _, win, _, alive = c
        return alive & (win[half, half] < 0)

    def body(c):
        front, free, win, k, _ = c
        grown = (front
                 | jnp.concatenate([zrow, front[:-1]]) | jnp.concatenate([front[1:], zrow])
                 | (front << one) | jnp.concatenate([zcol, front[:, :-1] >> s31], axis=1)
                 | (front >> one) | jnp.concatenate([front[:, 1:] << s31, zcol], axis=1))
        new = grown & free
        k = k + 1
        win = jnp.where(window_bits(new), k, win)
        return new, free ^ new, win, k, jnp.any(new != 0)

    _, _, win, k, _ = lax.while_loop(cond, body, (start, free, win, jnp.int32(0),
                                                  jnp.bool_(True)))
    return win, k


def _pack(trav: np.ndarray, pad: int, extra_words: int) -> np.ndarray:
    nx, ny = trav.shape
    nw = (ny + 2 * pad + 31) // 32 + extra_words
    full = np.zeros((nx + 2 * pad, nw * 32), dtype=bool)
    full[pad:pad + nx, pad:pad + ny] = trav
    return np.packbits(full, axis=1, bitorder="little").view("<u4")


class PlannerClient:
    """`query(prompt, image_png, context=...)` answers
    `[STRATEGY]: ... [WAYPOINT]: (x, y)` from `context` alone; prompt and image are
    ignored. Deterministic; ~ms per query on a 481 x 481 map after the first
    (compiling) call per map shape."""

    backend = "planner"

    def __init__(self, *, reach_m: float = REACH_M, attempt_radius_m: float = ATTEMPT_RADIUS_M,
                 min_robot_distance_m: float = MIN_ROBOT_DISTANCE_M,
                 model: str = "classical-planner"):
        self.reach_m = float(reach_m)
        self.attempt_radius_m = float(attempt_radius_m)
        self.min_robot_distance_m = float(min_robot_distance_m)
        self.model = model
        self._half = _window_half(self.reach_m)

    def __repr__(self) -> str:
        return (f"PlannerClient(reach_m={self.reach_m}, attempt_radius_m="
                f"{self.attempt_radius_m}, min_robot_distance_m={self.min_robot_distance_m})")

    def recording_options(self) -> dict:
        return {"backend": self.backend, "reach_m": self.reach_m,
                "attempt_radius_m": self.attempt_radius_m,
                "min_robot_distance_m": self.min_robot_distance_m}

    def query(self, prompt: str, image_png: bytes | None, *,
              context: QueryContext | None = None) -> LLMResponse:
        if context is None:
            raise LLMUnsupported("PlannerClient answers from a QueryContext (map, pose, "
                                 "goal, attempted waypoints); none was given")
        t0 = time.perf_counter()
        plan = self.plan(context)
        text = f"[STRATEGY]: {self._strategy(plan)} [WAYPOINT]: ({plan.waypoint[0]}, " \
               f"{plan.waypoint[1]})"
        return LLMResponse(text=text, model=self.model, latency_s=time.perf_counter() - t0,
                           finish_reason="stop",
                           raw={"method": plan.method, "path_length": plan.path_length,
                                "waypoint": list(plan.waypoint)})

    def _strategy(self, plan: Plan) -> str:
        reach = f"{self.reach_m:g} m"
        if plan.method == "path":
            return (f"Classical planner: the shortest path to the target is {plan.path_length} "
                    f"m with unknown cells treated as free; the waypoint is the farthest "
                    f"known-free point along it within {reach} of the robot that has not "
                    f"been attempted.")
        if plan.method == "progress":
            return (f"Classical planner: no untried known-free point on the shortest path "
                    f"lies within {reach}; the waypoint is the known-free point within reach "
                    f"that is closest to the target along the map.")
        if plan.method == "nearest":
            return (f"Classical planner: the target is not reachable on the map; the "
                    f"waypoint is the known-free point within {reach} nearest the target.")
        return ("Classical planner: no known-free, untried point lies within reach; "
                "heading for the target itself.")

    def plan(self, ctx: QueryContext) -> Plan:
        """The waypoint for `ctx`: along the shortest route while one is in reach, else the
        fallbacks `Plan.method` names."""
        global_map = np.asarray(ctx.global_map)
        if global_map.ndim != 2:
            raise ValueError(f"global_map must be (NX, NY), got {global_map.shape}")
        nx, ny = global_map.shape
        x_min, y_min = (int(v) for v in ctx.origin)
        bx0, by0, bx1, by1 = ctx.map_bounds()
        half = self._half

        def cell(x, y):
            ix = int(np.clip(math.floor(float(x) - x_min + 0.5), 0, nx - 1))
            iy = int(np.clip(math.floor(float(y) - y_min + 0.5), 0, ny - 1))
            return ix, iy

        rx, ry = cell(ctx.pose[0], ctx.pose[1])
        gx, gy = cell(ctx.goal[0], ctx.goal[1])
        win = self._levels(global_map, (rx, ry), (gx, gy))
        # window cell (i, j) is map cell (rx - half + i, ry - half + j)
        size = 2 * half + 1
        ii, jj = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
        cx, cy = rx - half + ii, ry - half + jj
        wx, wy = cx + x_min, cy + y_min
        dist_robot = np.hypot(cx - rx, cy - ry)
        ok = self._candidates(ctx, global_map, cx, cy, dist_robot)

        level_robot = int(win[half, half])
        if level_robot >= 0:
            route = self._descend(win, half, gx - rx + half, gy - ry + half, dist_robot)
            cand = [k for k, (i, j) in enumerate(route) if ok[i, j]]
            route_w = np.array([(rx - half + i + x_min, ry - half + j + y_min)
                                for i, j in route], dtype=np.int64).reshape(-1, 2)
            if cand:
                i, j = route[cand[-1]]
                return Plan((int(wx[i, j]), int(wy[i, j])), route_w, level_robot, "path")
            prog = ok & (win >= 0)
            if prog.any():
                dg = np.hypot(cx - gx, cy - gy)
                order = np.lexsort((cy.ravel(), cx.ravel(), dg.ravel(),
                                    np.where(prog, win, np.iinfo(np.int32).max).ravel()))
                i, j = np.unravel_index(order[0], win.shape)
                return Plan((int(wx[i, j]), int(wy[i, j])), route_w, level_robot, "progress")
        else:
            route_w = np.empty((0, 2), np.int64)
        if ok.any():
            dg = np.hypot(cx - gx, cy - gy)
            order = np.lexsort((cy.ravel(), cx.ravel(), np.where(ok, dg, np.inf).ravel()))
            i, j = np.unravel_index(order[0], win.shape)
            return Plan((int(wx[i, j]), int(wy[i, j])), route_w,
                        level_robot if level_robot >= 0 else None, "nearest")
        goal_w = (int(np.clip(gx + x_min, bx0, bx1)), int(np.clip(gy + y_min, by0, by1)))
        return Plan(goal_w, route_w, level_robot if level_robot >= 0 else None, "goal")

    def _levels(self, global_map: np.ndarray, robot: tuple[int, int],
                goal: tuple[int, int]) -> np.ndarray:
        """int32 `(2 half + 1, 2 half + 1)`: the wavefront levels from the `goal` cell over
        the cells not occupied (the robot's and the goal's always), in the window around the
        `robot` cell (-1 not reached)."""
        half, pad = self._half, self._half + 1
        trav = global_map != 1
        trav[robot] = trav[goal] = True
        packed = _pack(trav, pad, (2 * half + 1 + 31) // 32 + 1)
        win, _ = _wavefront(jnp.asarray(packed), jnp.asarray(goal, jnp.int32) + pad,
                            jnp.asarray(robot, jnp.int32) + pad, half=half)
        return np.asarray(win)

    def _candidates(self, ctx: QueryContext, global_map: np.ndarray, cx: np.ndarray,
                    cy: np.ndarray, dist_robot: np.ndarray) -> np.ndarray:
        """bool, the window's shape: the window cells (map cells `cx`, `cy`, `dist_robot`
        from the robot) a waypoint may be: known free, within reach but not too near the
        robot, inside the bounds and away from every attempted waypoint."""
        nx, ny = global_map.shape
        bx0, by0, bx1, by1 = ctx.map_bounds()
        wx, wy = cx + int(ctx.origin[0]), cy + int(ctx.origin[1])
        inside = (cx >= 0) & (cx < nx) & (cy >= 0) & (cy < ny)
        known_free = np.zeros(cx.shape, bool)
        known_free[inside] = global_map[cx[inside], cy[inside]] == 0
        ok = (known_free & (dist_robot <= self.reach_m) & (dist_robot > self.min_robot_distance_m)
              & (wx >= bx0) & (wx <= bx1)
              & (wy >= by0) & (wy <= by1))
        attempted = np.asarray(ctx.attempted, dtype=float).reshape(-1, 2)
        for ax, ay in attempted:
            ok &= np.hypot(wx - ax, wy - ay) > self.attempt_radius_m
        return ok

    def _descend(self, win: np.ndarray, half: int, gi: int, gj: int,
                 dist_robot: np.ndarray) -> list[tuple[int, int]]:
        """Window cells from the robot down the levels while within reach."""
        size = win.shape[0]
        cur = (half, half)
        route = [cur]
        while win[cur] > 0:
            want = win[cur] - 1
            best, best_key = None, None
            for order, (di, dj) in enumerate(_NEIGHBOURS):
                i, j = cur[0] + di, cur[1] + dj
                if 0 <= i < size and 0 <= j < size and win[i, j] == want:
                    key = ((i - gi) ** 2 + (j - gj) ** 2, order)
                    if best_key is None or key < best_key:
                        best, best_key = (i, j), key
            if best is None or dist_robot[best] > self.reach_m:
                break
            route.append(best)
            cur = best
        return route
