"""The low level's evaluation: the closed loop with the trigger off, and its outcome store.

    flight = evaluate_records(policy, env_params, grid, records, map_name="mini", split="test",
                              store=LowLevelStore(store_file))
    flight.episodes                    # one EpisodeRecord per path (queries empty)
    flight.summary().success           # a metrics.Rate: value, goal-clustered ci95

Every evaluation flies one device loop (`closedloop.rollout`); the low level alone is that
loop with the trigger off (`rollout.fly_low_level`, a static switch: the compiled program
holds no ray tracing or trigger work). Episodes queue hardest first through a fixed pool of
slots (`episode_pool.Pool`), so finished episodes stop costing work; deterministic actions
make every outcome independent of the slot schedule. The low level is any policy
`agent.lowlevel.low_level_actions` knows (the DQN `Policy`, the `GreedyPolicy` baseline).
`RecordMaker` turns the loop's outcomes into `EpisodeRecord`s, for WayFinder's episodes
(`closedloop.driver`) as for the low level's.

The store (`LowLevelStore`) is a JSONL of low-level `EpisodeRecord`s keyed by the record's
key (map, map sha256, region, path) plus the policy's digest, the sensor preset, the build of
the grid cache (`Grid.build_stamp`), the step limit, the split and the multiplier, so a later
run (a larger `--limit`, another map) reuses what was already flown, and a regenerated map or
rebuilt cache is flown again.
"""

from __future__ import annotations

import hashlib
import json
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from wayfinder_jax.agent.greedy import GREEDY_DIGEST, GreedyPolicy
from wayfinder_jax.agent.lowlevel import LowLevel, low_level_name
from wayfinder_jax.base.config import EVAL_MULTIPLIER, EVAL_SLOTS
from wayfinder_jax.base.distributed import (
    broadcast_json,
    gather_json,
    is_writer,
    process_block,
)
from wayfinder_jax.closedloop.metrics import MapSummary, summarize_low_level
from wayfinder_jax.closedloop.records import EpisodeRecord
from wayfinder_jax.closedloop.rollout import (
    EVENT_TRIGGER,
    EVENT_WAYPOINT_REACHED,
    Episodes,
    Outcomes,
    fly_low_level,
)
from wayfinder_jax.envs.env import EnvParams
from wayfinder_jax.envs.episode_pool import pad_episodes, padded_count
from wayfinder_jax.paths.pathset import step_limit
from wayfinder_jax.paths.records import PathRecords
from wayfinder_jax.world.grid import poses_of_states

STORE_FORMAT = 2
"""Format 2: one line per low-level episode, `{"format", "policy", "preset", "cache",
"limit", "record"}` (`record` an `EpisodeRecord.to_json()`). Format 1 files (one 14-key
outcome object a line, no trajectory) are refused with a message."""
STORE_FIELDS = ("policy", "preset", "cache", "limit")
"""The key fields a store line adds to its record's (`store_key`)."""
LOW_LEVEL_FIELDS = {"backend": "none", "model": None, "observed": "none", "ablation": "none",
                    "image_size": 0, "high_level": "none", "low_level_success": None,
                    "low_level_steps": None}
"""What a low-level record holds where a WayFinder record names its high level."""
STORE_FILE = "eval/low_level_episodes.jsonl"
"""The default outcome store, under the user cache directory (`--store` names another)."""


@dataclass(frozen=True)
class LowLevelFlight:
    """The low level alone on one path set (`evaluate_records`): `episodes`, one low-level
    `EpisodeRecord` per path in the set's order (queries empty); `reused`: how many of them
    the outcome store already held; `wall_s`: its time."""

    episodes: list[EpisodeRecord]
    reused: int
    wall_s: float

    def summary(self) -> MapSummary:
        """Its `metrics.MapSummary`: success overall and per bucket, goal-clustered intervals."""
        return summarize_low_level([r.path for r in self.episodes],
                                   [r.success for r in self.episodes],
                                   [r.optimal for r in self.episodes])


