"""Summary metrics of a closed-loop run (paper section VI, Tables I-V), typed, with their
intervals and their JSON form, in one place.

    summary = summarize_run(records)                     # a MapSummary (low level: reference)
    summary = summarize_run(records, reference=default)  # Table V: relative to WayFinder (I)
    summary.success.value, summary.success.ci95          # 0.6, (lo, hi) goal-clustered
    overall = pool([s1, s2])                              # several maps as one line, from counts
    RunSummary.from_json(json.load(f))                    # summary.json (format `SUMMARY_FORMAT`)

Records are the driver's `EpisodeRecord`s. Recovery pairs every episode with the same path
flown by the low-level policy alone (`low_level_success`): the recovery rate is the share
of low-level failures that succeed here, the failed recovery rate the share of low-level
successes that fail here. Every rate is a `Rate`: its counts per goal cell, from which its
value, its goal-clustered 95% interval (`ci95`, `intervals.clustered_wilson`: paths that
share a goal are correlated) and Wilson's per-episode interval (`wilson_ci95`) follow, and
several rates pool exactly (their goals side by side). Undefined values are None.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import asdict, dataclass, field, fields, replace
from functools import cached_property
from typing import Any

import numpy as np

from wayfinder_jax.base.intervals import clustered_wilson, wilson
from wayfinder_jax.closedloop.records import (
    DECISIONS,
    AbandonedEpisode,
    EpisodeRecord,
    QueryRecord,
)
from wayfinder_jax.paths.records import BUCKETS, goal_of_key

SUMMARY_FORMAT = 2
"""summary.json's format (and `wayfinder eval --json`'s): 2 = typed summaries, every rate
`{"rate", "ci95", "ci95_wilson", "count", "n", "goals", "per_goal"}`. Format 1 (flat
`<rate>_ci95` keys, Wilson intervals, no `format` key) is refused by `RunSummary.from_json`;
rerunning the run's command rewrites it from episodes.jsonl without flying anything."""
RATES = ("success", "low_level_success", "recovery", "failed_recovery")
"""The rates of a `MapSummary` (each a `Rate`, or None where the run cannot know it)."""
EVERY_PATH_RATES = ("success", "failed_recovery")
"""Rates a `--subset low-level-failures` run cannot know: they need every path."""
INTERVAL_NOTE = ("[lo, hi]: 95% interval, goal-clustered (paths sharing a goal cell are "
                 "correlated), in points")


@dataclass(frozen=True)
class Rate:
    """`count` of `n` episodes, as `per_goal`: `(count, n)` of each goal cell (n >= 1). Its
    95% intervals: `ci95` goal-clustered, `wilson_ci95` over the episodes as if independent
    (None without episodes)."""

    per_goal: tuple[tuple[int, int], ...]

    @property
    def count(self) -> int:
        return sum(c for c, _ in self.per_goal)

    @property
    def n(self) -> int:
        return sum(k for _, k in self.per_goal)

    @property
    def goals(self) -> int:
        return len(self.per_goal)

    @property
    def value(self) -> float | None:
        return self.count / self.n if self.n else None

    @cached_property
    def ci95(self) -> tuple[float, float] | None:
        counts = np.asarray(self.per_goal, np.int64).reshape(-1, 2)
        goals = np.repeat(np.arange(len(counts)), counts[:, 1])
        first = np.repeat(np.cumsum(counts[:, 1]) - counts[:, 1], counts[:, 1])
        hits = np.arange(goals.size) - first < counts[goals, 0]  # each goal's first `count`
        return clustered_wilson(hits.astype(float), goals)

    @property
    def wilson_ci95(self) -> tuple[float, float] | None:
        return wilson(self.count, self.n)

    def to_json(self) -> dict:
        return {"rate": self.value, "ci95": _pair_or_none(self.ci95),
                "ci95_wilson": _pair_or_none(self.wilson_ci95), "count": self.count,
                "n": self.n, "goals": self.goals, "per_goal": [list(g) for g in self.per_goal]}

    @classmethod
    def from_json(cls, d: Any, where: str) -> Rate:
        per_goal = _field(d, "per_goal", _is_list, "a list", where)
        for k, g in enumerate(per_goal):
            if not (isinstance(g, list) and len(g) == 2 and all(map(_is_count, g))
                    and g[0] <= g[1] and g[1] >= 1):
                _refuse(f"{where}per_goal[{k}]", g, "[count, n] with 0 <= count <= n, n >= 1")
        rate = cls(tuple((c, k) for c, k in per_goal))
        for name in ("count", "n", "goals"):
            if _field(d, name, _is_count, "a count", where) != getattr(rate, name):
                _refuse(f"{where}{name}", d[name], f"{getattr(rate, name)}, what per_goal sums to")
        return rate


