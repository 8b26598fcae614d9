"""WayFinder-Bench 1.0: the benchmark's definition and its results files.

    results = read_results("results/shipped-low-level.jsonl.gz")
    table = validate(results)                 # ResultsError, one line per problem
    print(format_table(table))
    diff = compare(results, read_results("results/layouts-seed1-low-level.jsonl.gz"))

The benchmark is the five committed test splits (`SPLITS`: the training world's held-out
quadrant, its unseen seed-24 layout and the three unseen worlds), each pinned by its map's
sha256 and its paths' content sha256, flown with the step limit ceil(8 x optimal) and scored
by success rate with a goal-clustered 95% interval (`intervals.clustered_wilson`; Wilson's
per-episode interval beside it); the protocol is docs/protocol.md, the whole text
docs/benchmark.md.

A results file is gzipped JSON lines: a header (`HEADER_FIELDS`: what was flown, by what,
when, where, and each map's hashes and summary), then one line per path (`ROW_FIELDS`): its
map, key (`"x,y,heading->gx,gy"`), success, steps, queries and the low level's own success
on it (None when not flown). Pure Python and NumPy: no JAX unless a policy is read.
"""

from __future__ import annotations

import functools
import gzip
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wayfinder_jax.base.config import EVAL_MULTIPLIER
from wayfinder_jax.base.intervals import ci95, clustered_ci95, paired_difference
from wayfinder_jax.paths.records import goal_of_key

BENCHMARK = "WayFinder-Bench"
VERSION = "1.0"
FORMAT = "wayfinder-results"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class Split:
    """One map of the benchmark: its committed test set and the hashes that pin it."""

    map: str
    map_sha256: str
    paths_sha256: str
    """sha256 of the set's columns (`PathRecords.content_sha256`)."""
    episodes: int


SPLITS = {s.map: s for s in (
    Split("neighborhood", "a62f1477734dc0d52828196d5ab092e27b7ec49dd781e1864a9ef94382d312bd",
          "12e62963416c796e008ede60cfad1907b2f6e5e2b6051390c2334acaa7cfc999", 1110),
    Split("neighborhood-s24", "f44ce0dd12f383599a699e2dc2732fec79d7fcf4b95fcbdb8b2e5662658fd448",
          "5e0d0813d48e6e3e8fbd7910cd3a0df0dcdc8afbef37ab03620dd3a48b23a7f8", 1110),
    Split("blocks", "b16277c68cb076f14c6b3b8df7660bd37373d16020b8f8daaed1dad258153ac0",
          "320b144d5e7862e2aef7f3d4babeaf496cf68fca98b83e3b37caa2f8ba6528bc", 1110),
    Split("coastline", "2ed74260358917890145ab2489fa307c8df61d439991f5104687268a7ff8777a",
          "f09222bca08d9bab17c0e2d1c8ae29f668eb8d7238fa8cd066212a62b5ee95a9", 1110),
    Split("city", "a17e937578744e821e053446ac71fa28db84e5817d59aa4d8f296596720334ae",
          "2895e1612c8662926f9830caa4a3851d2e67269f64b84a6d3bc510c85e9d858d", 1110),
)}
STEP_MULTIPLIER = EVAL_MULTIPLIER
HEADER_FIELDS = ("format", "format_version", "benchmark", "version", "label", "high_level",
                 "low_level", "policy_sha256", "preset", "command", "commit", "machine",
                 "date", "maps")
ROW_FIELDS = ("map", "key", "success", "steps", "queries", "low_level_success")
MAX_PROBLEM_LINES = 20


class ResultsError(ValueError):
    """A results file that is not a valid WayFinder-Bench result: one line per problem."""


def split_keys(name: str) -> dict[str, int]:
    """Path key -> optimal action count of the benchmark's split of map `name`."""
    from wayfinder_jax.closedloop.evaluate import path_key
    from wayfinder_jax.paths.committed import load_paths

    records = load_paths(name, "test")
    return {path_key(records, i): int(records.optimal[i]) for i in range(len(records))}


# -- results files ---------------------------------------------------------------------
@dataclass(frozen=True)
class Results:
    """A results file's header and rows (`ROW_FIELDS` dicts), as read."""

    header: dict
    rows: list[dict]
    source: str = "<memory>"

    def by_map(self) -> dict[str, list[dict]]:
        """Map name -> its rows, in file order (grouped once; read it, do not change it)."""
        return self._by_map

    @functools.cached_property
    def _by_map(self) -> dict[str, list[dict]]:
        out: dict[str, list[dict]] = {}
        for row in self.rows:
            out.setdefault(row["map"], []).append(row)
        return out