def path_key(records: PathRecords, i: int) -> str:
    return (f"{records.start_x[i]},{records.start_y[i]},{records.start_heading[i]}->"
            f"{records.goal_x[i]},{records.goal_y[i]}")


@dataclass(frozen=True)
class RecordMaker:
    """The `EpisodeRecord`s of one flight over `records` from the loop's `Outcomes`: `base`
    the fields every record shares, `indices` int `(P,)` each path's index in the whole
    path set, `state_xy` float32 `(N, 2)` the grid's state positions."""

    base: dict
    records: PathRecords
    indices: np.ndarray
    state_xy: np.ndarray

    def make(self, out: Outcomes, new: np.ndarray, queries=None,
             low_level: list[EpisodeRecord] | None = None) -> list[EpisodeRecord]:
        """The records of the episodes `new` (positions in `records`): `queries[i]` the
        queries of episode i (none without), `low_level[i]` the low level alone on it."""
        # whole arrays to the host, then indexed there: a device gather with `new`'s
        # ever-changing length would compile a program per length
        traj, events = np.asarray(out.trajectory)[new], np.asarray(out.events)[new]
        success, steps = np.asarray(out.success)[new], np.asarray(out.steps)[new]
        final = np.asarray(out.final_distance)[new]
        return [self._record(int(i), bool(success[j]), int(steps[j]), float(final[j]),
                             traj[j], events[j], [] if queries is None else queries[i],
                             None if low_level is None else low_level[i])
                for j, i in enumerate(new)]

    def _record(self, i: int, success: bool, k: int, final: float, states, events, queries,
                low: EpisodeRecord | None) -> EpisodeRecord:
        r = self.records
        ev = [[int(t), "trigger" if e == EVENT_TRIGGER else "waypoint_reached"]
              for t, e in enumerate(events[:k + 1]) if e in (EVENT_TRIGGER,
                                                             EVENT_WAYPOINT_REACHED)]
        fields = {"index": int(self.indices[i]), "path": path_key(r, i),
                  "start": [int(r.start_x[i]), int(r.start_y[i]), int(r.start_heading[i])],
                  "goal": [int(r.goal_x[i]), int(r.goal_y[i])],
                  "optimal": int(r.optimal[i]), "success": success, "steps": k,
                  "final_distance": round(final, 3),
                  "trajectory": poses_of_states(self.state_xy, states[:k + 1]).astype(int)
                  .tolist(), "events": ev, "queries": queries,
                  "waypoints": [q.waypoint for q in queries if q.decision == "accepted"],
                  "low_level_success": None, "low_level_steps": None, **self.base}
        if low is not None:
            fields.update(low_level_success=low.success, low_level_steps=low.steps)
        return EpisodeRecord(**fields)


def store_key(fields: dict, record: dict) -> tuple:
    """The lookup key of a stored low-level episode: `STORE_FIELDS` of its line, then its
    record's key (map, map sha256, region, path), split, high level and multiplier
    (`record`: an `EpisodeRecord`'s fields, `vars(record)`, or those of one to fly)."""
    return (*(fields[k] for k in STORE_FIELDS), record["map"], record["map_sha256"],
            tuple(record["region"]), record["path"], record["split"], record["high_level"],
            record["multiplier"])


_SHA = len(STORE_FIELDS) + 1
"""The map sha256's position in a `store_key`."""