def rate_of(hits, goals) -> Rate:
    """The `Rate` of `hits` (n,) bools with `goals` (n,) the goal label of each episode."""
    counts: dict[str, list[int]] = {}
    for hit, goal in zip(hits, goals, strict=True):
        c = counts.setdefault(goal, [0, 0])
        c[0] += bool(hit)
        c[1] += 1
    return Rate(tuple((c, k) for _, (c, k) in sorted(counts.items())))


def pool_rates(rates) -> Rate | None:
    """Several rates over disjoint goals (e.g. one per map) as one: their goals side by
    side, so the counts add and the interval is clustered over all goals. None when any
    is None (unknown stays unknown)."""
    rates = list(rates)
    if any(r is None for r in rates):
        return None
    return Rate(tuple(g for r in rates for g in r.per_goal))


@dataclass(frozen=True)
class MapSummary:
    """What one run gave on one map: `episodes`, the `RATES` (`Rate`s), success per
    difficulty bucket, SPL, relative path length and query statistics. A low-level row
    (`summarize_low_level`) knows only `episodes`, `success` and maybe `buckets`."""

    episodes: int
    success: Rate | None = None
    low_level_success: Rate | None = None
    recovery: Rate | None = None
    """Successes among the low level's failures (count: recovered, n: low-level failures)."""
    failed_recovery: Rate | None = None
    """Failures among the low level's successes (count: broken, n: low-level successes)."""
    buckets: dict[str, Rate] = field(default_factory=dict)
    """Bucket name (`paths.records.BUCKETS`) -> success rate of its episodes."""
    spl: float | None = None
    low_level_spl: float | None = None
    relative_path_length: float | None = None
    relative_path_length_episodes: int | None = None
    reference: str | None = None
    queries: int | None = None
    queries_per_episode: float | None = None
    reasks: int | None = None
    accepted: int | None = None
    parse_failures: int | None = None
    client_errors: int | None = None
    rejected: int | None = None
    rejected_by_reason: dict[str, int] | None = None
    episodes_with_queries: int | None = None
    latency_p50_s: float | None = None
    latency_p95_s: float | None = None
    overhead_p50_s: float | None = None
    overhead_p95_s: float | None = None
    overhead_mean_s: float | None = None
    prompt_tokens: int | None = None
    completion_tokens: int | None = None

    @property
    def goals(self) -> int:
        """Goal cells among the episodes (clusters of the intervals)."""
        return max((r.goals for r in (self.success, self.low_level_success) if r), default=0)

    def to_json(self) -> dict:
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in RATES:
                value = None if value is None else value.to_json()
            elif f.name == "buckets":
                value = {name: r.to_json() for name, r in value.items()}
            out[f.name] = value
        return out

    @classmethod
    def from_json(cls, d: Any, where: str) -> MapSummary:
        values = {}
        for f in fields(cls):
            if f.name in RATES:
                rate = _field(d, f.name, _optional(lambda v: isinstance(v, dict)),
                              "an object or null", where)
                values[f.name] = None if rate is None else Rate.from_json(
                    rate, f"{where}{f.name}.")
            elif f.name == "buckets":
                buckets = _field(d, "buckets", lambda v: isinstance(v, dict), "an object", where)
                values["buckets"] = {name: Rate.from_json(b, f"{where}buckets.{name}.")
                                     for name, b in buckets.items()}
            else:
                check, what = _SCALARS[f.name]
                values[f.name] = _field(d, f.name, check, what, where)
        return cls(**values)


