"""A run directory: its configuration and the JSONL of finished episodes.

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

from wayfinder_jax.rundir import lock_run_dir, usable_run_dir

EPISODES_FILE = "episodes.jsonl"
CONFIG_FILE = "config.json"
EPISODE_FIELDS = ("map", "path", "success")
"""Fields every episode line must hold (a valid JSON line without them is not an episode)."""
VERSION_FIELDS = ("map_sha256", "region")
"""What an episode's outcome depends on beyond `config.json` (policy digest, high-level
settings, split) and its path: the map's content and the grid region it was flown on."""


def episode_key(record: dict) -> tuple:
    """(map, map sha256, region, path): one episode of a run directory (None for a field a
    line written before it existed lacks)."""
    region = record.get("region")
    return (record["map"], record.get("map_sha256"),
            tuple(region) if isinstance(region, list) else region, record["path"])


class RunLog:
    """`RunLog(dir, config)`: creates the directory or checks that it holds the same run."""

    def __init__(self, directory: str | os.PathLike, config: dict):
        self.dir = usable_run_dir(Path(directory))
        lock_run_dir(self.dir)
        self.episodes_path = self.dir / EPISODES_FILE
        config_path = self.dir / CONFIG_FILE
        config = json.loads(json.dumps(config))
        if config_path.exists():
            try:
                stored = json.loads(config_path.read_text())
            except ValueError as err:
                raise ValueError(f"{config_path} is not JSON ({err}); delete the directory "
                                 f"or pass another --out") from err
            if not isinstance(stored, dict):
                raise ValueError(f"{config_path} holds a {type(stored).__name__}, not a run "
                                 f"configuration; delete the directory or pass another --out")
            if stored != config:
                diff = sorted(k for k in set(stored) | set(config)
                              if stored.get(k) != config.get(k))
                raise ValueError(
                    f"{self.dir} holds a run with a different configuration (differs in "
                    f"{', '.join(diff)}); pass another --out, or delete the directory")
        else:
            config_path.write_text(json.dumps(config, indent=2, sort_keys=True) + "\n")
        self.records = load_episodes(self.episodes_path, repair=True)

    @staticmethod
    def read(directory: str | os.PathLike) -> list[dict]:
        """The finished episodes of a run directory (read only; e.g. a reference run)."""
        path = Path(directory) / EPISODES_FILE
        if not path.exists():
            raise ValueError(f"{directory} holds no {EPISODES_FILE}")
        return load_episodes(path)

    def keep_map_version(self, map_name: str, sha256: str, region) -> None:
        """Set aside (in memory; the file keeps them) the episodes of `map_name` flown on
        another version of it (content hash or region), with a warning naming how many:
        a map changed under the same name is flown again, not resumed."""
        want = (sha256, tuple(region) if region is not None else None)
        stale = [r for r in self.records if r["map"] == map_name
                 and episode_key(r)[1:3] != want]
        if stale:
            seen = sorted({str(episode_key(r)[1])[:12] for r in stale})
            warnings.warn(f"{self.episodes_path}: {len(stale)} episodes of map {map_name!r} "
                          f"were flown on another version of it (map sha256 {', '.join(seen)}"
                          f"..., now {sha256[:12]}..., or another region); they are ignored "
                          f"and those paths are flown again", stacklevel=2)
            self.records = [r for r in self.records if not any(r is x for x in stale)]

    def done_keys(self, map_name: str) -> set[str]:
        return {r["path"] for r in self.records if r["map"] == map_name}

    def of_map(self, map_name: str) -> list[dict]:
        return [r for r in self.records if r["map"] == map_name]

    def append(self, record: dict) -> None:
        """Append one finished episode (flushed, fsynced); ValueError when the disk refuses
        it (full, read-only): the episodes before it are kept, and rerunning resumes."""
        line = json.dumps(record, sort_keys=True, allow_nan=False) + "\n"
        try:
            with open(self.episodes_path, "a") as f:
                f.write(line)
                f.flush()
                os.fsync(f.fileno())
        except OSError as err:
            raise ValueError(f"{self.episodes_path}: an episode could not be written "
                             f"({err.strerror}); the {len(self.records)} episodes before it "
                             f"are kept: free space and rerun the same command to resume") from err
        self.records.append(record)


def load_episodes(path: Path, *, repair: bool = False) -> list[dict]:
    """Records of an episodes JSONL. A torn last line is dropped with a warning (and cut
    off the file when `repair`); a malformed line elsewhere, or valid JSON that is not an
    episode (an object with `EPISODE_FIELDS`), raises ValueError naming the line; a line
    repeating an earlier episode (`episode_key`) is counted once, with a warning."""
    if not path.exists():
        return []
    data = path.read_bytes()
    records, good, number = [], 0, 0
    first_line: dict[tuple, int] = {}
    for line in data.splitlines(keepends=True):
        try:
            if not line.endswith(b"\n"):
                raise ValueError("no newline")
            record = json.loads(line)
        except ValueError:
            if data[good + len(line):].strip():
                raise ValueError(f"{path}: line {number + 1} is not valid JSON") from None
            warnings.warn(f"{path}: dropping a torn last line ({len(line)} bytes) from an "
                          "interrupted run", stacklevel=3)
            if repair:
                with open(path, "r+b") as f:
                    f.truncate(good)
            break
        number += 1
        if not isinstance(record, dict) or not all(k in record for k in EPISODE_FIELDS):
            raise ValueError(f"{path}: line {number} is valid JSON but not an "
                             f"episode record (an object with {list(EPISODE_FIELDS)}); the "
                             f"file was edited or is not an episodes file")
        key = episode_key(record)
        if key in first_line:
            warnings.warn(f"{path}: line {number} repeats the episode of line "
                          f"{first_line[key]} (map {key[0]!r}, path {key[3]}); it is counted "
                          f"once", stacklevel=3)
        else:
            first_line[key] = number
            records.append(record)
        good += len(line)
    return records
