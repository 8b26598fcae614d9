"""What `wayfinder report` shows, as plain JSON-ready values (no files): the episodes'
categories, each map's episode list, the episode chunks, and the tables, every cell a
string already formatted (each rate with its 95% interval), so the page only lays them out.

    tags = episode_tags(record)                  # ["failed", "failed recovery"]
    listing = map_listing(records)                 # columns of the paged list
    head, tail = prompt_frame(prompts)             # stored once; each prompt as its middle
    tables = result_tables(summary) + tables_of("accounting", summary.accounting.to_json())
    check_episode(record)                          # ValueError naming a field it cannot show

Every check names the field it refuses (`rows[0].summary.spl = 'abc' is not a number`); the
caller adds the file.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict

from wayfinder_jax.base.intervals import format_rate
from wayfinder_jax.closedloop.metrics import INTERVAL_NOTE
from wayfinder_jax.closedloop.records import EpisodeRecord, QueryRecord
from wayfinder_jax.paths.records import BUCKETS

OUTCOMES = ("reached", "failed", "recovered", "failed recovery")
"""The outcome filters: recovered = the low level alone failed and WayFinder reached the
goal; failed recovery = the low level alone reached it and WayFinder failed."""

RESULT_COLUMNS = (
    ("episodes", "episodes", "count"), ("goals", "goals", "count"),
    ("success", "success", "rate"), ("low level success", "low_level_success", "rate"),
    ("recovery", "recovery", "rate"), ("failed recovery", "failed_recovery", "rate"),
    ("SPL", "spl", "{:.3f}"), ("rel. length", "relative_path_length", "{:.2f}"),
    ("queries", "queries", "count"), ("queries / episode", "queries_per_episode", "{:.2f}"),
    ("accepted", "accepted", "count"), ("parse errors", "parse_failures", "count"),
    ("rejected", "rejected", "count"), ("client errors", "client_errors", "count"),
    ("re-asks", "reasks", "count"), ("latency p50", "latency_p50_s", "{:.2f} s"),
    ("latency p95", "latency_p95_s", "{:.2f} s"), ("prompt tokens", "prompt_tokens", "count"),
    ("completion tokens", "completion_tokens", "count"),
)
"""(column, `metrics.MapSummary` attribute, format) of the results table; "rate" prints a
`metrics.Rate` with its goal-clustered interval."""
RESULTS_NOTE = (f"{INTERVAL_NOTE} (recovery: over the low-level failures; failed recovery: "
                f"over the low-level successes)")
"""The results table's note: `metrics.INTERVAL_NOTE` and what each rate is over."""


def bucket_of(optimal: int) -> str:
    """The difficulty bucket (`paths.records.BUCKETS`) of an optimal action count;
    ValueError for a count in none."""
    for name, lo, hi in BUCKETS:
        if lo <= optimal <= hi:
            return name
    raise ValueError(f"optimal = {optimal!r} lies in no difficulty bucket")


def _number(v) -> bool:
    return type(v) in (int, float) and math.isfinite(v)


def _count(v) -> bool:
    return type(v) is int and v >= 0


def _kind(*kinds):
    return lambda v: type(v) in kinds


def _optional(check):
    return lambda v: v is None or check(v)


def _list_of(check):
    return lambda v: isinstance(v, list) and all(map(check, v))


def _numbers(n: int):
    return lambda v: isinstance(v, list) and len(v) == n and all(map(_number, v))


def _pair(first, second):
    return lambda v: isinstance(v, list) and len(v) == 2 and first(v[0]) and second(v[1])


EPISODE_FIELDS = {
    "index": (_count, "a count"), "optimal": (_count, "a count"), "steps": (_count, "a count"),
    "start": (_numbers(3), "[x, y, heading]"), "goal": (_numbers(2), "[x, y]"),
    "final_distance": (_number, "a finite number"),
    "trajectory": (_list_of(_numbers(3)), "a list of [x, y, heading]"),
    "events": (_list_of(_pair(_count, _kind(str))), "a list of [step, kind]"),
    "waypoints": (_list_of(_numbers(2)), "a list of [x, y]"),
    "low_level_success": (_optional(_kind(bool)), "true, false or null"),
    "low_level_steps": (_optional(_count), "a count or null"),
    "map_sha256": (_optional(_kind(str)), "a string or null"),
}
"""What the report reads of an episode: field -> (check, what it must be)."""
QUERY_FIELDS = {
    "step": (_count, "a count"), "pose": (_numbers(3), "[x, y, heading]"),
    "prompt": (_kind(str), "a string"), "image_sha256": (_optional(_kind(str)), "a string or null"),
    "answer": (_optional(_kind(str)), "a string or null"),
    "model": (_optional(_kind(str)), "a string or null"),
    "latency_s": (_optional(_number), "a finite number or null"),
    "prompt_tokens": (_optional(_count), "a count or null"),
    "completion_tokens": (_optional(_count), "a count or null"),
    "overhead_s": (_number, "a finite number"), "reask": (_kind(bool), "true or false"),
    "waypoint": (_optional(_numbers(2)), "[x, y] or null"),
    "reason": (_optional(_kind(str)), "a string or null"),
    "server": (_optional(_kind(str)), "a string or null"), "retries": (_count, "a count"),
    "server_errors": (_list_of(_pair(_kind(str), _kind(str))), "a list of [url, error]"),
}
"""What the report reads of each query of an episode."""