@dataclass(frozen=True)
class SummaryRow:
    """One row of the paper's tables: a configuration on a map. A low-level row ("none",
    "greedy") has `observed` and `ablation` None."""

    label: str
    map: str
    observed: str | None
    ablation: str | None
    summary: MapSummary

    @property
    def key(self) -> tuple:
        """`(label, map, observed, ablation)`: what a row (and its episodes) is keyed by."""
        return self.label, self.map, self.observed, self.ablation

    def to_json(self) -> dict:
        return {"label": self.label, "map": self.map, "observed": self.observed,
                "ablation": self.ablation, "summary": self.summary.to_json()}

    @classmethod
    def from_json(cls, d: Any, where: str) -> SummaryRow:
        text = (lambda v: isinstance(v, str)), "a string"
        maybe = _optional(text[0]), "a string or null"
        return cls(_field(d, "label", *text, where), _field(d, "map", *text, where),
                   _field(d, "observed", *maybe, where), _field(d, "ablation", *maybe, where),
                   MapSummary.from_json(_field(d, "summary", lambda v: isinstance(v, dict),
                                               "an object", where), f"{where}summary."))


@dataclass(frozen=True)
class Pooled:
    """Several maps' rates as one line (`pool`): counts added, goals clustered together."""

    episodes: int
    success: Rate | None
    low_level_success: Rate | None
    recovery: Rate | None
    failed_recovery: Rate | None

    def to_json(self) -> dict:
        return {"episodes": self.episodes,
                **{name: None if getattr(self, name) is None else getattr(self, name).to_json()
                   for name in RATES}}


def pool(summaries) -> Pooled:
    """The `Pooled` rates of several `MapSummary`s (one per map: disjoint goals)."""
    summaries = list(summaries)
    return Pooled(sum(s.episodes for s in summaries),
                  *(pool_rates(getattr(s, name) for s in summaries) for name in RATES))


@dataclass(frozen=True)
class RunSummary:
    """A run directory's summary.json: the table `rows` (low-level and WayFinder rows per
    map), WayFinder's per-map summaries (`maps`), what the queries cost (`accounting`) and
    a query budget's stop (`stopped`, or None)."""

    label: str
    low_level: str
    maps: dict[str, MapSummary]
    rows: tuple[SummaryRow, ...]
    wall_s: float
    config: dict
    accounting: Accounting
    stopped: str | None = None

    def to_json(self) -> dict:
        return {"format": SUMMARY_FORMAT, "label": self.label, "low_level": self.low_level,
                "maps": {name: s.to_json() for name, s in self.maps.items()},
                "rows": [r.to_json() for r in self.rows], "wall_s": self.wall_s,
                "config": self.config, "accounting": self.accounting.to_json(),
                "stopped": self.stopped}

    @classmethod
    def from_json(cls, d: Any) -> RunSummary:
        """The summary of `to_json`'s value; ValueError naming the first field it refuses,
        and an older format with how to rewrite it."""
        if not isinstance(d, dict):
            raise ValueError("it is not a JSON object")
        if d.get("format") != SUMMARY_FORMAT:
            raise ValueError(
                f"it is summary format {d.get('format', 1)!r}, not {SUMMARY_FORMAT} (typed "
                f"summaries, goal-clustered intervals); rerun the run's `wayfinder eval` "
                f"command to rewrite it from episodes.jsonl (nothing is flown again)")
        text = (lambda v: isinstance(v, str)), "a string"
        obj = (lambda v: isinstance(v, dict)), "an object"
        maps = _field(d, "maps", *obj, "")
        rows = _field(d, "rows", _is_list, "a list", "")
        return cls(_field(d, "label", *text, ""), _field(d, "low_level", *text, ""),
                   {name: MapSummary.from_json(s, f"maps.{name}.") for name, s in maps.items()},
                   tuple(SummaryRow.from_json(r, f"rows[{k}].") for k, r in enumerate(rows)),
                   _field(d, "wall_s", _is_number, "a finite number", ""),
                   _field(d, "config", *obj, ""),
                   Accounting.from_json(_field(d, "accounting", *obj, ""), "accounting."),
                   _field(d, "stopped", _optional(text[0]), "a string or null", ""))


