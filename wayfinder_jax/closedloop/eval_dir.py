"""An eval run directory and the format of its files, in one place.

    RUN/config.json       what the run is (split, subset, policy digest, client, settings)
    RUN/episodes.jsonl    one `EpisodeRecord.to_json()` line per finished episode
    RUN/abandoned.jsonl   one `AbandonedEpisode.to_json()` line per episode a stop left in
                          flight: its answered queries, in the accounting though it is flown
                          again on resume
    RUN/low_level_episodes.jsonl  one low-level `EpisodeRecord.to_json()` line (queries
                          empty) per path considered: the low level alone on it
    RUN/summary.json      `metrics.RunSummary.to_json()`: the table rows, per-map summaries,
                          `accounting` (what the queries cost per map, model and server) and
                          `stopped` (a query budget's stop, or null); rewritten by each
                          command from episodes.jsonl and low_level_episodes.jsonl
    RUN/tables.md, *.csv  the paper's Tables I-V (`closedloop.tables`)
    RUN/figures/          trajectories and one state map per map (`closedloop.figures`)
    RUN/state_maps/       every state map sent, as `<image_sha256>.png` (the queries' field)
    RUN/report/           `wayfinder report RUN`: a static HTML report (`experiments.report`)

Each finished episode is appended as one JSON line, flushed and fsynced, so an interrupted
run loses nothing it finished; a torn last line (a crash mid-write) is dropped with a
warning and cut off before the next append. `config.json` pins what the run is; resuming
with a different configuration is refused rather than mixing two runs in one file. One
process at a time writes a directory: `run.lock` is held with `flock` for the life of the
process (the kernel drops it when the process dies, kill -9 included), and a second writer
is refused with the first one's pid and command.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

from wayfinder_jax.base.rundir import (
    CONFIG_FILE,
    EPISODES_FILE,
    LOW_LEVEL_FILE,
    OLD_LOW_LEVEL_FILE,
    SUMMARY_FILE,
    lock_run_dir,
    refuse_other_run,
    usable_run_dir,
    write_atomic,
)
from wayfinder_jax.closedloop.records import AbandonedEpisode, EpisodeRecord

ABANDONED_FILE = "abandoned.jsonl"
STATE_MAPS_DIR = "state_maps"
UNPINNED = ("max_in_flight",)
"""Settings (`config["wayfinder"]`) that shape how queries travel, not what is flown: a run
resumes with other values of them (more servers, more in flight)."""


def other_map_versions(records: list[EpisodeRecord], map_name: str, sha256: str,
                       region) -> list[EpisodeRecord]:
    """The records of `map_name` flown on another version of it than (`sha256`, `region`):
    what eval sets aside (`RunLog.keep_map_version`) and its tables and report leave out."""
    want = (sha256, tuple(region))
    return [r for r in records if r.map == map_name and r.key[1:3] != want]


def read_config(directory: str | os.PathLike) -> dict:
    """A run directory's `config.json` (what the run is); ValueError naming the file when it
    is missing or not a JSON object."""
    file = Path(directory) / CONFIG_FILE
    try:
        config = json.loads(file.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{file}: not a run's configuration ({err})") from err
    if not isinstance(config, dict):
        raise ValueError(f"{file}: holds a {type(config).__name__}, not a run's configuration")
    return config


class RunLog:
    """`RunLog(dir, config)`: creates the directory or checks that it holds the same run."""

    def __init__(self, directory: str | os.PathLike, config: dict):
        self.dir = usable_run_dir(Path(directory))
        refuse_other_run(self.dir, "eval")
        refuse_old_low_level(self.dir)
        lock_run_dir(self.dir)
        self.episodes_file = self.dir / EPISODES_FILE
        config_path = self.dir / CONFIG_FILE
        config = _pinned(json.loads(json.dumps(config)))
        if config_path.exists():
            try:
                stored = json.loads(config_path.read_text())
            except ValueError as err:
                raise ValueError(f"{config_path} is not JSON ({err}); delete the directory "
                                 f"or pass another --out") from err
            if not isinstance(stored, dict):
                raise ValueError(f"{config_path} holds a {type(stored).__name__}, not a run "
                                 f"configuration; delete the directory or pass another --out")
            stored = _pinned(stored)
            if stored != config:
                diff = sorted(k for k in set(stored) | set(config)
                              if stored.get(k) != config.get(k))
                raise ValueError(
                    f"{self.dir} holds a run with a different configuration (differs in "
                    f"{', '.join(diff)}); pass another --out, or delete the directory")
        else:
            write_atomic(config_path, (json.dumps(config, indent=2, sort_keys=True) + "\n")
                         .encode())
        self.records = load_episodes(self.episodes_file, repair=True)
        self.abandoned_file = self.dir / ABANDONED_FILE
        self.abandoned = [a for _, a in json_lines(
            self.abandoned_file, AbandonedEpisode.from_json, "an abandoned episode's queries",
            "an abandoned-queries file", repair=True)]
        self.appended = 0  # episodes this command finished
        self._saved: set[str] = set()  # state maps already in state_maps/

    @staticmethod
    def read(directory: str | os.PathLike) -> list[EpisodeRecord]:
        """The finished episodes of a run directory (read only; e.g. a reference run)."""
        file = Path(directory) / EPISODES_FILE
        if not file.exists():
            raise ValueError(f"{directory} holds no {EPISODES_FILE}")
        return load_episodes(file)

    def keep_map_version(self, map_name: str, sha256: str, region) -> None:
        """Set aside (in memory; the file keeps them) the episodes of `map_name` flown on
        another version of it (content hash or region), with a warning naming how many:
        a map changed under the same name is flown again, not resumed."""
        stale = other_map_versions(self.records, map_name, sha256, region)
        if stale:
            seen = sorted({str(r.map_sha256)[:12] for r in stale})
            warnings.warn(f"{self.episodes_file}: {len(stale)} episodes of map {map_name!r} "
                          f"were flown on another version of it (map sha256 {', '.join(seen)}"
                          f"..., now {sha256[:12]}..., or another region); they are ignored "
                          f"and those paths are flown again", stacklevel=2)
            gone = {id(r) for r in stale}
            self.records = [r for r in self.records if id(r) not in gone]

    def done_keys(self, map_name: str) -> set[str]:
        return {r.path for r in self.records if r.map == map_name}

    def of_map(self, map_name: str) -> list[EpisodeRecord]:
        return [r for r in self.records if r.map == map_name]

    @property
    def queries_asked(self) -> int:
        """Queries answered into this directory: the finished episodes' and the abandoned."""
        return sum(len(r.queries) for r in [*self.records, *self.abandoned])

    def save_state_map(self, sha256: str, png: bytes) -> None:
        """Keep one state map sent as `state_maps/<sha256>.png` (`write_atomic`; once per
        image). Not fsynced: a state map lost to a crash only leaves a gap in `wayfinder
        report`, and the episode's record names the image it was."""
        file = self.dir / STATE_MAPS_DIR / f"{sha256}.png"
        if sha256 not in self._saved and not file.exists():
            file.parent.mkdir(exist_ok=True)
            write_atomic(file, png)
        self._saved.add(sha256)

    def append(self, record: EpisodeRecord) -> None:
        """Append one finished episode (flushed, fsynced); ValueError when the disk refuses
        it (full, read-only): the episodes before it are kept, and rerunning resumes."""
        _append_lines(self.episodes_file, [record], "an episode",
                      f"the {len(self.records)} episodes before it are kept")
        self.records.append(record)
        self.appended += 1

    def append_abandoned(self, abandoned: list[AbandonedEpisode]) -> None:
        """Append the queries of episodes a stop left in flight (flushed, fsynced), so the
        accounting of every later command counts them; ValueError like `append`."""
        if abandoned:
            _append_lines(self.abandoned_file, abandoned, "the queries of abandoned episodes",
                          f"the {len(self.records)} finished episodes are kept")
            self.abandoned += abandoned