def map_summary(rows: list[dict]) -> dict:
    """Episodes, success rate with its goal-clustered and Wilson 95% intervals, and the low
    level's rate where every row carries it, of one map's rows."""
    success = [bool(r["success"]) for r in rows]
    goals = [goal_of_key(r["key"]) for r in rows]
    won = sum(success)
    out = {"episodes": len(rows), "goals": len(set(goals)),
           "success_rate": won / len(rows) if rows else None,
           "success_ci95": clustered_ci95(success, goals),
           "success_ci95_wilson": ci95(won, len(rows)),
           "queries": sum(int(r["queries"]) for r in rows)}
    low = [r["low_level_success"] for r in rows]
    if rows and all(isinstance(v, bool) for v in low):
        out["low_level_rate"] = sum(low) / len(rows)
        out["low_level_ci95"] = clustered_ci95(low, goals)
    return out


def write_results(file: Path, header: dict, rows: list[dict]) -> Path:
    """Write a results file (gzip with no timestamp, so the same results give the same bytes);
    the header's per-map summaries are computed here from `rows`."""
    rows = sorted(rows, key=lambda r: (r["map"], r["key"]))
    maps = {name: {**header["maps"][name], **map_summary(group)}
            for name, group in Results(header, rows).by_map().items()}
    head = {"format": FORMAT, "format_version": FORMAT_VERSION, "benchmark": BENCHMARK,
            "version": VERSION, **header, "maps": maps}
    text = "".join(json.dumps(v, sort_keys=True, allow_nan=False) + "\n"
                   for v in [head] + [{k: r[k] for k in ROW_FIELDS} for r in rows])
    file = Path(file)
    file.parent.mkdir(parents=True, exist_ok=True)
    with open(file, "wb") as f, gzip.GzipFile(fileobj=f, mode="wb", mtime=0,
                                              filename="") as z:
        z.write(text.encode())
    return file


def read_results(file) -> Results:
    """A results file (gzipped or plain JSON lines); ResultsError naming the file and line
    when it is not one."""
    file = Path(file)
    try:
        raw = file.read_bytes()
        text = (gzip.decompress(raw) if raw[:2] == b"\x1f\x8b" else raw).decode("utf-8")
    except (OSError, EOFError, UnicodeDecodeError, gzip.BadGzipFile) as err:
        raise ResultsError(f"{file}: cannot read it ({err})") from err
    lines = [line for line in text.splitlines() if line.strip()]
    parsed = []
    for number, line in enumerate(lines, 1):
        try:
            parsed.append(json.loads(line))
        except ValueError as err:
            raise ResultsError(f"{file}:{number}: not JSON ({err})") from err
    if not parsed or not isinstance(parsed[0], dict) or parsed[0].get("format") != FORMAT:
        raise ResultsError(f"{file}: the first line is not a {FORMAT} header")
    for number, row in enumerate(parsed[1:], 2):
        if not isinstance(row, dict) or sorted(row) != sorted(ROW_FIELDS):
            raise ResultsError(f"{file}:{number}: a row has exactly the fields "
                               f"{', '.join(ROW_FIELDS)}")
    return Results(parsed[0], parsed[1:], str(file))


# -- rows from what `wayfinder eval` writes -------------------------------------------
def rows_from_store(store_file, name: str, policy_digest: str, preset: str) -> list[dict]:
    """The low level's rows of map `name`'s split from a low-level store (`wayfinder eval
    --high-level none --store FILE`): the episodes of `policy_digest`
    (`evaluate.policy_digest`) on the benchmark's map version, split and step limit;
    ResultsError when a path has none or they come from several builds of the map's cache."""
    from wayfinder_jax.closedloop.evaluate import LowLevelStore

    keys = split_keys(name)
    found = {}  # path key -> (cache build, record); a later line of a path replaces an earlier
    want = (policy_digest, preset, name, SPLITS[name].map_sha256, "test", "none",
            STEP_MULTIPLIER)
    for key, rec in LowLevelStore(Path(store_file)).load().items():
        policy, store_preset, cache, _limit = key[:4]  # `evaluate.STORE_FIELDS`
        if (policy, store_preset, rec.map, rec.map_sha256, rec.split, rec.high_level,
                rec.multiplier) == want and rec.path in keys:
            found[rec.path] = (cache, rec)
    builds = sorted({str(cache) for cache, _ in found.values()})
    if len(builds) > 1:
        raise ResultsError(f"{store_file}: {name}'s outcomes were flown on {len(builds)} builds "
                           f"of its cache ({', '.join(builds)}); export from a store of one "
                           f"build (a new --store file)")
    missing = len(keys) - len(found)
    if missing:
        raise ResultsError(f"{store_file}: {missing} of {name}'s {len(keys)} test paths have no "
                           f"outcome of policy {policy_digest} (preset {preset}); fly them with "
                           f"`wayfinder eval --map {name} --split test --high-level none "
                           f"--store {store_file}`")
    return [{"map": name, "key": k, "success": r.success, "steps": r.steps, "queries": 0,
             "low_level_success": None} for k, (_, r) in sorted(found.items())]


