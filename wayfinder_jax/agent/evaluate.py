"""Batched low-level evaluation: greedy episodes under jit, with a fixed pool of slots.

Episodes queue hardest first; `slots` run at once inside one `lax.while_loop`, and a slot
whose episode ends (goal reached or step limit = ceil(8 x optimal)) takes the next episode
from the queue, so finished episodes stop costing work and the loop ends when the queue is
empty. Greedy actions make every outcome independent of the slot schedule.

Per-episode outcomes are stored as JSONL (`OutcomeStore`), keyed by the policy's sha256,
the map, the split and the path itself, so a later run (a larger `--limit`, another map)
reuses what was already run.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from wayfinder_jax.agent.network import QNetwork
from wayfinder_jax.env import EnvParams, WayFinderEnv, observe, reset_to
from wayfinder_jax.paths import BUCKETS, PathRecords

EVAL_MULTIPLIER = 8.0


@partial(jax.jit, static_argnames=("net", "slots"))
def run_episodes(net: QNetwork, q_params, env_params: EnvParams, start, goal, limit,
                 slots: int = 256):
    """Run every episode `(P,)` greedily to its end.

    start: int32 `(P,)` states; goal: float32 `(P, 2)`; limit: int32 `(P,)` step limits.
    Returns a dict of `(P,)` arrays: success (bool), steps (int32), final_distance (float32).
    """
    n = start.shape[0]
    order = jnp.argsort(-limit, stable=True)  # longest first: the tail is short episodes

    def load(slot_ep):
        ep = order[jnp.clip(slot_ep, 0, n - 1)]
        return jax.vmap(reset_to, in_axes=(None, 0, 0, 0))(env_params, start[ep], goal[ep],
                                                           limit[ep])[1]

    slot_ep = jnp.arange(slots, dtype=jnp.int32)
    out = {"success": jnp.zeros(n, bool), "steps": jnp.zeros(n, jnp.int32),
           "final_distance": jnp.zeros(n, jnp.float32)}
    carry = (load(slot_ep), slot_ep, slot_ep < n, jnp.int32(slots), out)
    step = jax.vmap(WayFinderEnv.step_env, in_axes=(None, 0, 0, None))

    def body(carry):
        st, slot_ep, active, next_ep, out = carry
        obs = jax.vmap(observe, in_axes=(None, 0, 0))(env_params, st.history, st.target)
        action = jnp.argmax(net.apply(q_params, obs.depth, obs.vector), -1)
        _, st, _, terminated, truncated, _ = step(None, st, action, env_params)
        done = (terminated | truncated) & active
        ep = jnp.where(done, order[jnp.clip(slot_ep, 0, n - 1)], n)
        dist = jnp.linalg.norm(env_params.state_xy[st.state] - st.goal, axis=-1)
        out = {"success": out["success"].at[ep].set(terminated, mode="drop"),
               "steps": out["steps"].at[ep].set(st.time, mode="drop"),
               "final_distance": out["final_distance"].at[ep].set(dist, mode="drop")}
        new_ep = next_ep + jnp.cumsum(done) - 1
        slot_ep = jnp.where(done, new_ep, slot_ep)
        active = jnp.where(done, new_ep < n, active)
        fresh = load(slot_ep)
        st = jax.tree_util.tree_map(lambda a, b: jnp.where(
            done.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), fresh, st)
        return st, slot_ep, active, next_ep + done.sum(dtype=jnp.int32), out

    *_, out = jax.lax.while_loop(lambda c: c[2].any(), body, carry)
    return out


def bucket_of(optimal: int) -> str:
    for name, lo, hi in BUCKETS:
        if lo <= optimal <= hi:
            return name
    raise ValueError(f"optimal count {optimal} is in no bucket")


def summarize(outcomes: list[dict]) -> dict:
    """Success rate per bucket (<= 4, 5-13, >= 14) and overall."""
    result = {"episodes": len(outcomes),
              "success_rate": float(np.mean([o["success"] for o in outcomes])) if outcomes
              else float("nan"), "buckets": {}}
    for name, _, _ in BUCKETS:
        sel = [o["success"] for o in outcomes if bucket_of(o["optimal"]) == name]
        result["buckets"][name] = {"episodes": len(sel), "success_rate": float(np.mean(sel))
                                   if sel else None}
    return result


def success_by_level(optimal: np.ndarray, success: np.ndarray) -> dict[int, float]:
    return {int(lv): float(success[optimal == lv].mean()) for lv in np.unique(optimal)}


def path_key(records: PathRecords, i: int) -> str:
    return (f"{records.start_x[i]},{records.start_y[i]},{records.start_heading[i]}->"
            f"{records.goal_x[i]},{records.goal_y[i]}")


@dataclass
class OutcomeStore:
    """Append-only JSONL of episode outcomes; one line per episode with its lookup key."""

    path: Path

    def load(self) -> dict[tuple, dict]:
        found: dict[tuple, dict] = {}
        if not self.path.exists():
            return found
        for line in self.path.read_text().splitlines():
            try:
                rec = json.loads(line)
                found[(rec["policy"], rec["map"], rec["split"], rec["high_level"],
                       rec["multiplier"], rec["path"])] = rec
            except (ValueError, KeyError):
                continue  # a torn last line from an interrupted run
        return found

    def append(self, records: list[dict]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as f:
            f.write("".join(json.dumps(r, sort_keys=True) + "\n" for r in records))
            f.flush()


def policy_digest(policy) -> str:
    """sha256 of the policy's parameter bytes and config (the outcome cache key)."""
    from flax import serialization

    h = hashlib.sha256(serialization.to_bytes(policy.params))
    h.update(json.dumps(policy.config, sort_keys=True).encode())
    return h.hexdigest()[:16]


