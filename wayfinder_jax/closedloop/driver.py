"""The host half of the closed loop: queries for the waiting episodes, answers back.

    results = run_wayfinder(policy, env_params, grid, records, PlannerClient(), config,
                            Flight(world=world))

The device loop (`rollout.advance`) steps every episode until enough of them wait; the
host then builds each waiting episode's state map and prompt (`QueryContext` included),
sends them all through `query_many`, parses and validates every answer, and hands the
accepted waypoints back (`rollout.apply_answers`). Finished episodes are passed to
`Flight.on_episode` as they end, as typed `EpisodeRecord`s (`closedloop.evaluate.RecordMaker`,
as the low level's own; `experiments.evaluation` appends them to the run directory's JSONL),
so an interrupted run loses nothing already finished. A dead server or a missing recording
aborts the run with `LoopAborted`; a bad answer (garbage text, a cut-off, a rejected
waypoint) is recorded and the loop carries on: it asks again on the next step (released)
or, with `retry="reask"`, re-asks once at once with the reason (NavGPT style), within
`max_queries` per episode.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wayfinder_jax.agent.lowlevel import low_level_name
from wayfinder_jax.base.devices import replicate, shard_tree
from wayfinder_jax.base.progress import Progress
from wayfinder_jax.closedloop.evaluate import RecordMaker, path_key
from wayfinder_jax.closedloop.records import AbandonedEpisode, EpisodeRecord, QueryRecord
from wayfinder_jax.closedloop.rollout import (
    Episodes,
    LoopStatics,
    advance,
    apply_answers,
    init_loop,
)
from wayfinder_jax.closedloop.settings import DEFAULTS, WayFinderConfig
from wayfinder_jax.envs.env import EnvParams
from wayfinder_jax.envs.episode_pool import pad_episodes, padded_count
from wayfinder_jax.highlevel.concurrency import query_many
from wayfinder_jax.highlevel.llm import LLMBadResponse, LLMCutOff, LLMError, QueryContext
from wayfinder_jax.highlevel.parser import (
    Rejection,
    WaypointParseError,
    parse_waypoint,
    validate_waypoint,
)
from wayfinder_jax.highlevel.prompt import Query, build_query_from_context
from wayfinder_jax.highlevel.raytrace import ground_truth_map
from wayfinder_jax.paths.pathset import step_limit
from wayfinder_jax.paths.records import PathRecords
from wayfinder_jax.world.grid import poses_of_states


class LoopAborted(RuntimeError):
    """The high-level client failed in a way the loop cannot carry on from. `abandoned`:
    the answered queries of the episodes it left in flight (`AbandonedEpisode`)."""

    abandoned: list[AbandonedEpisode] = []


class QueryBudgetReached(RuntimeError):
    """The next round of queries would go over `query_budget`: the run stops there, every
    episode finished before it handed to `on_episode`. `abandoned`: the answered queries of
    the episodes in flight (flown again from their start on resume); `in_flight`: how many
    episodes the loop flies at once (`slots`, or fewer paths): while none has finished, at
    most `in_flight * max_queries` queries are asked, so that budget is sure to finish one."""

    abandoned: list[AbandonedEpisode] = []
    in_flight: int = 0


RECOVERABLE = (LLMBadResponse, LLMCutOff)
"""Client errors that count as a bad answer; every other `LLMError` aborts the run."""


def ground_truth_region(world, region) -> np.ndarray:
    """int8 `(NX, NY)` fully observed map of a grid region (0 free, 1 occupied; obstacles
    in the ray tracer's height band, `raytrace.ground_truth_map`)."""
    ix0, iy0 = region.x0 - world.origin[0], region.y0 - world.origin[1]
    full = np.asarray(ground_truth_map(world))
    return full[ix0:ix0 + region.shape[0], iy0:iy0 + region.shape[1]]


def decide(answer, ctx: QueryContext, allow_unknown: bool, reject_repeats: bool = True) -> dict:
    """Parse and validate one answer against the map the query showed (`ctx.global_map`):
    `{"decision", "waypoint", "reason"}` where decision is accepted, parse_error, rejected
    or client_error (raises LoopAborted on fatal errors). Without `reject_repeats` a
    waypoint near an earlier one (`ctx.attempted`) is accepted."""
    fatal = fatal_error(answer)
    if fatal is not None:
        raise fatal
    if isinstance(answer, LLMError):
        return {"decision": "client_error", "waypoint": None,
                "reason": f"{type(answer).__name__}: {answer}"}
    try:
        xy = parse_waypoint(answer.text)
    except WaypointParseError as err:
        return {"decision": "parse_error", "waypoint": None, "reason": str(err)}
    verdict = validate_waypoint(xy, ctx.global_map, ctx.pose[:2],
                                ctx.attempted if reject_repeats else (),
                                bounds=ctx.map_bounds(), origin=ctx.origin,
                                allow_unknown=allow_unknown)
    if isinstance(verdict, Rejection):
        return {"decision": "rejected", "waypoint": [float(xy[0]), float(xy[1])],
                "reason": verdict.value}
    return {"decision": "accepted", "waypoint": [int(verdict[0]), int(verdict[1])],
            "reason": None}


def fatal_error(answer) -> LoopAborted | None:
    """The `LoopAborted` of an answer the loop cannot carry on from (an `LLMError` that is
    not `RECOVERABLE`), else None."""
    if isinstance(answer, LLMError) and not isinstance(answer, RECOVERABLE):
        return LoopAborted(f"{type(answer).__name__}: {answer}")
    return None


def reask_prompt(prompt: str, result: dict) -> str:
    """The NavGPT-style follow-up: the same query plus why the last answer failed."""
    if result["decision"] == "rejected":
        x, y = result["waypoint"]
        why = f"the waypoint ({x:g}, {y:g}) is {result['reason']}"
    else:
        why = "it did not contain a waypoint in the required format"
    return (f"{prompt} Your previous answer was rejected because {why}. Answer again with a "
            f"different waypoint in the required format.")


@dataclass(frozen=True)
class Flight:
    """How one `run_wayfinder` call names and reports its episodes.

    `world`: the grid's `Map` (it names the records' map; needed for `observed="full"`).
    `indices` int `(P,)`: each path's index in the whole path set (default 0..P-1).
    `low_level`: the low level alone on the same paths, one `EpisodeRecord` per path (the
    records' `low_level_*`; None without). `split`, `high_level`: what the records say.
    `on_episode(record)` hears of each episode as it ends; `on_state_map(sha256, png)` of
    every state map sent. `query_budget`: the most queries to send (None: no limit).
    `show_progress`: a progress bar named `label`. `final_maps` adds each episode's final
    ray-traced map (`record.final_map`); it needs every episode in its own slot."""

    world: Any = None
    indices: Any = None
    low_level: list[EpisodeRecord] | None = None
    split: str | None = None
    high_level: str | None = None
    on_episode: Callable[[EpisodeRecord], None] | None = None
    on_state_map: Callable[[str, bytes], None] | None = None
    query_budget: int | None = None
    show_progress: bool = True
    label: str = "wayfinder"
    final_maps: bool = False


def run_wayfinder(policy, env_params: EnvParams, grid, records: PathRecords, client,
                  config: WayFinderConfig = DEFAULTS,
                  flight: Flight = Flight()) -> list[EpisodeRecord]:
    """Fly every path of `records` with WayFinder (the low level `policy`, a DQN `Policy` or
    `GreedyPolicy`, + `client`) and return one `EpisodeRecord` per episode, in `records`
    order. `env_params` must hold `grid`'s arrays; `flight` says how the episodes are named
    and reported (`Flight`).

    The loop raises `QueryBudgetReached` before a round that would go over
    `flight.query_budget` (a round is never cut, so the outcomes are those of an unlimited
    run up to there), and LoopAborted on a fatal client error, each after every finished
    episode has gone to `on_episode`; both errors carry the queries of the episodes left in
    flight (`abandoned`).
    """
    n = len(records)
    observed = config.effective_observed
    if flight.final_maps and (n > config.slots or observed != "partial"):
        raise ValueError("final_maps needs a partially observed map and at most `slots` "
                         f"episodes (got {n} episodes, {config.slots} slots, {observed} map)")
    truth = _ground_truth(observed, grid, flight.world)
    statics = LoopStatics.of(config, grid)
    episodes = _episodes(grid, records, config.multiplier,
                         n if flight.final_maps else padded_count(n))  # final maps: own slots
    n_dev = jax.local_device_count()
    pool_size = -(-min(config.slots, episodes.size) // n_dev) * n_dev  # a multiple of devices
    env_params, policy = replicate((env_params, policy))  # read by every slot
    slots, out = init_loop(statics, env_params, episodes, pool_size)
    indices = np.arange(n) if flight.indices is None else np.asarray(flight.indices)
    state_xy = np.asarray(grid.state_xy())
    maker = RecordMaker(_record_base(client, config, grid, flight, policy), records, indices,
                        state_xy)
    finished = _Finished(maker, flight, min(n, pool_size))
    with Progress(n, flight.label, unit="episodes", enabled=flight.show_progress) as bar, \
            ThreadPoolExecutor(max_workers=max(1, config.max_in_flight)) as pool:
        host = _HostRound(client, config, records, state_xy, truth, grid.region.origin,
                          grid.region.bounds, pool, flight.on_state_map, flight.query_budget)
        slots = _fly(policy, env_params, episodes, shard_tree(slots), out, statics, host,
                     finished, bar)
    if flight.final_maps:  # episode order[b] ran, alone, in slot b
        maps = np.asarray(slots.global_map)
        for b, i in enumerate(np.asarray(episodes.order)[:n]):
            finished.results[i] = replace(finished.results[i], final_map=maps[b])
    return finished.results  # type: ignore[return-value]


def _ground_truth(observed: str, grid, world) -> np.ndarray | None:
    """The fully observed map of `grid`'s region (`observed="full"`), else None."""
    if observed != "full":
        return None
    if world is None:
        raise ValueError("observed='full' needs the map (world=) for the ground truth")
    return ground_truth_region(world, grid.region)


def _episodes(grid, records: PathRecords, multiplier: float, size: int) -> Episodes:
    """The device episodes of `records`, padded to `size` (`pad_episodes`)."""
    start = grid.states_of(records.start_x, records.start_y, records.start_heading)
    goal = np.stack([records.goal_x, records.goal_y], 1).astype(np.float32)
    limit = step_limit(records.optimal, multiplier).astype(np.int32)
    return Episodes.make(*pad_episodes(start, goal, limit, size))


def _record_base(client, config: WayFinderConfig, grid, flight: Flight, policy) -> dict:
    """The `EpisodeRecord` fields every episode of one `run_wayfinder` call shares."""
    return {"backend": getattr(client, "backend", type(client).__name__),
            "model": getattr(client, "model", None), "observed": config.effective_observed,
            "ablation": config.ablation, "multiplier": config.multiplier,
            "image_size": config.image_size, "region": list(grid.region.bounds),
            "map": flight.world.name if flight.world is not None else grid.map_name,
            "map_sha256": grid.map_sha256, "split": flight.split,
            "high_level": flight.high_level, "low_level": low_level_name(policy)}


class _Finished:
    """The episodes of one call that have ended: their records (None while in flight),
    each handed to `flight.on_episode` once; `in_flight` how many fly at once."""

    def __init__(self, maker: RecordMaker, flight: Flight, in_flight: int):
        self.maker, self.flight, self.in_flight = maker, flight, in_flight
        n = len(maker.records)
        self.results: list[EpisodeRecord | None] = [None] * n
        self.reported = np.zeros(n, bool)

    def take(self, out, queries: list, bar: Progress) -> None:
        """Record every episode `out` says is done and was not reported yet (padding
        episodes are not reported)."""
        n = len(self.results)
        new = np.flatnonzero(np.asarray(out.done)[:n] & ~self.reported)
        if not new.size:
            return
        for i, record in zip(new, self.maker.make(out, new, queries, self.flight.low_level),
                             strict=True):
            self.results[i] = record
            if self.flight.on_episode is not None:
                self.flight.on_episode(record)
        self.reported[new] = True
        bar.update(len(new))

    def abandoned(self, queries: list) -> list[AbandonedEpisode]:
        """The answered queries of the episodes still in flight."""
        base, records = self.maker.base, self.maker.records
        return [AbandonedEpisode(base["map"], path_key(records, i), int(self.maker.indices[i]),
                                 base["backend"], base["model"], queries[i])
                for i in range(len(self.results)) if not self.reported[i] and queries[i]]


def _fly(policy, env_params: EnvParams, episodes: Episodes, slots, out, statics, host: _HostRound,
         finished: _Finished, bar: Progress):
    """Rounds of `advance` and answers until no slot can move; the last slots."""
    while True:
        slots, out, _ = advance(policy, env_params, episodes, slots, out, statics)
        finished.take(out, host.queries, bar)
        waiting = np.flatnonzero(np.asarray(slots.waiting))
        if not waiting.size:
            if not np.asarray(slots.pool.active).any():
                return slots
            continue  # max_iterations reached
        try:
            accept, waypoint, left = host.answer(waiting, slots, out)
        except (QueryBudgetReached, LoopAborted) as err:
            err.abandoned = finished.abandoned(host.queries)
            err.in_flight = finished.in_flight
            raise
        slots = _answer(env_params, slots, waiting, accept, waypoint, left)


def _answer(env_params: EnvParams, slots, waiting: np.ndarray, accept, waypoint, left):
    """`apply_answers` with the answers `(W,)` of the slots `waiting` spread over every
    slot, laid out as in the first round (so `advance` compiles once)."""
    b = int(slots.waiting.shape[0])
    acc = np.zeros(b, bool)
    acc[waiting] = accept
    wp = np.zeros((b, 2), np.float32)
    wp[waiting] = waypoint
    budget = np.asarray(slots.queries_left).copy()
    budget[waiting] = left
    slots = apply_answers(env_params, slots, jnp.asarray(acc), jnp.asarray(wp),
                          jnp.asarray(budget))
    return shard_tree(slots)


@jax.jit
def _take_rows(block: jax.Array, rows: jax.Array) -> jax.Array:
    return block[rows]


def waiting_maps(global_map: jax.Array, waiting: np.ndarray) -> np.ndarray:
    """The maps `(W, NX, NY)` of the slots `waiting (W,)` (sorted), each gathered on the
    device that holds it: only these leave the devices, not the whole `(B, NX, NY)` (59 MB
    at 256 slots on a 481 x 481 map). A device's row index is padded to a power of two, so
    a run compiles a handful of gathers, not one per count of waiting slots."""
    out = np.empty((len(waiting), *global_map.shape[1:]), global_map.dtype)
    for shard in global_map.addressable_shards:
        first = shard.index[0].start or 0
        mine = np.flatnonzero((waiting >= first) & (waiting < first + shard.data.shape[0]))
        if not mine.size:
            continue
        rows = np.full(1 << (mine.size - 1).bit_length(), waiting[mine[0]] - first, np.int32)
        rows[:mine.size] = waiting[mine] - first
        taken = _take_rows(shard.data, jax.device_put(rows, shard.device))
        out[mine] = np.asarray(taken)[:mine.size]
    return out


class _HostRound:
    """The host's side of every round: per episode, the attempted waypoints and the query
    log; `answer` asks the client for every waiting slot."""

    def __init__(self, client, config: WayFinderConfig, records: PathRecords, state_xy,
                 truth, origin, bounds, pool: ThreadPoolExecutor,
                 on_state_map: Callable[[str, bytes], None] | None = None,
                 budget: int | None = None):
        self.client, self.config, self.records = client, config, records
        self.ablation = config.prompt_ablation
        self.state_xy, self.truth, self.origin, self.bounds = state_xy, truth, origin, bounds
        self.attempted: list[list[tuple[float, float]]] = [[] for _ in range(len(records))]
        self.queries: list[list[QueryRecord]] = [[] for _ in range(len(records))]
        self.pool = pool  # builds the state maps and prompts in threads
        self.on_state_map = on_state_map
        # several servers (`ServerPool`) take `max_in_flight` each
        self.in_flight = getattr(client, "capacity", None) or config.max_in_flight
        self.budget = budget  # queries still allowed (None: no limit)

    def _contexts(self, waiting, slots, out) -> tuple[np.ndarray, np.ndarray, list]:
        """Episode `(W,)`, step `(W,)` and `QueryContext` of every waiting slot."""
        eps = np.asarray(slots.pool.episode)[waiting]
        times = np.asarray(slots.env.time)[waiting]
        goals = np.asarray(slots.env.goal)[waiting]
        maps = waiting_maps(slots.global_map, waiting) if self.truth is None else None
        states = np.asarray(out.trajectory)[eps]  # host-side indexing, as in `finish`
        contexts = []
        for w, ep in enumerate(eps):
            trajectory = poses_of_states(self.state_xy, states[w][:times[w] + 1]).astype(float)
            contexts.append(QueryContext(
                global_map=self.truth if self.truth is not None else maps[w],
                origin=self.origin, pose=tuple(trajectory[-1]),
                goal=(float(goals[w][0]), float(goals[w][1])),
                start=(float(self.records.start_x[ep]), float(self.records.start_y[ep])),
                trajectory=trajectory, attempted=tuple(self.attempted[ep]),
                bounds=self.bounds))
        return eps, times, contexts

    def _build(self, ctx: QueryContext) -> tuple[Query, float]:
        t0 = time.perf_counter()
        q = build_query_from_context(ctx, self.ablation, size=self.config.image_size)
        return q, time.perf_counter() - t0

    def _ask(self, queries: list[Query], contexts: list[QueryContext]) -> list:
        if self.budget is not None:
            if len(queries) > self.budget:
                raise QueryBudgetReached(f"the query budget is reached: {self.budget} "
                                         f"queries left, the next round asks {len(queries)}")
            self.budget -= len(queries)
        return query_many(self.client, [(q.prompt, q.image_png, ctx) for q, ctx in
                                        zip(queries, contexts, strict=True)],
                          self.in_flight)

    def answer(self, waiting, slots, out):
        """Query the client for every waiting slot; returns accept `(W,)`, waypoint
        `(W, 2)` and the queries left `(W,)`."""
        eps, times, contexts = self._contexts(waiting, slots, out)
        left = np.asarray(slots.queries_left)[waiting].copy()
        built = list(self.pool.map(self._build, contexts))
        answers = self._ask([q for q, _ in built], contexts)
        accept = np.zeros(len(eps), bool)
        waypoint = np.zeros((len(eps), 2), np.float32)

        def settle(w: int, q: Query, ctx: QueryContext, answer, extra_s: float,
                   reask: bool) -> dict:
            """Decide one answer of slot `w`, log it, and keep its waypoint."""
            t0 = time.perf_counter()
            result = decide(answer, ctx, self.config.allow_unknown,
                            self.config.reject_repeats)
            left[w] -= 1
            record = _query_record(times[w], ctx.pose, q, answer, result,
                                   extra_s + time.perf_counter() - t0, reask)
            self.queries[eps[w]].append(record)
            if self.on_state_map is not None and q.image_png is not None:
                self.on_state_map(record.image_sha256, q.image_png)
            if result["waypoint"] is not None:
                self.attempted[eps[w]].append(tuple(result["waypoint"]))
            if result["decision"] == "accepted":
                accept[w] = True
                waypoint[w] = result["waypoint"]
            return result

        def settle_round(batch: list[tuple], answers: list, reask: bool) -> list[tuple]:
            """`settle` each `(w, query, context, extra_s)` of one round with its answer, then
            raise the first fatal error's `LoopAborted`: the round's other answers are kept
            (in the episodes the abort leaves in flight)."""
            settled = [(w, settle(w, q, ctx, answer, extra_s, reask))
                       for (w, q, ctx, extra_s), answer in zip(batch, answers, strict=True)
                       if fatal_error(answer) is None]
            fatal = next((e for e in map(fatal_error, answers) if e is not None), None)
            if fatal is not None:
                raise fatal
            return settled

        first = settle_round([(w, q, ctx, build_s) for w, ((q, build_s), ctx)
                              in enumerate(zip(built, contexts, strict=True))], answers, False)
        retry = [(w, result) for w, result in first if result["decision"] != "accepted"
                 and self.config.retry == "reask" and left[w] > 0]
        if retry:
            follow = [(w, Query(reask_prompt(built[w][0].prompt, result), built[w][0].image_png),
                       replace(contexts[w], attempted=tuple(self.attempted[eps[w]])), 0.0)
                      for w, result in retry]
            settle_round(follow, self._ask([q for _, q, _, _ in follow],
                                           [ctx for _, _, ctx, _ in follow]), True)
        return accept, waypoint, left


def _query_record(step: int, pose, q: Query, answer, result: dict, overhead_s: float,
                  reask: bool) -> QueryRecord:
    ok = not isinstance(answer, LLMError)
    return QueryRecord(
        step=int(step), pose=[float(v) for v in pose], prompt=q.prompt,
        image_sha256=hashlib.sha256(q.image_png).hexdigest() if q.image_png else None,
        answer=answer.text if ok else None, model=answer.model if ok else None,
        latency_s=round(answer.latency_s, 6) if ok else None,
        prompt_tokens=answer.prompt_tokens if ok else None,
        completion_tokens=answer.completion_tokens if ok else None,
        overhead_s=round(overhead_s, 6), reask=reask, **result,
        server=answer.server if ok else None, retries=answer.retries if ok else 0,
        server_errors=[list(e) for e in getattr(answer, "server_errors", ())])