def _refuse(where: str, value, what: str):
    text = repr(value)
    raise ValueError(f"{where} = {text if len(text) <= 60 else text[:57] + '...'} is not {what}")


def _check_fields(obj, fields: dict, prefix: str) -> None:
    for name, (check, what) in fields.items():
        value = getattr(obj, name)
        if not check(value):
            _refuse(f"{prefix}{name}", value, what)


def check_episode(record: EpisodeRecord) -> None:
    """ValueError naming the first field of `record` the report cannot show (a wrong type,
    a non-finite number, a count below 0 or in no bucket)."""
    _check_fields(record, EPISODE_FIELDS, "")
    bucket_of(record.optimal)
    for k, query in enumerate(record.queries):
        _check_fields(query, QUERY_FIELDS, f"queries[{k}].")


def non_finite(value, prefix: str = "") -> str | None:
    """`"a.b[2] = nan"`: the first NaN or infinity inside a JSON value (None: there is none)."""
    if isinstance(value, float) and not math.isfinite(value):
        return f"{prefix or 'the value'} = {value}"
    items = value.items() if isinstance(value, dict) else enumerate(value) \
        if isinstance(value, list) else ()
    for key, item in items:
        found = non_finite(item, f"{prefix}[{key}]" if isinstance(key, int)
                           else f"{prefix}.{key}" if prefix else str(key))
        if found:
            return found
    return None


def episode_tags(record: EpisodeRecord) -> list[str]:
    """The `OUTCOMES` an episode belongs to: reached or failed, and recovered or failed
    recovery where the low level alone did the opposite (neither when it was not flown)."""
    tags = ["reached" if record.success else "failed"]
    if record.success and record.low_level_success is False:
        tags.append("recovered")
    if not record.success and record.low_level_success is True:
        tags.append("failed recovery")
    return tags


def ordered(records: list[EpisodeRecord]) -> list[EpisodeRecord]:
    """One map's records in list order (path-set index, then path key): an episode's
    position in it is its id in the report."""
    return sorted(records, key=lambda r: (r.index, r.path))


def map_listing(records: list[EpisodeRecord]) -> dict:
    """Columns of one map's episode list, in `ordered` order (what the list, its filters
    and its counts need, without trajectories or queries)."""
    return {
        "index": [r.index for r in records], "path": [r.path for r in records],
        "optimal": [r.optimal for r in records], "steps": [r.steps for r in records],
        "low_level_success": [r.low_level_success for r in records],
        "queries": [len(r.queries) for r in records],
        "tags": [episode_tags(r) for r in records],
        "bucket": [bucket_of(r.optimal) for r in records],
    }


def chunks(records: list, size: int) -> list[list]:
    """`records` cut into consecutive chunks of `size` (the last one shorter)."""
    if size < 1:
        raise ValueError(f"chunk size must be >= 1, got {size}")
    return [records[k:k + size] for k in range(0, len(records), size)]


def prompt_frame(prompts: list[str]) -> tuple[str, str]:
    """The longest head and tail every prompt shares, never overlapping in any prompt: the
    report stores them once and each prompt as what lies between."""
    if not prompts:
        return "", ""
    head = os.path.commonprefix(prompts)
    room = min(map(len, prompts)) - len(head)
    tail = os.path.commonprefix([p[::-1] for p in prompts])[:room][::-1]
    return head, tail


def query_entry(query: QueryRecord, frame: tuple[str, str], kept: set[str] | None) -> dict:
    """A query as the page shows it: its record with the prompt's middle (`prompt_frame`)
    and `state_map`: "kept" (in state_maps/), "missing" (not saved, e.g. a run made before
    state maps were) or "none" (no image sent)."""
    head, tail = frame
    if query.image_sha256 is None:
        state_map = "none"
    else:
        state_map = "kept" if kept is not None and query.image_sha256 in kept else "missing"
    return {**asdict(query), "prompt": query.prompt[len(head):len(query.prompt) - len(tail)],
            "state_map": state_map}