def rows_from_run(run_dir, name: str) -> list[dict]:
    """Map `name`'s rows from a WayFinder eval run directory's episodes.jsonl (episodes on the
    benchmark's map version only; the low level's own success from each record)."""
    from wayfinder_jax.closedloop.eval_dir import EPISODES_FILE, load_episodes

    records = [r for r in load_episodes(Path(run_dir) / EPISODES_FILE)
               if r.map == name and r.map_sha256 == SPLITS[name].map_sha256]
    return [{"map": name, "key": r.path, "success": r.success, "steps": r.steps,
             "queries": len(r.queries), "low_level_success": r.low_level_success}
            for r in records]


# -- validation ------------------------------------------------------------------------
def _row_problems(row: dict, optimal: int | None) -> list[str]:
    """What is wrong with one row's values (its key already known to be in the split)."""
    out = []
    if not isinstance(row["success"], bool):
        out.append("success is not true/false")
    steps = row["steps"]
    limit = math.ceil(STEP_MULTIPLIER * optimal) if optimal is not None else None
    if type(steps) is not int or steps < 0 or (limit is not None and steps > limit):
        out.append(f"steps {steps!r} is not a whole number in [0, {limit}]")
    if type(row["queries"]) is not int or row["queries"] < 0:
        out.append(f"queries {row['queries']!r} is not a whole number >= 0")
    if row["low_level_success"] is not None and not isinstance(row["low_level_success"], bool):
        out.append("low_level_success is not true/false/null")
    return out


def _header_problems(header: dict) -> list[str]:
    out = [f"header: field {k!r} missing" for k in HEADER_FIELDS if k not in header]
    if header.get("benchmark") != BENCHMARK or header.get("version") != VERSION:
        out.append(f"header: benchmark {header.get('benchmark')!r} version "
                   f"{header.get('version')!r}; this validator checks {BENCHMARK} {VERSION}")
    if not isinstance(header.get("maps"), dict):
        out.append("header: maps is not an object")
    return out


def _map_problems(name: str, rows: list[dict], header_map: dict, keys: dict[str, int]) -> list[str]:
    """Hashes, coverage (every path of the split once, nothing else), values and the
    header's summary of one map."""
    split = SPLITS[name]
    out = []
    for field in ("map_sha256", "paths_sha256"):
        if header_map.get(field) != getattr(split, field):
            out.append(f"{name}: {field} {header_map.get(field)!r} is not the benchmark's "
                       f"{getattr(split, field)}")
    seen: set[str] = set()
    for row in rows:
        key = row["key"]
        if key in seen:
            out.append(f"{name}: path {key} appears twice")
        elif key not in keys:
            out.append(f"{name}: path {key!r} is not in the split")
        else:
            out += [f"{name}: path {key}: {p}" for p in _row_problems(row, keys[key])]
        seen.add(key)
    out += [f"{name}: path {key} is missing" for key in keys if key not in seen]
    if not out:
        fresh = map_summary(rows)
        stale = [k for k, v in fresh.items() if header_map.get(k) != v]
        if stale:
            out.append(f"{name}: the header's {', '.join(stale)} differ from its rows")
    return out