def _append_lines(file: Path, records: list, what: str, kept: str) -> None:
    """Append one `to_json()` line per record to `file`, flushed and fsynced; ValueError
    saying what is kept when the disk refuses it (full, read-only)."""
    text = "".join(json.dumps(r.to_json(), sort_keys=True, allow_nan=False) + "\n"
                   for r in records)
    try:
        with open(file, "a") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
    except OSError as err:
        raise ValueError(f"{file}: {what} could not be written ({err.strerror}); {kept}: free "
                         f"space and rerun the same command to resume") from err


def _pinned(config: dict) -> dict:
    """`config` without the `UNPINNED` settings."""
    settings = config.get("wayfinder")
    if not isinstance(settings, dict):
        return config
    return {**config, "wayfinder": {k: v for k, v in settings.items() if k not in UNPINNED}}


def load_episodes(file: Path, *, repair: bool = False) -> list[EpisodeRecord]:
    """Records of an episodes JSONL (`json_lines`: a torn last line dropped, a bad line
    elsewhere refused); a line repeating an earlier episode (`EpisodeRecord.key`) is counted
    once, with a warning."""
    records, first_line = [], {}
    for number, record in json_lines(file, EpisodeRecord.from_json, "an episode record",
                                     "an episodes file", repair=repair):
        key = record.key
        if key in first_line:
            warnings.warn(f"{file}: line {number} repeats the episode of line "
                          f"{first_line[key]} (map {key[0]!r}, path {key[3]}); it is counted "
                          f"once", stacklevel=3)
        else:
            first_line[key] = number
            records.append(record)
    return records


