"""Summary metrics of one closed-loop run on one map (paper section VI, Tables I-V).

    summary = summarize_run(records)                     # low level as the length reference
    summary = summarize_run(records, reference=default)  # Table V: relative to WayFinder (I)

Records are the driver's `EpisodeRecord`s. Recovery pairs every episode with the same path
flown by the low-level policy alone (`low_level_success`): the recovery rate is the share
of low-level failures that succeed here, the failed recovery rate the share of low-level
successes that fail here. Each rate `<name>_rate` has its 95% Wilson interval over the
episodes beside it, `<name>_rate_ci95` ([lo, hi]). Every value is JSON-serialisable;
undefined ones are None.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from wayfinder_jax.agent.evaluate import summarize
from wayfinder_jax.closedloop.records import (
    DECISIONS,
    AbandonedEpisode,
    EpisodeRecord,
    QueryRecord,
)
from wayfinder_jax.intervals import ci95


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


def _outcomes(records: list[EpisodeRecord]) -> dict:
    n = len(records)
    recovered = sum(r.success and not r.low_level_success for r in records)
    broken = sum(r.low_level_success and not r.success for r in records)
    ll_successes = sum(bool(r.low_level_success) for r in records)
    ll_failures = n - ll_successes
    successes = sum(bool(r.success) for r in records)
    return {
        "episodes": n,
        "success_rate": _rate(successes, n),
        "success_rate_ci95": ci95(successes, n),
        "buckets": summarize([r.success for r in records],
                             [r.optimal for r in records])["buckets"],
        "low_level_success_rate": _rate(ll_successes, n),
        "low_level_success_rate_ci95": ci95(ll_successes, n),
        "recovery_rate": _rate(recovered, ll_failures),
        "recovery_rate_ci95": ci95(recovered, ll_failures),
        "recovered": recovered,
        "low_level_failures": ll_failures,
        "failed_recovery_rate": _rate(broken, ll_successes),
        "failed_recovery_rate_ci95": ci95(broken, ll_successes),
        "broken": broken,
        "low_level_successes": ll_successes,
        "spl": _mean([_spl(r.success, r.optimal, r.steps) for r in records]),
        "low_level_spl": _mean([_spl(r.low_level_success, r.optimal, r.low_level_steps)
                                for r in records]),
    }


def _relative_length(records: list[EpisodeRecord], reference: list[EpisodeRecord] | None) -> dict:
    if reference is None:
        pairs = [(r.steps, r.low_level_steps) for r in records
                 if r.success and r.low_level_success]
        label = "low-level"
    else:
        by_path = {}
        for ref in reference:
            if ref.path in by_path:
                raise ValueError(f"reference has path {ref.path!r} twice")
            by_path[ref.path] = ref
        pairs = [(r.steps, by_path[r.path].steps) for r in records
                 if r.success and r.path in by_path and by_path[r.path].success]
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
        "queries": cost["queries"],
        "queries_per_episode": _rate(len(queries), len(records)),
        "reasks": sum(bool(q.reask) for q in queries),
        "accepted": decisions["accepted"],
        "parse_failures": decisions["parse_error"],
        "client_errors": cost["client_errors"],
        "rejected": decisions["rejected"],
        "rejected_by_reason": {str(k): reasons[k] for k in sorted(reasons, key=str)},
        "episodes_with_queries": sum(bool(r.queries) for r in records),
        "latency_p50_s": cost["latency_p50_s"],
        "latency_p95_s": cost["latency_p95_s"],
        "overhead_p50_s": _percentile(overhead, 50),
        "overhead_p95_s": _percentile(overhead, 95),
        "overhead_mean_s": _mean(overhead),
        "prompt_tokens": cost["prompt_tokens"],
        "completion_tokens": cost["completion_tokens"],
    }


def summarize_run(records: list[EpisodeRecord],
                  reference: list[EpisodeRecord] | None = None) -> dict:
    """Accuracy, recovery, path length, SPL and query statistics of one run on one map.

    `reference`: records of another configuration (matched by `path`) for the relative path
    length; without it the low-level policy on the same paths is the reference.
    """
    runs = {(r.map, r.run_label) for r in records}
    if len(runs) > 1:
        raise ValueError(f"records mix runs {sorted(runs)}; summarize one run on one map")
    return {**_outcomes(records), **_relative_length(records, reference),
            **_query_stats(records)}


def _account(queries: list[QueryRecord]) -> dict:
    """Totals of queries: count, client errors, retries, server errors, tokens, wall time
    and latency p50 / p95 (the query statistics of `summarize_run` share them)."""
    latency = [q.latency_s for q in queries if q.latency_s is not None]
    return {
        "queries": len(queries),
        "client_errors": sum(q.decision == "client_error" for q in queries),
        "retries": sum(q.retries for q in queries),
        "server_errors": sum(len(q.server_errors) for q in queries),
        "prompt_tokens": _sum_or_none(
            [q.prompt_tokens for q in queries if q.prompt_tokens is not None]),
        "completion_tokens": _sum_or_none(
            [q.completion_tokens for q in queries if q.completion_tokens is not None]),
        "wall_s": round(float(sum(latency)), 3),
        "latency_p50_s": _percentile(latency, 50),
        "latency_p95_s": _percentile(latency, 95),
    }


def accounting(records: list[EpisodeRecord], abandoned: list[AbandonedEpisode] = ()) -> dict:
    """What a run's queries cost, those of the episodes a stop `abandoned` in flight included
    (they were answered; `abandoned` totals them apart): `_account` totals per map and per
    model (the model that answered; a query without an answer: the run's `model`, else its
    backend), and per server its answered queries, its errors (queries it failed that another
    server then answered, or that failed everywhere) and the latency p50 / p95 of its answers.
    `wall_s` sums each query's client wall time."""
    pairs = [(r, q) for r in [*records, *abandoned] for q in r.queries]

    def grouped(key) -> dict:
        groups: dict[str, list] = {}
        for r, q in pairs:
            groups.setdefault(str(key(r, q)), []).append((r, q))
        return {name: _account([q for _, q in groups[name]]) for name in sorted(groups)}

    servers: dict[str, dict] = {}
    for _, q in pairs:
        for url, _ in q.server_errors:
            servers.setdefault(url, {"latencies": [], "errors": 0})["errors"] += 1
        if q.server is not None:
            servers.setdefault(q.server, {"latencies": [], "errors": 0})["latencies"].append(
                q.latency_s)
    per_server = {url: {"queries": len(s["latencies"]), "errors": s["errors"],
                        "latency_p50_s": _percentile(s["latencies"], 50),
                        "latency_p95_s": _percentile(s["latencies"], 95)}
                  for url, s in sorted(servers.items())}
    return {"total": _account([q for _, q in pairs]),
            "abandoned": _account([q for a in abandoned for q in a.queries]),
            "per_map": grouped(lambda r, q: r.map),
            "per_model": grouped(lambda r, q: q.model or r.model or r.backend),
            "per_server": per_server}