def episode_entry(record: EpisodeRecord, position: int, region: int,
                  frame: tuple[str, str], kept: set[str] | None) -> dict:
    """One episode of a chunk: where it lies in its map's list, its region's number in the
    map's `regions`, the outcome and everything the picture and the queries need."""
    fields = ("index", "path", "start", "goal", "optimal", "success", "steps",
              "final_distance", "trajectory", "events", "waypoints", "low_level_success",
              "low_level_steps")
    return {"position": position, "region": region,
            **{name: getattr(record, name) for name in fields},
            "queries": [query_entry(q, frame, kept) for q in record.queries]}


def _cell(value, kind: str) -> str:
    """One formatted cell: a `metrics.Rate` with its goal-clustered interval ("rate"), a
    count with thousands separators, else `kind` as a format; "-" for None."""
    if kind == "rate":
        return "-" if value is None else format_rate(value.value, value.ci95)
    if value is None:
        return "-"
    return f"{value:,}" if kind == "count" else kind.format(value)


def result_tables(summary) -> list[dict]:
    """The results table (a row per `metrics.RunSummary` row) and WayFinder's success per
    difficulty bucket on each map: `{"title", "note", "columns", "rows"}`, cells strings."""
    rows = [[_shown(r.label), _shown(r.map), _shown(r.observed or "-"),
             _shown(r.ablation or "-"),
             *(_cell(getattr(r.summary, key), kind) for _, key, kind in RESULT_COLUMNS)]
            for r in summary.rows]
    results = {"title": "Results", "note": RESULTS_NOTE, "rows": rows,
               "columns": ["label", "map", "observed", "ablation",
                           *(name for name, _, _ in RESULT_COLUMNS)]}
    buckets = [[name, bucket, _cell(rate.n, "count"), _cell(rate, "rate")]
               for name, per_map in summary.maps.items()
               for bucket, rate in per_map.buckets.items()]
    by_bucket = {"title": f"{summary.label}: success by difficulty (optimal action count)",
                 "note": f"{INTERVAL_NOTE}, over the bucket's episodes",
                 "columns": ["map", "optimal", "episodes", "success"], "rows": buckets}
    return [results, by_bucket] if buckets else [results]


def _shown(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        return f"{value:,.2f}" if abs(value) >= 100 else f"{value:.4g}"
    return value if isinstance(value, str) else json.dumps(value)


def _row_cells(values: dict, columns: list[str]) -> list[str]:
    """Cells of one row; a `<name>_rate` with a `<name>_rate_ci95` beside it prints both."""
    return [format_rate(values[c], values.get(f"{c}_ci95")) if c.endswith("_rate")
            and isinstance(values.get(c), float) and _number(values[c])
            and _optional(_numbers(2))(values.get(f"{c}_ci95")) else _shown(values.get(c))
            for c in columns]


def _columns(rows: list[dict]) -> list[str]:
    names = list(dict.fromkeys(k for row in rows for k in row))
    return [n for n in names if not (n.endswith("_ci95") and n[:-5] in names)]


def _keyed(value):
    """A list of dicts as a dict keyed by position ("1", "2", ...); anything else as is."""
    if isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        return {str(k + 1): v for k, v in enumerate(value)}
    return value


def tables_of(title: str, value) -> list[dict]:
    """Tables of a JSON value whose shape is not known in advance (summary.json's
    `accounting`): a dict of flat dicts is one table, a row per key; a dict of such dicts a
    table per key; scalars beside them a two-column table; a list of flat dicts a table."""
    value = _keyed(value)
    if not isinstance(value, dict):
        return [{"title": title, "note": "", "columns": ["value"], "rows": [[_shown(value)]]}]
    value = {k: _keyed(v) for k, v in value.items()}
    scalars = {k: v for k, v in value.items() if not isinstance(v, dict)}
    nested = {k: v for k, v in value.items() if isinstance(v, dict)}
    tables = []
    if scalars:
        tables.append({"title": title, "note": "", "columns": ["", "value"],
                       "rows": [[k, c] for k, c in zip(scalars, _row_cells(
                           scalars, list(scalars)), strict=True)
                                if not (k.endswith("_ci95") and k[:-5] in scalars)]})
    if nested and not any(isinstance(v, dict) for row in nested.values() for v in row.values()):
        columns = _columns(list(nested.values()))
        tables.append({"title": title if not scalars else f"{title}: rows", "note": "",
                       "columns": ["", *columns],
                       "rows": [[k, *_row_cells(row, columns)] for k, row in nested.items()]})
    else:
        tables += [t for k, v in nested.items() for t in tables_of(f"{title}: {k}", v)]
    return tables