def summarize_run(records: list[EpisodeRecord], reference: list[EpisodeRecord] | None = None,
                  *, every_path: bool = True) -> MapSummary:
    """Accuracy, recovery, path length, SPL and query statistics of one run on one map.

    `reference`: records of another configuration (matched by path key) for the relative path
    length; without it the low-level policy on the same paths is the reference.
    `every_path`: False for a `--subset low-level-failures` run, whose `EVERY_PATH_RATES`
    are None.
    """
    runs = {(r.map, r.run_label) for r in records}
    if len(runs) > 1:
        raise ValueError(f"records mix runs {sorted(runs)}; summarize one run on one map")
    summary = MapSummary(**_outcomes(records), **_relative_length(records, reference),
                         **_query_stats(records))
    return summary if every_path else replace(summary, **dict.fromkeys(EVERY_PATH_RATES))


def summarize_low_level(paths, successes, optimals=None) -> MapSummary:
    """A low-level row: the success of the low level alone on `paths` (n,) path keys
    (`"x,y,h->gx,gy"`, the goal their cluster), `successes` (n,) bools; with `optimals` (n,)
    also per difficulty bucket."""
    goals = [goal_of_key(p) for p in paths]
    buckets = {} if optimals is None else _buckets(successes, optimals, goals)
    return MapSummary(len(goals), rate_of(successes, goals), buckets=buckets)


def _record_goal(record: EpisodeRecord) -> str:
    """The goal cell of an episode as a label (`"gx,gy"`, the goal part of its path key)."""
    return ",".join(str(int(v)) for v in record.goal)


def _buckets(successes, optimals, goals) -> dict[str, Rate]:
    """Success `Rate` per difficulty bucket; ValueError for an optimal count in none."""
    placed = [False] * len(goals)
    out = {}
    for name, lo, hi in BUCKETS:
        inside = [lo <= o <= hi for o in optimals]
        placed = [a or b for a, b in zip(placed, inside, strict=True)]
        out[name] = rate_of([s for s, i in zip(successes, inside, strict=True) if i],
                            [g for g, i in zip(goals, inside, strict=True) if i])
    if not all(placed):
        raise ValueError(f"optimal count {optimals[placed.index(False)]} is in no bucket")
    return out


def _outcomes(records: list[EpisodeRecord]) -> dict:
    goals = [_record_goal(r) for r in records]
    low = [bool(r.low_level_success) for r in records]
    success = [bool(r.success) for r in records]
    return {
        "episodes": len(records),
        "success": rate_of(success, goals),
        "buckets": _buckets(success, [r.optimal for r in records], goals),
        "low_level_success": rate_of(low, goals),
        "recovery": rate_of([s for s, ll in zip(success, low, strict=True) if not ll],
                            [g for g, ll in zip(goals, low, strict=True) if not ll]),
        "failed_recovery": rate_of([not s for s, ll in zip(success, low, strict=True) if ll],
                                   [g for g, ll in zip(goals, low, strict=True) if ll]),
        "spl": _mean([_spl(r.success, r.optimal, r.steps) for r in records]),
        "low_level_spl": _mean([_spl(r.low_level_success, r.optimal, r.low_level_steps)
                                for r in records]),
    }


def _pair_or_none(interval) -> list[float] | None:
    return None if interval is None else [float(interval[0]), float(interval[1])]


def _is_count(v) -> bool:
    return type(v) is int and v >= 0


def _is_number(v) -> bool:
    return type(v) in (int, float) and math.isfinite(v)


def _is_list(v) -> bool:
    return isinstance(v, list)


def _optional(check):
    return lambda v: v is None or check(v)


def _is_reasons(v) -> bool:
    return isinstance(v, dict) and all(map(_is_count, v.values()))


_SCALARS = {
    "episodes": (_is_count, "a count"),
    "reference": (_optional(lambda v: isinstance(v, str)), "a string or null"),
    "rejected_by_reason": (_optional(_is_reasons), "an object of counts or null"),
    **{name: (_optional(_is_count), "a count or null") for name in (
        "relative_path_length_episodes", "queries", "reasks", "accepted", "parse_failures",
        "client_errors", "rejected", "episodes_with_queries", "prompt_tokens",
        "completion_tokens")},
    **{name: (_optional(_is_number), "a number or null") for name in (
        "spl", "low_level_spl", "relative_path_length", "queries_per_episode",
        "latency_p50_s", "latency_p95_s", "overhead_p50_s", "overhead_p95_s",
        "overhead_mean_s")},
}
"""What each non-rate field of a `MapSummary`'s JSON must be: field -> (check, what)."""
_COST_SCALARS = {
    **{name: (_is_count, "a count") for name in (
        "queries", "client_errors", "retries", "server_errors", "errors")},
    **{name: (_optional(_is_count), "a count or null") for name in (
        "prompt_tokens", "completion_tokens")},
    "wall_s": (_is_number, "a finite number"),
    **{name: (_optional(_is_number), "a number or null") for name in (
        "latency_p50_s", "latency_p95_s")},
}
"""... and of a `QueryCost`'s or a `ServerCost`'s."""


