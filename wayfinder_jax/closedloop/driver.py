"""The host half of the closed loop: queries for the waiting episodes, answers back.

    results = run_wayfinder(policy, env_params, grid, records, PlannerClient(), config)

The device loop (`rollout.advance`) steps every episode until enough of them wait; the
host then builds each waiting episode's state map and prompt (`QueryContext` included),
sends them all through `query_many`, parses and validates every answer, and hands the
accepted waypoints back (`rollout.apply_answers`). Finished episodes are passed to
`on_episode` as they end (the CLI appends them to a JSONL file), so an interrupted run
loses nothing already finished. A dead server or a missing recording aborts the run with
`LoopAborted`; a bad answer (garbage text, a cut-off, a rejected waypoint) is recorded and
the loop carries on: it asks again on the next step (released) or, with `retry="reask"`,
re-asks once at once with the reason (NavGPT style), within `max_queries` per episode.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, replace

import jax
import jax.numpy as jnp
import numpy as np

from wayfinder_jax.agent.evaluate import EVAL_MULTIPLIER, path_key
from wayfinder_jax.closedloop.rollout import (
    EVENT_TRIGGER,
    EVENT_WAYPOINT_REACHED,
    Episodes,
    LoopStatics,
    advance,
    apply_answers,
    init_loop,
)
from wayfinder_jax.config import STATE_MAP_SIZE_PX, get_preset
from wayfinder_jax.devices import replicate, shard_tree
from wayfinder_jax.env import EnvParams
from wayfinder_jax.highlevel.concurrency import query_many
from wayfinder_jax.highlevel.llm import LLMBadResponse, LLMCutOff, LLMError, QueryContext
from wayfinder_jax.highlevel.parser import (
    Rejection,
    WaypointParseError,
    parse_waypoint,
    validate_waypoint,
)
from wayfinder_jax.highlevel.prompt import (
    Ablation,
    Query,
    build_query_from_context,
    get_ablation,
)
from wayfinder_jax.highlevel.raytrace import ground_truth_map
from wayfinder_jax.paths.pathset import step_limit
from wayfinder_jax.paths.records import PathRecords
from wayfinder_jax.progress import Progress
from wayfinder_jax.world.grid import poses_of_states

OBSERVED = ("partial", "full")
RETRY = ("next-step", "reask")


class LoopAborted(RuntimeError):
    """The high-level client failed in a way the loop cannot carry on from."""


@dataclass(frozen=True)
class WayFinderConfig:
    """Every knob of a closed-loop run (defaults: the paper / released values)."""

    observed: str = "partial"
    """partial: the ray-traced map M_t; full: the ground-truth grid (Tables I-III)."""
    ablation: str = "I"
    """Table V configuration (prompt and image parts sent); VIII implies observed=full."""
    window: int = 8
    """N of eq. 4 (the window spans N + 1 distances)."""
    epsilon_m: float = 1.0
    """Stall threshold of eq. 5."""
    max_queries: int = 10
    """Queries per episode, re-asks included; then the low level flies on alone."""
    retry: str = "next-step"
    """After a failed answer: ask again when the trigger next fires (released: the next
    step) or `reask` once at once with the reason."""
    allow_unknown: bool = False
    """Accept waypoints on unknown cells."""
    reject_repeats: bool = True
    """Reject a waypoint within 4 m of an earlier one (ours); False flies repeats again, as
    the released code, which had no validator (docs/tables.md: what ablation V measures)."""
    multiplier: float = EVAL_MULTIPLIER
    """Step limit L = ceil(multiplier x optimal)."""
    slots: int = 256
    """Episodes stepped together."""
    query_batch: int = 32
    """Return to the host once this many episodes wait for an answer."""
    max_in_flight: int = 4
    """Concurrent client calls."""
    image_size: int = STATE_MAP_SIZE_PX
    """State map side in pixels (Gemma 3's input)."""

    def __post_init__(self):
        if self.observed not in OBSERVED:
            raise ValueError(f"observed must be one of {OBSERVED}, got {self.observed!r}")
        if self.retry not in RETRY:
            raise ValueError(f"retry must be one of {RETRY}, got {self.retry!r}")
        get_ablation(self.ablation)
        if self.window < 1 or self.max_queries < 0 or self.slots < 1 or self.query_batch < 1:
            raise ValueError("window, slots and query_batch must be >= 1 and max_queries >= 0")

    @property
    def effective_observed(self) -> str:
        return "full" if get_ablation(self.ablation).ground_truth else self.observed

    def prompt_ablation(self) -> Ablation:
        ab = get_ablation(self.ablation)
        return replace(ab, ground_truth=self.effective_observed == "full")

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> WayFinderConfig:
        return cls(**d)


RECOVERABLE = (LLMBadResponse, LLMCutOff)
"""Client errors that count as a bad answer; every other `LLMError` aborts the run."""


def ground_truth_region(world, region) -> np.ndarray:
    """int8 `(NX, NY)` fully observed map of a grid region (0 free, 1 occupied; obstacles
    in the ray tracer's height band, `raytrace.ground_truth_map`)."""
    ix0, iy0 = region.x0 - world.origin[0], region.y0 - world.origin[1]
    full = np.asarray(ground_truth_map(world))
    return full[ix0:ix0 + region.shape[0], iy0:iy0 + region.shape[1]]


def decide(answer, ctx: QueryContext, allow_unknown: bool, reject_repeats: bool = True) -> dict:
    """Parse and validate one answer against the map the query showed (`ctx.grid`):
    `{"decision", "waypoint", "reason"}` where decision is accepted, parse_error, rejected
    or client_error (raises LoopAborted on fatal errors). Without `reject_repeats` a
    waypoint near an earlier one (`ctx.attempted`) is accepted."""
    if isinstance(answer, LLMError):
        if not isinstance(answer, RECOVERABLE):
            raise LoopAborted(f"{type(answer).__name__}: {answer}")
        return {"decision": "client_error", "waypoint": None,
                "reason": f"{type(answer).__name__}: {answer}"}
    try:
        xy = parse_waypoint(answer.text)
    except WaypointParseError as err:
        return {"decision": "parse_error", "waypoint": None, "reason": str(err)}
    verdict = validate_waypoint(xy, ctx.grid, ctx.pose[:2],
                                ctx.attempted if reject_repeats else (),
                                bounds=ctx.grid_bounds(), origin=ctx.origin,
                                allow_unknown=allow_unknown)
    if isinstance(verdict, Rejection):
        return {"decision": "rejected", "waypoint": [float(xy[0]), float(xy[1])],
                "reason": verdict.value}
    return {"decision": "accepted", "waypoint": [int(verdict[0]), int(verdict[1])],
            "reason": None}


def reask_prompt(prompt: str, result: dict) -> str:
    """The NavGPT-style follow-up: the same query plus why the last answer failed."""
    if result["decision"] == "rejected":
        x, y = result["waypoint"]
        why = f"the waypoint ({x:g}, {y:g}) is {result['reason']}"
    else:
        why = "it did not contain a waypoint in the required format"
    return (f"{prompt} Your previous answer was rejected because {why}. Answer again with a "
            f"different waypoint in the required format.")


def _query_log(step: int, pose, q, answer, result: dict, overhead_s: float,
               reask: bool) -> dict:
    ok = not isinstance(answer, LLMError)
    return {"step": int(step), "pose": [float(v) for v in pose], "prompt": q.prompt,
            "image_sha256": hashlib.sha256(q.image_png).hexdigest() if q.image_png else None,
            "answer": answer.text if ok else None,
            "model": answer.model if ok else None,
            "latency_s": round(answer.latency_s, 6) if ok else None,
            "prompt_tokens": answer.prompt_tokens if ok else None,
            "completion_tokens": answer.completion_tokens if ok else None,
            "overhead_s": round(overhead_s, 6), "reask": reask, **result}


class _Host:
    """Per-episode host state: attempted waypoints and the query log."""

    def __init__(self, n: int):
        self.attempted: list[list[tuple[float, float]]] = [[] for _ in range(n)]
        self.queries: list[list[dict]] = [[] for _ in range(n)]


def run_wayfinder(policy, env_params: EnvParams, grid, records: PathRecords, client,
                  config: WayFinderConfig = WayFinderConfig(), *, world=None,
                  on_episode: Callable[[dict], None] | None = None,
                  show_progress: bool = True, label: str = "wayfinder",
                  final_maps: bool = False) -> list[dict]:
    """Fly every path of `records` with WayFinder (the low level `policy`, a DQN `Policy` or
    `GreedyPolicy`, + `client`) and return one record per episode (in `records` order):
    success, steps, trajectory, events, queries.

    `world` (the grid's `Map`) is needed for `observed="full"`. `env_params` must hold
    `grid`'s arrays. `final_maps` adds each episode's final ray-traced map (int8 `(NX, NY)`,
    not JSON) as `record["final_map"]`; it needs every episode in its own slot. Raises
    LoopAborted on a fatal client error after every finished episode has gone to
    `on_episode`.
    """
    region = grid.region
    origin, shape, bounds = region.origin, region.shape, region.bounds
    observed = config.effective_observed
    truth = None
    if observed == "full":
        if world is None:
            raise ValueError("observed='full' needs the map (world=) for the ground truth")
        truth = ground_truth_region(world, region)
    ablation = config.prompt_ablation()
    st = LoopStatics(camera=get_preset(grid.preset).camera, map_origin=origin,
                     map_shape=shape if observed == "partial" else None,
                     window=config.window, epsilon_m=config.epsilon_m,
                     max_queries=config.max_queries, query_batch=config.query_batch)
    n = len(records)
    if final_maps and (n > config.slots or observed != "partial"):
        raise ValueError("final_maps needs a partially observed map and at most `slots` "
                         f"episodes (got {n} episodes, {config.slots} slots, {observed} map)")
    start = grid.states_of(records.start_x, records.start_y, records.start_heading)
    goal = np.stack([records.goal_x, records.goal_y], 1).astype(np.float32)
    limit = step_limit(records.optimal, config.multiplier)
    episodes = Episodes.make(start, goal, limit)
    n_dev = jax.local_device_count()
    pool_size = -(-min(config.slots, n) // n_dev) * n_dev  # a multiple of the devices
    env_params, policy = replicate((env_params, policy))  # read by every slot
    slots, out = init_loop(st, env_params, episodes, pool_size)
    slots = shard_tree(slots)
    state_xy = np.asarray(grid.state_xy())
    host = _Host(n)
    results: list[dict | None] = [None] * n
    reported = np.zeros(n, bool)
    base = {"backend": getattr(client, "backend", type(client).__name__),
            "model": getattr(client, "model", None), "observed": observed,
            "ablation": config.ablation, "multiplier": config.multiplier,
            "image_size": config.image_size, "region": list(bounds)}

    def finish(done: np.ndarray, o) -> None:
        new = np.flatnonzero(done & ~reported)
        if not new.size:
            return
        traj, events = np.asarray(o.trajectory[new]), np.asarray(o.events[new])
        success, steps = np.asarray(o.success[new]), np.asarray(o.steps[new])
        final = np.asarray(o.final_distance[new])
        for j, i in enumerate(new):
            k = int(steps[j])
            ev = [[int(t), "trigger" if e == EVENT_TRIGGER else "waypoint_reached"]
                  for t, e in enumerate(events[j][:k + 1]) if e in (EVENT_TRIGGER,
                                                                    EVENT_WAYPOINT_REACHED)]
            results[i] = {**base, "path": path_key(records, i), "index": int(i),
                          "optimal": int(records.optimal[i]), "success": bool(success[j]),
                          "steps": k, "final_distance": round(float(final[j]), 3),
                          "trajectory": poses_of_states(state_xy, traj[j][:k + 1]).astype(int)
                          .tolist(),
                          "events": ev, "queries": host.queries[i],
                          "waypoints": [q["waypoint"] for q in host.queries[i]
                                        if q["decision"] == "accepted"]}
            if on_episode is not None:
                on_episode(results[i])
        reported[new] = True
        bar.update(len(new))

    with Progress(n, label, unit="episodes", enabled=show_progress) as bar, \
            ThreadPoolExecutor(max_workers=max(1, config.max_in_flight)) as pool:
        while True:
            slots, out, _ = advance(policy, env_params, episodes, slots, out, st)
            finish(np.asarray(out.done), out)
            waiting = np.flatnonzero(np.asarray(slots.waiting))
            if not waiting.size:
                if not np.asarray(slots.active).any():
                    break
                continue  # max_iterations reached
            accept, waypoint, left = _answer(
                waiting, slots, out, client, config, ablation, host, pool, state_xy,
                records, truth, origin, bounds)
            b = int(slots.waiting.shape[0])
            acc = np.zeros(b, bool)
            acc[waiting] = accept
            wp = np.zeros((b, 2), np.float32)
            wp[waiting] = waypoint
            budget = np.asarray(slots.queries_left).copy()
            budget[waiting] = left
            slots = apply_answers(env_params, slots, jnp.asarray(acc), jnp.asarray(wp),
                                  jnp.asarray(budget))
    if final_maps:  # episode order[b] ran, alone, in slot b
        maps = np.asarray(slots.global_map)
        for b, i in enumerate(np.asarray(episodes.order)):
            results[i]["final_map"] = maps[b]
    return results  # type: ignore[return-value]


def _answer(waiting, slots, out, client, config: WayFinderConfig, ablation: Ablation,
            host: _Host, pool, state_xy, records, truth, origin, bounds):
    """Query the client for every waiting slot; returns accept `(W,)`, waypoint `(W, 2)`
    and the queries left `(W,)`."""
    eps = np.asarray(slots.episode)[waiting]
    times = np.asarray(slots.env.time)[waiting]
    goals = np.asarray(slots.env.goal)[waiting]
    left = np.asarray(slots.queries_left)[waiting].copy()
    maps = np.asarray(slots.global_map[jnp.asarray(waiting)]) if truth is None else None
    traj = np.asarray(out.trajectory[jnp.asarray(eps)])

    contexts = []
    for w, ep in enumerate(eps):
        path = poses_of_states(state_xy, traj[w][:times[w] + 1]).astype(float)
        grid_map = truth if truth is not None else maps[w]
        contexts.append(QueryContext(
            grid=grid_map, origin=origin, pose=tuple(path[-1]),
            goal=(float(goals[w][0]), float(goals[w][1])),
            start=(float(records.start_x[ep]), float(records.start_y[ep])), path=path,
            attempted=tuple(host.attempted[ep]), bounds=bounds))

    def build(ctx):
        t0 = time.perf_counter()
        q = build_query_from_context(ctx, ablation, size=config.image_size)
        return q, time.perf_counter() - t0

    built = list(pool.map(build, contexts))
    answers = query_many(client, [(q.prompt, q.image_png, ctx) for (q, _), ctx in
                                  zip(built, contexts, strict=True)], config.max_in_flight)
    accept = np.zeros(len(eps), bool)
    waypoint = np.zeros((len(eps), 2), np.float32)

    def settle(w: int, q: Query, ctx: QueryContext, answer, extra_s: float,
               reask: bool) -> dict:
        """Decide one answer of slot `w`, log it, and keep its waypoint."""
        t0 = time.perf_counter()
        result = decide(answer, ctx, config.allow_unknown, config.reject_repeats)
        left[w] -= 1
        host.queries[eps[w]].append(_query_log(times[w], ctx.pose, q, answer, result,
                                               extra_s + time.perf_counter() - t0, reask))
        if result["waypoint"] is not None:
            host.attempted[eps[w]].append(tuple(result["waypoint"]))
        if result["decision"] == "accepted":
            accept[w] = True
            waypoint[w] = result["waypoint"]
        return result

    retry = []
    for w, ((q, build_s), ctx) in enumerate(zip(built, contexts, strict=True)):
        result = settle(w, q, ctx, answers[w], build_s, reask=False)
        if result["decision"] != "accepted" and config.retry == "reask" and left[w] > 0:
            retry.append(w)
    if retry:
        follow = [(Query(reask_prompt(built[w][0].prompt, host.queries[eps[w]][-1]),
                         built[w][0].image_png),
                   replace(contexts[w], attempted=tuple(host.attempted[eps[w]])))
                  for w in retry]
        again = query_many(client, [(q.prompt, q.image_png, ctx) for q, ctx in follow],
                           config.max_in_flight)
        for w, (q, ctx), answer in zip(retry, follow, again, strict=True):
            settle(w, q, ctx, answer, 0.0, reask=True)
    return accept, waypoint, left