def evaluate_records(policy, env_params: EnvParams, grid, records: PathRecords, *,
                     map_name: str, split: str, high_level: str = "none",
                     store: OutcomeStore | None = None, slots: int = 256,
                     multiplier: float = EVAL_MULTIPLIER) -> dict:
    """Evaluate `policy` on every path of `records`, reusing stored outcomes.

    Returns `summarize(...)` plus `wall_s`, `reused` and the per-episode `outcomes`.
    """
    t0 = time.perf_counter()
    digest = policy_digest(policy)
    known = store.load() if store is not None else {}
    base = {"policy": digest, "map": map_name, "split": split, "high_level": high_level,
            "multiplier": multiplier}
    keys = [path_key(records, i) for i in range(len(records))]
    todo = [i for i, k in enumerate(keys) if (*base.values(), k) not in known]
    fresh: list[dict] = []
    if todo:
        idx = np.asarray(todo)
        start = grid.states_of(records.start_x[idx], records.start_y[idx],
                               records.start_heading[idx])
        goal = np.stack([records.goal_x[idx], records.goal_y[idx]], 1).astype(np.float32)
        limit = np.ceil(multiplier * records.optimal[idx]).astype(np.int32)
        out = jax.device_get(run_episodes(policy.net, policy.params, env_params,
                                          jnp.asarray(start), jnp.asarray(goal),
                                          jnp.asarray(limit), slots=min(slots, len(idx))))
        for j, i in enumerate(idx):
            fresh.append({**base, "path": keys[i], "optimal": int(records.optimal[i]),
                          "success": bool(out["success"][j]), "steps": int(out["steps"][j]),
                          "final_distance": round(float(out["final_distance"][j]), 3)})
        if store is not None:
            store.append(fresh)
    by_key = {r["path"]: r for r in fresh}
    outcomes = [by_key.get(k) or known[(*base.values(), k)] for k in keys]
    result = summarize(outcomes)
    result.update(wall_s=time.perf_counter() - t0, reused=len(keys) - len(todo),
                  outcomes=outcomes)
    return result
