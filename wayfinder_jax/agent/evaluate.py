"""Batched low-level evaluation: episodes under jit, with a fixed pool of slots.

Episodes queue hardest first; `slots` run at once inside one `lax.while_loop`, and a slot
whose episode ends (goal reached or step limit = ceil(8 x optimal)) takes the next episode
from the queue (`episode_pool.Pool`, the closed loop's scheduler too), so finished episodes
stop costing work and the loop ends when the queue is empty. Deterministic actions make
every outcome independent of the slot schedule. The low level is any policy
`agent.lowlevel.low_level_actions` knows (the DQN `Policy`, the `GreedyPolicy` baseline).

Per-episode outcomes are stored as JSONL (`OutcomeStore`), keyed by the policy's digest,
the map's name and content sha256, the grid region, the build of the grid cache, the split,
the step-limit multiplier, the path and its step limit, so a later run (a larger `--limit`,
another map) reuses what was already run, and a regenerated map or rebuilt cache is flown
again.
"""

from __future__ import annotations

import hashlib
import json
import time
import warnings
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from wayfinder_jax.agent.greedy import GREEDY_DIGEST, GreedyPolicy
from wayfinder_jax.agent.lowlevel import LowLevel, low_level_actions
from wayfinder_jax.config import EVAL_MULTIPLIER, EVAL_SLOTS
from wayfinder_jax.env import EnvParams, WayFinderEnv, reset_to, tree_where
from wayfinder_jax.episode_pool import Pool, pad_episodes, padded_count, queue_order
from wayfinder_jax.intervals import ci95
from wayfinder_jax.paths.pathset import step_limit
from wayfinder_jax.paths.records import BUCKETS, PathRecords


@partial(jax.jit, static_argnames=("slots",))
def run_episodes(policy: LowLevel, env_params: EnvParams, start, goal, limit,
                 slots: int = EVAL_SLOTS):
    """Run every episode `(P,)` with the low level `policy` to its end, `slots` at a time
    (`episode_pool.Pool`).

    start: int32 `(P,)` states; goal: float32 `(P, 2)`; limit: int32 `(P,)` step limits.
    Returns a dict of `(P,)` arrays: success (bool), steps (int32), final_distance (float32).
    """
    n = start.shape[0]

    def load(episode):
        ep = jnp.clip(episode, 0, n - 1)
        return jax.vmap(reset_to, in_axes=(None, 0, 0, 0))(env_params, start[ep], goal[ep],
                                                           limit[ep])[1]

    order = queue_order(limit)
    pool = Pool.start(order, slots)
    out = {"success": jnp.zeros(n, bool), "steps": jnp.zeros(n, jnp.int32),
           "final_distance": jnp.zeros(n, jnp.float32)}
    step = jax.vmap(WayFinderEnv.transition, in_axes=(0, 0, None))

    def body(carry):
        st, pool, out = carry
        action = low_level_actions(policy, env_params, st)
        st, _, terminated, truncated, _ = step(st, action, env_params)
        done = (terminated | truncated) & pool.active
        dist = jnp.linalg.norm(env_params.state_xy[st.state] - st.goal, axis=-1)
        out = pool.scatter(out, done, {"success": terminated, "steps": st.time,
                                       "final_distance": dist})
        pool, loaded = pool.refill(order, done)
        return tree_where(loaded, load(pool.episode), st), pool, out

    *_, out = jax.lax.while_loop(lambda c: c[1].active.any(), body,
                                 (load(pool.episode), pool, out))
    return out


def summarize(success, optimal) -> dict:
    """Success rate per bucket (<= 4, 5-13, >= 14) and overall of episodes with outcomes
    `success` `(P,)` and optimal counts `optimal` `(P,)`, each rate with its 95% Wilson
    interval (`success_rate_ci95`, [lo, hi]; None without episodes)."""
    success = np.asarray(success, bool).reshape(-1)
    optimal = np.asarray(optimal, np.int64).reshape(-1)
    n, wins = len(success), int(success.sum())
    result = {"episodes": n, "success_rate": wins / n if n else float("nan"),
              "success_rate_ci95": ci95(wins, n), "buckets": {}}
    placed = np.zeros(n, bool)
    for name, lo, hi in BUCKETS:
        inside = (optimal >= lo) & (optimal <= hi)
        placed |= inside
        k, won = int(inside.sum()), int(success[inside].sum())
        result["buckets"][name] = {"episodes": k, "success_rate": won / k if k else None,
                                   "success_rate_ci95": ci95(won, k)}
    if not placed.all():
        raise ValueError(f"optimal count {int(optimal[~placed][0])} is in no bucket")
    return result


def path_key(records: PathRecords, i: int) -> str:
    return (f"{records.start_x[i]},{records.start_y[i]},{records.start_heading[i]}->"
            f"{records.goal_x[i]},{records.goal_y[i]}")


STORE_KEY = ("policy", "map", "map_sha256", "region", "preset", "cache", "split",
             "high_level", "multiplier", "limit", "path")
"""The fields of an outcome record that identify it (`OutcomeStore` keys): everything the
outcome depends on (the low level's digest, the map's content and region, the sensor
preset, the build of the grid cache it was flown on (`Grid.build_stamp`), the start, goal
and step limit); lines written before a field existed never match."""


def store_key(record: dict) -> tuple:
    """The lookup key of an outcome record (the region list becomes a tuple)."""
    return tuple(tuple(record[k]) if k == "region" else record[k] for k in STORE_KEY)