@dataclass
class LowLevelStore:
    """Append-only JSONL of low-level episodes (`STORE_FORMAT`), each with its lookup key
    (`store_key`): everything its outcome depends on."""

    file: Path

    def load(self) -> dict[tuple, EpisodeRecord]:
        """Key -> record of every whole line. A torn line is skipped; a line whose record
        `EpisodeRecord.from_json` refuses (or with negative steps) is skipped and flown again,
        with one warning counting them; a format 1 file is refused (ValueError naming it)."""
        found: dict[tuple, EpisodeRecord] = {}
        if not self.file.exists():
            return found
        bad = 0
        for line in self.file.read_text(errors="replace").splitlines():
            try:
                entry = json.loads(line)
            except ValueError:
                continue  # a torn last line from an interrupted run
            self._check_format(entry)
            try:
                record = EpisodeRecord.from_json(entry["record"])
                if record.steps < 0:
                    raise ValueError("negative steps")
                found[store_key(entry, vars(record))] = record
            except (ValueError, KeyError, TypeError):
                bad += 1
        if bad:
            warnings.warn(f"{self.file}: {bad} low-level lines are malformed (success not a "
                          f"bool, steps not an integer...); those episodes are flown again",
                          stacklevel=2)
        return found

    def _check_format(self, entry) -> None:
        if isinstance(entry, dict) and entry.get("format") == STORE_FORMAT:
            return
        raise ValueError(f"{self.file} is not a low-level store of format {STORE_FORMAT} "
                         f"(an outcome store of an older wayfinder: one outcome a line, no "
                         f"trajectory); delete it or pass another --store, and the low level "
                         f"is flown again")

    def append(self, entries: list[tuple[dict, EpisodeRecord]]) -> None:
        """Append `(STORE_FIELDS values, record)` pairs, one line each."""
        self.file.parent.mkdir(parents=True, exist_ok=True)
        with open(self.file, "a") as f:
            f.write("".join(json.dumps({"format": STORE_FORMAT, **fields,
                                        "record": record.to_json()}, sort_keys=True) + "\n"
                            for fields, record in entries))
            f.flush()


def policy_digest(policy: LowLevel) -> str:
    """The outcome-store key of a low level: `GREEDY_DIGEST` for the greedy rule, else the
    sha256 of the DQN's parameter bytes and config."""
    if isinstance(policy, GreedyPolicy):
        return GREEDY_DIGEST
    from flax import serialization

    h = hashlib.sha256(serialization.to_bytes(policy.params))
    h.update(json.dumps(policy.config, sort_keys=True).encode())
    return h.hexdigest()[:16]


def _warn_other_map_versions(known: dict[tuple, EpisodeRecord], wanted: list[tuple],
                             store: LowLevelStore, map_name: str) -> None:
    """One warning when outcomes of the `wanted` keys are stored under another map sha256
    (the map was regenerated or edited; every other key field equal): not reused."""
    drop = lambda key: key[:_SHA] + key[_SHA + 1:]
    other: dict[tuple, set[str]] = {}
    for key in known:
        other.setdefault(drop(key), set()).add(key[_SHA])
    stale = sorted({h for w in wanted for h in other.get(drop(w), ())})
    if stale:
        warnings.warn(
            f"outcome store {store.file}: outcomes of map {map_name!r} stored under map "
            f"sha256 {', '.join(h[:12] for h in stale)} do not match the current map sha256 "
            f"{wanted[0][_SHA][:12]}; flying those paths again", stacklevel=3)


def low_level_maker(policy: LowLevel, grid, records: PathRecords, *, map_name: str,
                    split: str, multiplier: float) -> RecordMaker:
    """The `RecordMaker` of the low level `policy` alone on every path of `records`."""
    base = {**LOW_LEVEL_FIELDS, "map": map_name, "map_sha256": grid.map_sha256,
            "region": [int(v) for v in grid.region.bounds], "split": split,
            "low_level": low_level_name(policy), "multiplier": multiplier}
    return RecordMaker(base, records, np.arange(len(records)), np.asarray(grid.state_xy()))