def validate(results: Results, splits: dict[str, dict[str, int]] | None = None) -> dict:
    """Check `results` against the benchmark: ResultsError listing every problem (one line
    each, the first `MAX_PROBLEM_LINES`) or the per-map summaries (`map_summary`).
    `splits` (map -> `split_keys`) defaults to the committed sets."""
    problems = _header_problems(results.header)
    groups = results.by_map()
    maps = results.header.get("maps") if isinstance(results.header.get("maps"), dict) else {}
    for name in sorted(set(groups) | set(maps)):
        if name not in SPLITS:
            problems.append(f"{name}: not a map of {BENCHMARK} {VERSION} "
                            f"({', '.join(SPLITS)})")
        elif name not in maps or name not in groups:
            problems.append(f"{name}: {'no header entry' if name not in maps else 'no rows'}")
        else:
            keys = (splits or {}).get(name) or split_keys(name)
            problems += _map_problems(name, groups[name], maps[name], keys)
    if problems:
        more = len(problems) - MAX_PROBLEM_LINES
        shown = problems[:MAX_PROBLEM_LINES] + ([f"... and {more} more"] if more > 0 else [])
        raise ResultsError(f"{results.source} is not a valid {BENCHMARK} {VERSION} result:\n"
                           + "\n".join(shown))
    return {name: map_summary(groups[name]) for name in sorted(groups)}


def _same_paths(name: str, source_a: str, a: set, source_b: str, b: set) -> None:
    if a != b:
        raise ResultsError(f"{name}: {source_a} and {source_b} fly different paths "
                           f"({len(a ^ b)} not in both); a paired difference needs the same "
                           f"paths")


def _success_by_path(side: list[Results], name: str) -> dict[str, float]:
    """Path key -> success averaged over the files of one side (seeds), on map `name`;
    ResultsError when the files fly different paths."""
    per_file = [{r["key"]: float(r["success"]) for r in res.by_map()[name]} for res in side]
    for res, found in zip(side, per_file, strict=True):
        _same_paths(name, side[0].source, set(per_file[0]), res.source, set(found))
    return {k: sum(f[k] for f in per_file) / len(per_file) for k in per_file[0]}


def compare(a: Results | list[Results], b: Results | list[Results]) -> dict:
    """Per map every file holds, the paired difference A - B of per-path success on the same
    paths (`intervals.paired_difference`, goals as clusters); several files on a side (seeds)
    are averaged per path first. ResultsError when a map's paths differ. Keys per map: a_rate,
    b_rate, mean, lo, hi, n, goals."""
    a = [a] if isinstance(a, Results) else list(a)
    b = [b] if isinstance(b, Results) else list(b)
    shared = set.intersection(*[set(r.by_map()) for r in a + b])
    out = {}
    for name in sorted(shared):
        sa, sb = _success_by_path(a, name), _success_by_path(b, name)
        _same_paths(name, a[0].source, set(sa), b[0].source, set(sb))
        keys = sorted(sa)
        diff = paired_difference([sa[k] for k in keys], [sb[k] for k in keys],
                                 [goal_of_key(k) for k in keys])
        out[name] = {"a_rate": float(np.mean([sa[k] for k in keys])),
                     "b_rate": float(np.mean([sb[k] for k in keys])), **diff}
    if not out:
        raise ResultsError(f"{', '.join(r.source for r in a + b)} share no map")
    return out


# -- text ------------------------------------------------------------------------------
def _pct(rate, ci) -> str:
    from wayfinder_jax.base.intervals import format_rate

    return format_rate(rate, ci)


def format_table(summaries: dict) -> str:
    """A Markdown table of `validate`'s per-map summaries."""
    lines = ["| map | episodes | goals | success (goal-clustered 95%) | Wilson 95% | low level |",
             "|---|---|---|---|---|---|"]
    for name, s in summaries.items():
        wilson = s["success_ci95_wilson"]
        low = _pct(s.get("low_level_rate"), s.get("low_level_ci95"))
        lines.append(f"| {name} | {s['episodes']:,} | {s['goals']} | "
                     f"{_pct(s['success_rate'], s['success_ci95'])} | "
                     f"[{100 * wilson[0]:.2f}, {100 * wilson[1]:.2f}] | {low} |")
    return "\n".join(lines)


def format_comparison(diffs: dict, a: str = "A", b: str = "B") -> str:
    """One line per map: both rates and the paired difference in points with its interval,
    called a gain or a loss only when the interval excludes zero."""
    lines = []
    for name, d in diffs.items():
        verdict = ("A better" if d["lo"] > 0 else "B better" if d["hi"] < 0
                   else "no difference shown")
        lines.append(f"{name}: {a} {100 * d['a_rate']:.2f}%, {b} {100 * d['b_rate']:.2f}%, "
                     f"{a} - {b} {100 * d['mean']:+.2f} points [{100 * d['lo']:+.2f}, "
                     f"{100 * d['hi']:+.2f}] (goal-clustered, {d['goals']} goals, "
                     f"{d['n']} paths): {verdict}")
    return "\n".join(lines)
