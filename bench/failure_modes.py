"""How the low-level policy fails: stuck loops, and what masking blocked moves would gain.

    PYTHONPATH=. python bench/failure_modes.py [--quick] [--map neighborhood]
                                               [--policy FILE] [--limit N]

Flies the policy greedily on the map's test paths (step limit 8 x optimal) and classifies
every failed episode by the second half of its states: `blocked repeat` (one state
forever: a move into an obstacle leaves the state unchanged), `two headings` (two states of
one cell), `two cells`, or `longer cycle` (more states, some repeated), and names the goals
that hold most failures (a path set has few goals, each with up to 4 starts per level).
value: success when, at evaluation only, actions whose next state equals the current one
are masked out (privileged information, a diagnostic, not a policy); baseline: plain greedy
success, same paths, same run; ratio = value / baseline. `--quick` flies 60 generated paths
on `mini` (levels 2-6) instead. Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from wayfinder_jax.agent.policy import load_policy  # noqa: E402
from wayfinder_jax.base.config import EVAL_MULTIPLIER  # noqa: E402
from wayfinder_jax.envs.env import WayFinderEnv, observe_history, reset_to  # noqa: E402
from wayfinder_jax.experiments.evaluation import fixed_subset  # noqa: E402
from wayfinder_jax.paths.committed import load_paths  # noqa: E402
from wayfinder_jax.paths.generate import make_paths  # noqa: E402
from wayfinder_jax.paths.pathset import step_limit  # noqa: E402
from wayfinder_jax.world.grid import load_grid  # noqa: E402


def fly(policy, env_params, start, goal, limit, mask_blocked: bool) -> np.ndarray:
    """int32 `(T, P)`: the state after every step (frozen once an episode has ended)."""
    steps = int(limit.max())

    @jax.jit
    def run(start, goal, limit):
        env_state = jax.vmap(reset_to, in_axes=(None, 0, 0, 0))(env_params, start, goal, limit)[1]

        def body(env_state, _):
            obs = jax.vmap(functools.partial(observe_history, goal_frame=policy.goal_frame),
                           in_axes=(None, 0, 0))(env_params, env_state.history, env_state.target)
            q = policy.net.apply(policy.params, obs.depth, obs.vector)
            if mask_blocked:
                here = env_state.state
                q = jnp.where(env_params.next_state[here] == here[:, None], -jnp.inf, q)
            new, *_ = jax.vmap(WayFinderEnv.transition, in_axes=(0, 0, None))(
                env_state, jnp.argmax(q, -1), env_params)
            at_goal = jnp.linalg.norm(env_params.state_xy[env_state.state] - env_state.goal,
                                      axis=-1)
            alive = (env_state.time < env_state.max_steps) & (at_goal > env_params.reach_radius)
            new = jax.tree_util.tree_map(lambda a, b: jnp.where(
                alive.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), new, env_state)
            return new, new.state

        return jax.lax.scan(body, env_state, None, length=steps)[1]

    return np.asarray(run(jnp.asarray(start), jnp.asarray(goal), jnp.asarray(limit)))


def classify(states: np.ndarray, limit: np.ndarray, success: np.ndarray) -> collections.Counter:
    """Counts of failure kinds from the second half of each failed episode's states."""
    kinds = collections.Counter()
    for i in np.flatnonzero(~success):
        tail = states[limit[i] // 2:limit[i], i]
        unique = np.unique(tail)
        if len(unique) == 1:
            kinds["blocked repeat"] += 1
        elif len(unique) == 2:
            kinds["two headings" if unique[0] // 4 == unique[1] // 4 else "two cells"] += 1
        elif len(unique) < len(tail):
            kinds["longer cycle"] += 1
        else:
            kinds["no repeat"] += 1
    return kinds


def failures_by_goal(records, success: np.ndarray, top: int = 4) -> str:
    """How concentrated the failures are: the `top` goals with the most failed paths."""
    goals = collections.Counter(zip(records.goal_x[~success].tolist(),
                                    records.goal_y[~success].tolist(), strict=True))
    paths = collections.Counter(zip(records.goal_x.tolist(), records.goal_y.tolist(),
                                    strict=True))
    worst = goals.most_common(top)
    share = 100 * sum(n for _, n in worst) / max(int((~success).sum()), 1)
    return (f"{len(paths)} goals; the {len(worst)} with most failures hold {share:.0f}% of "
            "them: " + ", ".join(f"({x}, {y}) {n}/{paths[(x, y)]}" for (x, y), n in worst))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--map", default=None, help="default neighborhood (mini with --quick)")
    ap.add_argument("--policy")
    ap.add_argument("--limit", type=int)
    args = ap.parse_args()
    policy = load_policy(args.policy)
    map_name = args.map or ("mini" if args.quick else "neighborhood")
    grid = load_grid(map_name, policy.preset, show_progress=False)
    records = (make_paths(map_name, "all", 12, levels=range(2, 7), show_progress=False)
               if args.quick else load_paths(map_name, "test"))
    records = fixed_subset(records, args.limit)
    env_params = WayFinderEnv.make_params(grid, records.to_pathset(grid))
    start = grid.states_of(records.start_x, records.start_y, records.start_heading)
    goal = np.stack([records.goal_x, records.goal_y], 1).astype(np.float32)
    limit = step_limit(records.optimal, EVAL_MULTIPLIER)
    xy = grid.state_xy()
    rates = {}
    for masked in (False, True):
        states = fly(policy, env_params, start, goal, limit, masked)
        steps = np.arange(states.shape[0])[:, None] < limit[None]
        reached = np.linalg.norm(xy[states] - goal[None], axis=-1) <= env_params.reach_radius
        success = (reached & steps).any(0)
        rates[masked] = 100 * success.mean()
        kinds = classify(states, limit, success)
        print(f"{'blocked moves masked' if masked else 'greedy'}: success {rates[masked]:.2f}% "
              f"of {len(success)}; failures {int((~success).sum())}: "
              + ", ".join(f"{k} {v}" for k, v in kinds.most_common()))
        if not masked:
            print("failures by goal: " + failures_by_goal(records, success))
    print(json.dumps({"metric": "success_with_blocked_moves_masked",
                      "value": round(rates[True], 2), "unit": "%",
                      "baseline": round(rates[False], 2),
                      "ratio": round(rates[True] / max(rates[False], 1e-9), 3)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