@dataclass
class OutcomeStore:
    """Append-only JSONL of episode outcomes; one line per episode with its lookup key
    (`STORE_KEY`). Lines written before a key field existed are never matched."""

    path: Path

    def load(self) -> dict[tuple, dict]:
        """Key -> outcome of every whole line. A torn line, a line of an older format (a key
        field missing) or one whose outcome is not `success` (bool), `steps` (int) and
        `final_distance` (number) is skipped, and flown again; a warning counts the
        malformed ones."""
        found: dict[tuple, dict] = {}
        if not self.path.exists():
            return found
        bad = 0
        for line in self.path.read_text(errors="replace").splitlines():
            try:
                rec = json.loads(line)
                key = store_key(rec)
            except (ValueError, KeyError, TypeError):
                continue  # a torn last line from an interrupted run, or an older format
            if valid_outcome(rec):
                found[key] = rec
            else:
                bad += 1
        if bad:
            warnings.warn(f"{self.path}: {bad} outcome lines are malformed (success not a "
                          f"bool, steps not an integer...); those episodes are flown again",
                          stacklevel=2)
        return found

    def append(self, records: list[dict]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as f:
            f.write("".join(json.dumps(r, sort_keys=True) + "\n" for r in records))
            f.flush()


def valid_outcome(rec: dict) -> bool:
    """Whether an outcome record's own values are usable (not only its key)."""
    return (isinstance(rec.get("success"), bool)
            and isinstance(rec.get("steps"), int) and not isinstance(rec.get("steps"), bool)
            and rec["steps"] >= 0
            and isinstance(rec.get("final_distance"), int | float))


def policy_digest(policy: LowLevel) -> str:
    """The outcome-store key of a low level: `GREEDY_DIGEST` for the greedy rule, else the
    sha256 of the DQN's parameter bytes and config."""
    if isinstance(policy, GreedyPolicy):
        return GREEDY_DIGEST
    from flax import serialization

    h = hashlib.sha256(serialization.to_bytes(policy.params))
    h.update(json.dumps(policy.config, sort_keys=True).encode())
    return h.hexdigest()[:16]


def _warn_other_map_versions(known: dict[tuple, dict], todo: list[dict],
                             store: OutcomeStore) -> None:
    """One warning when outcomes of the `todo` records are stored under another map sha256
    (the map was regenerated or edited; every other key field equal): not reused."""
    sha = STORE_KEY.index("map_sha256")
    drop = lambda key: key[:sha] + key[sha + 1:]
    other: dict[tuple, set[str]] = {}
    for key in known:
        other.setdefault(drop(key), set()).add(key[sha])
    stale = sorted({h for w in todo for h in other.get(drop(store_key(w)), ())})
    if stale:
        warnings.warn(
            f"outcome store {store.path}: outcomes of map {todo[0]['map']!r} stored under map "
            f"sha256 {', '.join(h[:12] for h in stale)} do not match the current map sha256 "
            f"{todo[0]['map_sha256'][:12]}; flying those paths again", stacklevel=3)


def evaluate_records(policy: LowLevel, env_params: EnvParams, grid, records: PathRecords, *,
                     map_name: str, split: str, high_level: str = "none",
                     store: OutcomeStore | None = None, slots: int = EVAL_SLOTS,
                     multiplier: float = EVAL_MULTIPLIER) -> dict:
    """Evaluate the low level `policy` on every path of `records`, reusing stored outcomes.

    `grid` is the `Grid` whose arrays `env_params` holds (its `map_sha256`, `region` and
    `build_stamp` key the store). Returns `summarize(...)` plus `wall_s`, `reused` and the
    per-episode `outcomes` (in `records` order).
    """
    t0 = time.perf_counter()
    known = store.load() if store is not None else {}
    base = {"policy": policy_digest(policy), "map": map_name, "map_sha256": grid.map_sha256,
            "region": [int(v) for v in grid.region.bounds],
            "preset": grid.preset.name, "cache": grid.build_stamp, "split": split,
            "high_level": high_level, "multiplier": multiplier}
    keys = [path_key(records, i) for i in range(len(records))]
    limits = step_limit(records.optimal, multiplier)
    wanted = [{**base, "limit": int(limit), "path": k} for k, limit in zip(keys, limits,
                                                                           strict=True)]
    todo = [i for i, w in enumerate(wanted) if store_key(w) not in known]
    if todo and store is not None:
        _warn_other_map_versions(known, [wanted[i] for i in todo], store)
    fresh: dict[int, dict] = {}
    if todo:
        idx = np.asarray(todo)
        start = grid.states_of(records.start_x[idx], records.start_y[idx],
                               records.start_heading[idx])
        goal = np.stack([records.goal_x[idx], records.goal_y[idx]], 1).astype(np.float32)
        size = padded_count(len(idx))  # one compiled program for nearby counts
        start, goal, limit = pad_episodes(start, goal, limits[idx].astype(np.int32), size)
        out = jax.device_get(run_episodes(policy, env_params, jnp.asarray(start),
                                          jnp.asarray(goal), jnp.asarray(limit),
                                          slots=min(slots, size)))
        for j, i in enumerate(idx):
            fresh[int(i)] = {**wanted[i], "optimal": int(records.optimal[i]),
                             "success": bool(out["success"][j]),
                             "steps": int(out["steps"][j]),
                             "final_distance": round(float(out["final_distance"][j]), 3)}
        if store is not None:
            store.append(list(fresh.values()))
    outcomes = [fresh.get(i) or known[store_key(w)] for i, w in enumerate(wanted)]
    result = summarize([o["success"] for o in outcomes], [o["optimal"] for o in outcomes])
    result.update(wall_s=time.perf_counter() - t0, reused=len(keys) - len(todo),
                  outcomes=outcomes)
    return result