def json_lines(file: Path, parse, what: str, kind: str, *, repair: bool = False) -> list:
    """`(line number, parse(object))` of every line of a JSONL file ([] without it). A torn
    last line is dropped with a warning (and cut off the file when `repair`); a malformed
    line elsewhere, or valid JSON that `parse` refuses (ValueError), raises ValueError naming
    the line and what is wrong (`what` a line should be, `kind` of file)."""
    if not file.exists():
        return []
    data = file.read_bytes()
    parsed, good, number = [], 0, 0
    for line in data.splitlines(keepends=True):
        try:
            if not line.endswith(b"\n"):
                raise ValueError("no newline")
            obj = json.loads(line)
        except ValueError:
            if data[good + len(line):].strip():
                raise ValueError(f"{file}: line {number + 1} is not valid JSON") from None
            warnings.warn(f"{file}: dropping a torn last line ({len(line)} bytes) from an "
                          "interrupted run", stacklevel=4)
            if repair:
                with open(file, "r+b") as f:
                    f.truncate(good)
            break
        number += 1
        try:
            parsed.append((number, parse(obj)))
        except ValueError as err:
            raise ValueError(f"{file}: line {number} is valid JSON but not {what} ({err}); "
                             f"the file was edited or is not {kind}") from None
        good += len(line)
    return parsed


def refuse_old_low_level(out: Path) -> None:
    """ValueError when `out` holds an older version's `OLD_LOW_LEVEL_FILE`, saying what to
    do: its low-level outcomes are successes only, so they are flown again."""
    old = Path(out) / OLD_LOW_LEVEL_FILE
    if old.exists():
        raise ValueError(f"{old} holds the low-level outcomes of an older wayfinder (a success "
                         f"per path, no steps or trajectory); delete it and rerun the run's "
                         f"command for each of its maps (the low level is flown again, or "
                         f"read from the outcome store, into {LOW_LEVEL_FILE}), or pass "
                         f"another --out")


def read_low_level(out: Path) -> list[EpisodeRecord]:
    """The low-level records of a run directory (`LOW_LEVEL_FILE`; [] without it; a bad line
    refused like `json_lines`); ValueError when it holds `OLD_LOW_LEVEL_FILE`."""
    refuse_old_low_level(out)
    return [r for _, r in json_lines(Path(out) / LOW_LEVEL_FILE, EpisodeRecord.from_json,
                                     "a low-level episode record", "a low-level episodes file")]


def add_low_level(out: Path, name: str, records: list[EpisodeRecord]) -> None:
    """Merge map `name`'s low-level `records` into `LOW_LEVEL_FILE` (`write_atomic`): they
    replace the map's records of the same paths and those flown on another version of it."""
    if not records:
        return
    new = {r.key for r in records}
    version = records[0].key[1:3]
    kept = [r for r in read_low_level(out)
            if r.map != name or (r.key[1:3] == version and r.key not in new)]
    lines = (json.dumps(r.to_json(), sort_keys=True) + "\n" for r in [*kept, *records])
    write_atomic(Path(out) / LOW_LEVEL_FILE, "".join(lines).encode())


def write_summary(out: Path, summary) -> Path:
    """Write a `metrics.RunSummary` as the run's summary.json (`RunSummary.to_json`)."""
    file = Path(out) / SUMMARY_FILE
    write_atomic(file, (json.dumps(summary.to_json(), indent=2, allow_nan=False) + "\n")
                 .encode())
    return file


def read_summary(run):
    """A run directory's summary.json as a `metrics.RunSummary`; ValueError naming the file
    when it is missing, not JSON, of an older format or not a summary (the field refused)."""
    from wayfinder_jax.closedloop.metrics import RunSummary

    file = Path(run) / SUMMARY_FILE
    if not file.is_file():
        raise ValueError(f"{run} holds no {SUMMARY_FILE} (is it a finished eval run?)")
    try:
        data = json.loads(file.read_text())
    except ValueError as err:
        raise ValueError(f"{file} is not JSON ({err}); rerun the run's command to rewrite "
                         f"it") from err
    try:
        return RunSummary.from_json(data)
    except ValueError as err:
        raise ValueError(f"{file}: {err}" + ("" if "rerun" in str(err) else
                         " (the file was edited; rerun the run's command to rewrite it)")) \
            from None


def merged_rows(run_dirs) -> list:
    """The table rows (`metrics.SummaryRow`) of several runs; each low-level row ("none",
    "greedy") of a map is kept once."""
    from wayfinder_jax.closedloop.tables import is_low_level

    rows, seen = [], set()
    for run in run_dirs:
        for row in read_summary(run).rows:
            if is_low_level(row) and row.key in seen:
                continue
            seen.add(row.key)
            rows.append(row)
    return rows


def merged_episodes(run_dirs) -> dict[tuple, list[EpisodeRecord]]:
    """`SummaryRow.key` -> episode records of every WayFinder row of the runs (Table V)."""
    from wayfinder_jax.closedloop.tables import is_low_level

    episodes = {}
    for run in run_dirs:
        rows = read_summary(run).rows
        records = load_episodes(Path(run) / EPISODES_FILE)  # none when no path needed one
        for row in rows:
            if not is_low_level(row):
                episodes[row.key] = [r for r in records if r.map == row.map]
    return episodes
