"""`wayfinder demo`: the foundation end to end on a crop of `neighborhood`.

Builds (or loads) the `cpu` grid cache of a crop, labels optimal paths on it, flies them
all at once under jit/vmap with a reactive greedy baseline (the action that most reduces
the distance to the target) and with the shipped DQN policy when there is one, and reports
success per difficulty bucket. The greedy policy
stalls in dead ends and U-shaped yards: the failures WayFinder's high level is meant to
recover. Writes a depth-image strip and a trajectory map under `--out`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image, ImageDraw

from wayfinder_jax.agent.evaluate import evaluate_records
from wayfinder_jax.agent.policy import DEFAULT_POLICY, load_policy
from wayfinder_jax.env import EnvParams, EnvState, WayFinderEnv, reset_to
from wayfinder_jax.paths import BUCKETS, make_paths
from wayfinder_jax.world.grid import Region, load_grid
from wayfinder_jax.world.maps import load_map
from wayfinder_jax.world.topview import render_top_view

DEMO_REGION = (-120, -40, -21, 59)  # a 100 x 100 m crop with cul-de-sacs and yards


def greedy_action(params: EnvParams, env_state: EnvState) -> jax.Array:
    """The action whose next state is nearest the target (ties: the lowest action index)."""
    nxt = params.next_state[env_state.state]  # (20,)
    dist = jnp.linalg.norm(params.state_xy[nxt] - env_state.target, axis=-1)
    return jnp.argmin(dist)


def fly(params: EnvParams, starts, goals, limits, max_limit: int):
    """Run every episode to its end; returns success (P,), steps (P,), trajectory (T, P)."""
    env = WayFinderEnv()
    _, states = jax.vmap(reset_to, in_axes=(None, 0, 0, 0))(params, starts, goals, limits)

    def step(carry, _):
        states, done, success, steps = carry
        actions = jax.vmap(greedy_action, in_axes=(None, 0))(params, states)
        _, new, _, term, trunc, _ = jax.vmap(env.step_env, in_axes=(None, 0, 0, None))(
            None, states, actions, params)
        keep = lambda a, b: jnp.where(done.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)
        states = jax.tree_util.tree_map(keep, states, new)
        steps = jnp.where(done, steps, steps + 1)
        success = success | (term & ~done)
        done = done | term | trunc
        return (states, done, success, steps), states.state

    n = starts.shape[0]
    init = (states, jnp.zeros(n, bool), jnp.zeros(n, bool), jnp.zeros(n, jnp.int32))
    (_, _, success, steps), trajectory = jax.lax.scan(step, init, None, length=max_limit)
    return success, steps, trajectory


def _depth_strip(grid, states: list[int]) -> Image.Image:
    tiles = []
    for s in states:
        d = np.asarray(grid.depth[s], np.float32)
        shade = (255 * (1 - np.log(d) / np.log(255))).astype(np.uint8)  # near = bright
        tiles.append(np.pad(shade, 2))
    strip = np.concatenate(tiles, axis=1)
    return Image.fromarray(strip).resize((strip.shape[1] * 4, strip.shape[0] * 4),
                                         Image.NEAREST)


def _trajectory_map(world, grid, goals, trajectory, success, scale: int = 6) -> Image.Image:
    r = grid.region
    full = render_top_view(world, scale=1, legend=False)
    x0, y1 = r.x0 - world.origin[0], world.shape[1] - 1 - (r.y1 - world.origin[1])
    crop = full.crop((x0, y1, x0 + r.x1 - r.x0 + 1, y1 + r.y1 - r.y0 + 1))
    img = crop.resize((crop.width * scale, crop.height * scale), Image.NEAREST).convert("RGB")
    draw = ImageDraw.Draw(img)
    to_px = lambda x, y: ((x - r.x0 + 0.5) * scale, (r.y1 - y + 0.5) * scale)
    xy = grid.state_xy()
    shown = np.unique(np.linspace(0, trajectory.shape[1] - 1, 16).astype(int))
    for p in shown:  # spread over difficulty (paths are sorted by optimal count)
        pts = [to_px(*xy[s]) for s in trajectory[:, p]]
        draw.line(pts, fill=(40, 160, 60) if success[p] else (220, 40, 40), width=2)
        sx, sy = pts[0]
        draw.rectangle((sx - 3, sy - 3, sx + 3, sy + 3), fill=(0, 0, 139))
        gx, gy = to_px(*goals[p])
        draw.ellipse((gx - 4, gy - 4, gx + 4, gy + 4), outline=(255, 255, 0), width=2)
    return img


def _buckets(optimal: np.ndarray, success: np.ndarray) -> dict:
    out = {}
    for name, lo, hi in BUCKETS:
        m = (optimal >= lo) & (optimal <= hi)
        out[name] = {"episodes": int(m.sum()),
                     "success_rate": float(success[m].mean()) if m.any() else None}
    return out


def run_demo(out: Path, region=DEMO_REGION, per_level: int = 12, seed: int = 0,
             max_level: int = 12, policy_path: Path | None = DEFAULT_POLICY) -> dict:
    """Run the demo and return its summary (also written to `out/summary.json`).

    Flies the greedy baseline and, when `policy_path` exists (the shipped policy by
    default), the DQN policy on the same paths.
    """
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    world = load_map("neighborhood")
    grid = load_grid(world, "cpu", region=region)
    t_cache = time.perf_counter() - t0
    records = make_paths(world, "all", per_level, levels=range(2, max_level + 1), seed=seed,
                         region=Region(*region))
    paths = records.to_pathset(grid)
    params = WayFinderEnv.make_params(grid, paths)
    # evaluation step limit: ceil(8 x optimal), as released
    limits = jnp.ceil(8.0 * paths.optimal).astype(jnp.int32)
    t1 = time.perf_counter()
    success, steps, trajectory = jax.jit(fly, static_argnums=4)(
        params, paths.start, paths.goal, limits, int(limits.max()))
    success, trajectory = np.asarray(success), np.asarray(trajectory)
    t_fly = time.perf_counter() - t1
    optimal = np.asarray(paths.optimal)
    policies = {"greedy": {"success_rate": float(success.mean()),
                           "buckets": _buckets(optimal, success)}}
    if policy_path is not None and Path(policy_path).exists():
        result = evaluate_records(load_policy(policy_path), params, grid, records,
                                  map_name="neighborhood", split="demo")
        dqn = np.array([o["success"] for o in result["outcomes"]])
        policies["dqn"] = {"success_rate": float(dqn.mean()),
                           "buckets": _buckets(np.asarray(records.optimal), dqn)}
    summary = {"map": "neighborhood", "region": list(region), "states": grid.num_states,
               "episodes": len(records), "policies": policies,
               "cache_s": round(t_cache, 1), "fly_s": round(t_fly, 2)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    sample = [int(s) for s in np.asarray(paths.start)[:: max(1, len(records) // 6)][:6]]
    _depth_strip(grid, sample).save(out / "depth_examples.png")
    _trajectory_map(world, grid, np.asarray(paths.goal), trajectory, success).save(
        out / "trajectories.png")
    return summary


def main(args) -> int:
    out = Path(args.out)
    summary = run_demo(out)
    pols = summary["policies"]
    names = {"greedy": "greedy baseline", "dqn": "DQN (shipped)"}
    print(f"\nWayFinder foundation demo: {summary['episodes']} paths on a "
          f"{summary['region']} crop of neighborhood ({summary['states']} states)")
    print(f"cache {summary['cache_s']} s, all greedy episodes flown together in "
          f"{summary['fly_s']} s")
    print(f"{'bucket':8s} {'episodes':>8s}" + "".join(f" {names[k]:>16s}" for k in pols))
    for bucket, b in pols["greedy"]["buckets"].items():
        rates = [pols[k]["buckets"][bucket]["success_rate"] for k in pols]
        print(f"{bucket:8s} {b['episodes']:8d}" + "".join(
            f" {'-' if r is None else f'{100 * r:.1f}%':>16s}" for r in rates))
    print(f"{'all':8s} {summary['episodes']:8d}" + "".join(
        f" {100 * pols[k]['success_rate']:15.1f}%" for k in pols))
    print(f"figures (greedy trajectories): {out / 'depth_examples.png'}, "
          f"{out / 'trajectories.png'}")
    print("The stall-triggered high level (PlannerClient, or a live model via OllamaClient/"
          "OpenAIClient) plugs into this loop next; see README.")
    return 0


def register(sub) -> None:
    p = sub.add_parser("demo", help="the foundation end to end on a crop of neighborhood")
    p.add_argument("--out", default="runs/demo", help="where figures and summary.json go")
    p.set_defaults(run=main)