def fly_records(policy: LowLevel, env_params: EnvParams, grid, maker: RecordMaker,
                todo: np.ndarray, slots: int) -> list[EpisodeRecord]:
    """The low level alone on the paths `todo` `(K,)` of `maker.records` (`fly_low_level`
    on `grid`, whose arrays `env_params` holds; padded to `padded_count`: one compiled
    program for nearby counts): their records, in `todo` order."""
    records = maker.records.take(todo)
    start = grid.states_of(records.start_x, records.start_y, records.start_heading)
    goal = np.stack([records.goal_x, records.goal_y], 1).astype(np.float32)
    limit = step_limit(records.optimal, maker.base["multiplier"]).astype(np.int32)
    size = padded_count(len(todo))
    episodes = Episodes.make(*pad_episodes(start, goal, limit, size))
    out = jax.device_get(fly_low_level(policy, env_params, episodes, min(slots, size)))
    return RecordMaker(maker.base, records, maker.indices[todo], maker.state_xy).make(
        out, np.arange(len(todo)))


def spread_over_processes(todo: list[int],
                          fly: Callable[[list[int]], list[EpisodeRecord]]) -> list[EpisodeRecord]:
    """`fly(todo)`'s records, the paths `todo` shared by the `jax.distributed` processes:
    each flies its `process_block` of process 0's `todo`, and every process gets every
    record, in `todo` order (an episode's outcome does not depend on the others flown
    beside it). One process: `fly(todo)`. Every process must call it at the same point."""
    if jax.process_count() == 1:
        return fly(todo)
    todo = broadcast_json([int(i) for i in todo])
    mine = todo[process_block(len(todo))]
    parts = gather_json([r.to_json() for r in fly(mine)] if mine else [])
    return [EpisodeRecord.from_json(d) for part in parts for d in part]


def evaluate_records(policy: LowLevel, env_params: EnvParams, grid, records: PathRecords, *,
                     map_name: str, split: str, store: LowLevelStore | None = None,
                     slots: int = EVAL_SLOTS,
                     multiplier: float = EVAL_MULTIPLIER) -> LowLevelFlight:
    """Evaluate the low level `policy` on every path of `records`, reusing stored episodes.

    `grid` is the `Grid` whose arrays `env_params` holds (its `map_sha256`, `region`, preset
    and `build_stamp` key the store). Returns a `LowLevelFlight` (`.summary()`: the rates).
    """
    t0 = time.perf_counter()
    known = store.load() if store is not None else {}
    several = jax.process_count() > 1  # then every path is flown: the stores may differ
    reusable = {} if several else known
    maker = low_level_maker(policy, grid, records, map_name=map_name, split=split,
                            multiplier=multiplier)
    limits = step_limit(records.optimal, multiplier)
    fields = [{"policy": policy_digest(policy), "preset": grid.preset.name,
               "cache": grid.build_stamp, "limit": int(limit)} for limit in limits]
    keys = [store_key(f, {**maker.base, "path": path_key(records, i)})
            for i, f in enumerate(fields)]
    todo = [i for i, k in enumerate(keys) if k not in reusable]
    flown: dict[int, EpisodeRecord] = {}
    if todo:
        if store is not None and not several:
            _warn_other_map_versions(known, [keys[i] for i in todo], store, map_name)
        flown = dict(zip(todo, spread_over_processes(todo, lambda part: fly_records(
            policy, env_params, grid, maker, np.asarray(part, np.int64), slots)), strict=True))
        if store is not None and is_writer():
            store.append([(fields[i], r) for i, r in flown.items() if keys[i] not in known])
    return LowLevelFlight([flown.get(i) or known[k] for i, k in enumerate(keys)],
                          len(keys) - len(todo), time.perf_counter() - t0)


def fly_episodes(policy: LowLevel, env_params: EnvParams, start, goal, limit,
                 slots: int = EVAL_SLOTS) -> Outcomes:
    """The low level `policy` alone on the episodes start int32 `(P,)` (states), goal
    float32 `(P, 2)`, limit int32 `(P,)` (step limits), `slots` at a time: their
    `Outcomes` `(P,)` on the device (`rollout.fly_low_level`; no records, e.g. for training
    validation)."""
    return fly_low_level(policy, env_params, Episodes.make(start, goal, limit), slots)