def _refuse(where: str, value, what: str):
    text = repr(value)
    raise ValueError(f"{where} = {text if len(text) <= 60 else text[:57] + '...'} is not {what}")


def _field(d: Any, name: str, check, what: str, where: str):
    """`d[name]` when `d` is an object holding it and `check` passes; else ValueError naming
    `where` + `name`."""
    if not isinstance(d, dict):
        raise ValueError(f"{where.rstrip('.') or 'the summary'} is not an object")
    if name not in d:
        raise ValueError(f"{where}{name} is missing")
    if not check(d[name]):
        _refuse(f"{where}{name}", d[name], what)
    return d[name]


def _rate(count: int, total: int) -> float | None:
    return count / total if total else None


def _mean(values) -> float | None:
    return float(np.mean(values)) if len(values) else None


def _percentile(values, q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def _sum_or_none(values) -> int | None:
    return int(sum(values)) if values else None


def _spl(success: bool, optimal: int, steps: int) -> float:
    return optimal / max(steps, optimal) if success else 0.0


def _relative_length(records: list[EpisodeRecord], reference: list[EpisodeRecord] | None) -> dict:
    if reference is None:
        pairs = [(r.steps, r.low_level_steps) for r in records
                 if r.success and r.low_level_success]
        label = "low-level"
    else:
        by_key = {}
        for ref in reference:
            if ref.path in by_key:
                raise ValueError(f"reference has path {ref.path!r} twice")
            by_key[ref.path] = ref
        pairs = [(r.steps, by_key[r.path].steps) for r in records
                 if r.success and r.path in by_key and by_key[r.path].success]
        label = reference[0].run_label if reference else None
    return {
        "relative_path_length": _mean([steps / ref_steps for steps, ref_steps in pairs]),
        "relative_path_length_episodes": len(pairs),
        "reference": label,
    }


def _query_stats(records: list[EpisodeRecord]) -> dict:
    queries = [q for r in records for q in r.queries]
    decisions = Counter(q.decision for q in queries)
    unknown = set(decisions) - set(DECISIONS)
    if unknown:
        raise ValueError(f"unknown query decisions {sorted(unknown)}; expected {DECISIONS}")
    reasons = Counter(q.reason for q in queries if q.decision == "rejected")
    overhead = [q.overhead_s for q in queries]
    cost = _account(queries)
    return {
        "queries": cost.queries,
        "queries_per_episode": _rate(len(queries), len(records)),
        "reasks": sum(bool(q.reask) for q in queries),
        "accepted": decisions["accepted"],
        "parse_failures": decisions["parse_error"],
        "client_errors": cost.client_errors,
        "rejected": decisions["rejected"],
        "rejected_by_reason": {str(k): reasons[k] for k in sorted(reasons, key=str)},
        "episodes_with_queries": sum(bool(r.queries) for r in records),
        "latency_p50_s": cost.latency_p50_s,
        "latency_p95_s": cost.latency_p95_s,
        "overhead_p50_s": _percentile(overhead, 50),
        "overhead_p95_s": _percentile(overhead, 95),
        "overhead_mean_s": _mean(overhead),
        "prompt_tokens": cost.prompt_tokens,
        "completion_tokens": cost.completion_tokens,
    }


def _cost_from_json(cls, d: Any, where: str):
    """A `QueryCost` or `ServerCost` from its JSON object, each field checked."""
    return cls(**{f.name: _field(d, f.name, *_COST_SCALARS[f.name], where)
                  for f in fields(cls)})


@dataclass(frozen=True)
class QueryCost:
    """What a group of queries cost: count, client errors, retries, server errors, tokens
    (None where no answer reported them), client wall time (s) and latency p50 / p95."""

    queries: int
    client_errors: int
    retries: int
    server_errors: int
    prompt_tokens: int | None
    completion_tokens: int | None
    wall_s: float
    latency_p50_s: float | None
    latency_p95_s: float | None


@dataclass(frozen=True)
class ServerCost:
    """One server's answered queries, its errors and the latency p50 / p95 of its answers."""

    queries: int
    errors: int
    latency_p50_s: float | None
    latency_p95_s: float | None


@dataclass(frozen=True)
class Accounting:
    """What a run's queries cost (`accounting`): in total, of the abandoned episodes apart,
    per map, per model and per server."""

    total: QueryCost
    abandoned: QueryCost
    per_map: dict[str, QueryCost]
    per_model: dict[str, QueryCost]
    per_server: dict[str, ServerCost]

    def to_json(self) -> dict:
        return {"total": asdict(self.total), "abandoned": asdict(self.abandoned),
                **{group: {name: asdict(cost) for name, cost in getattr(self, group).items()}
                   for group in ("per_map", "per_model", "per_server")}}

    @classmethod
    def from_json(cls, d: Any, where: str) -> Accounting:
        obj = (lambda v: isinstance(v, dict)), "an object"

        def group(name: str, kind) -> dict:
            return {key: _cost_from_json(kind, cost, f"{where}{name}.{key}.")
                    for key, cost in _field(d, name, *obj, where).items()}

        return cls(_cost_from_json(QueryCost, _field(d, "total", *obj, where), f"{where}total."),
                   _cost_from_json(QueryCost, _field(d, "abandoned", *obj, where),
                                   f"{where}abandoned."),
                   group("per_map", QueryCost), group("per_model", QueryCost),
                   group("per_server", ServerCost))


def _account(queries: list[QueryRecord]) -> QueryCost:
    """The `QueryCost` of `queries` (the query statistics of `summarize_run` share it)."""
    latency = [q.latency_s for q in queries if q.latency_s is not None]
    return QueryCost(
        queries=len(queries),
        client_errors=sum(q.decision == "client_error" for q in queries),
        retries=sum(q.retries for q in queries),
        server_errors=sum(len(q.server_errors) for q in queries),
        prompt_tokens=_sum_or_none(
            [q.prompt_tokens for q in queries if q.prompt_tokens is not None]),
        completion_tokens=_sum_or_none(
            [q.completion_tokens for q in queries if q.completion_tokens is not None]),
        wall_s=round(float(sum(latency)), 3),
        latency_p50_s=_percentile(latency, 50),
        latency_p95_s=_percentile(latency, 95),
    )


def accounting(records: list[EpisodeRecord],
               abandoned: list[AbandonedEpisode] = ()) -> Accounting:
    """What a run's queries cost, those of the episodes a stop `abandoned` in flight included
    (they were answered; `abandoned` totals them apart): `QueryCost`s per map and per
    model (the model that answered; a query without an answer: the run's `model`, else its
    backend), and per server its answered queries, its errors (queries it failed that another
    server then answered, or that failed everywhere) and the latency p50 / p95 of its answers.
    `wall_s` sums each query's client wall time."""
    pairs = [(r, q) for r in [*records, *abandoned] for q in r.queries]

    def grouped(key) -> dict[str, QueryCost]:
        groups: dict[str, list] = {}
        for r, q in pairs:
            groups.setdefault(str(key(r, q)), []).append(q)
        return {name: _account(groups[name]) for name in sorted(groups)}

    latencies: dict[str, list] = {}
    errors: Counter = Counter()
    for _, q in pairs:
        for url, _ in q.server_errors:
            errors[url] += 1
            latencies.setdefault(url, [])
        if q.server is not None:
            latencies.setdefault(q.server, []).append(q.latency_s)
    per_server = {url: ServerCost(len(lat), errors[url], _percentile(lat, 50),
                                  _percentile(lat, 95)) for url, lat in sorted(latencies.items())}
    return Accounting(_account([q for _, q in pairs]),
                      _account([q for a in abandoned for q in a.queries]),
                      grouped(lambda r, q: r.map),
                      grouped(lambda r, q: q.model or r.model or r.backend), per_server)
