"""The closed loop's typed records: one `EpisodeRecord` per flown episode, one `QueryRecord`
per question asked in it. The driver builds them (with the episode's global index in the
path set and its low-level outcome); every reader (metrics, tables, figures, `wayfinder
show`, the run directory) takes them. `episodes.jsonl` holds one `to_json()` per line,
with `version`; `from_json` checks a line and names what is wrong.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

RECORD_VERSION = 3
"""Version 3: each query names the server that answered, its retries and the servers that
failed it first. Version 2 lines (typed records without those three query fields) are read
with them empty; version 1 lines, without a version field, encoded the goal in the path key
and are not read."""
READS = (2, 3)
DECISIONS = ("accepted", "parse_error", "rejected", "client_error")
EVENT_KINDS = ("trigger", "waypoint_reached")


@dataclass(frozen=True)
class QueryRecord:
    """One question to the high level and what became of its answer."""

    step: int
    """The episode step at which it was asked."""
    pose: list[float]
    """`[x, y, heading]` when asked."""
    prompt: str
    image_sha256: str | None
    """sha256 of the PNG state map sent (None: no image, ablation VI)."""
    answer: str | None
    """The raw answer text (None after a client error)."""
    model: str | None
    latency_s: float | None
    prompt_tokens: int | None
    completion_tokens: int | None
    overhead_s: float
    """Host time to draw, parse and validate (not the client's)."""
    reask: bool
    """A NavGPT-style follow-up to a failed answer."""
    decision: str
    """One of `DECISIONS`."""
    waypoint: list[float] | None
    """The parsed waypoint `[x, y]` (accepted: snapped to the cell; None: no waypoint)."""
    reason: str | None
    """Why it was not accepted (a rejection reason or a parse / client error)."""
    server: str | None = None
    """The server that answered (None: no server, e.g. the planner or a replay)."""
    retries: int = 0
    """Requests the answering server's transport sent again (a 503, a reset)."""
    server_errors: list[list[str]] = field(default_factory=list)
    """`[url, error]` of every server that failed this query before another answered."""


@dataclass(frozen=True)
class EpisodeRecord:
    """One episode flown by WayFinder: where, with what, and what happened."""

    map: str
    index: int
    """The path's position in the run's whole path set (after `--limit`)."""
    path: str
    """`"x,y,heading->gx,gy"`: the episode's key in its run directory."""
    start: list[int]
    """`[x, y, heading]`."""
    goal: list[int]
    """`[x, y]`."""
    optimal: int
    success: bool
    steps: int
    final_distance: float
    trajectory: list[list[int]]
    """`(steps + 1, 3)` poses `[x, y, heading]`, the start first."""
    events: list[list[Any]]
    """`[step, kind]` of every trigger and reached waypoint (`EVENT_KINDS`)."""
    queries: list[QueryRecord]
    waypoints: list[list[float]]
    """The accepted waypoints, in order."""
    low_level_success: bool | None
    """The same path flown by the low level alone (None: not flown)."""
    low_level_steps: int | None
    backend: str
    model: str | None
    observed: str
    ablation: str
    multiplier: float
    image_size: int
    region: list[int]
    """`[x0, y0, x1, y1]` of the grid it was flown on."""
    map_sha256: str | None = None
    split: str | None = None
    high_level: str | None = None
    low_level: str | None = None
    final_map: Any = field(default=None, compare=False, repr=False)
    """int8 `(NX, NY)` final ray-traced map (`run_wayfinder(final_maps=True)`; not JSON)."""

    @property
    def run_label(self) -> str:
        """`backend/model/observed/ablation` of the run the episode belongs to."""
        return "/".join(str(v) for v in (self.backend, self.model, self.observed,
                                         self.ablation))

    @property
    def key(self) -> tuple:
        """(map, map sha256, region, path): the episode in a run directory."""
        return self.map, self.map_sha256, tuple(self.region), self.path

    def with_low_level(self, success: bool, steps: int) -> EpisodeRecord:
        return replace(self, low_level_success=bool(success), low_level_steps=int(steps))

    def to_json(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "final_map"}
        d["queries"] = [asdict(q) for q in self.queries]
        return {"version": RECORD_VERSION, **d}

    @classmethod
    def from_json(cls, d: Any) -> EpisodeRecord:
        """The record of one JSON object; ValueError saying what is wrong with it."""
        if not isinstance(d, dict):
            raise ValueError(f"not an object but a {type(d).__name__}")
        version = d.get("version")
        if version not in READS:
            raise ValueError(f"record version {version!r}, this wayfinder reads versions "
                             f"{', '.join(map(str, READS))} (a run written by an older "
                             f"version: fly it again into a new --out)")
        body = {k: v for k, v in d.items() if k != "version"}
        try:
            for name, kind in _CHECKED.items():
                if not isinstance(body[name], kind) or (kind is int and isinstance(
                        body[name], bool)):
                    raise TypeError(f"{name} is not {kind.__name__}")
            if len(body["region"]) != 4 or not all(type(v) is int for v in body["region"]):
                raise TypeError("region is not [x0, y0, x1, y1]")
            queries = [_query(q, version) for q in body.pop("queries")]
            return cls(**body, queries=queries)
        except KeyError as err:
            raise ValueError(f"no field {err}") from None
        except TypeError as err:  # a wrong type, or a field this version does not know
            raise ValueError(str(err)) from None


@dataclass(frozen=True)
class AbandonedEpisode:
    """The queries of an episode a run stopped in flight (a query budget, a dead server):
    answered, so they are in the run's accounting, though the episode is flown again from its
    start on resume. One `to_json()` per line of `abandoned.jsonl`."""

    map: str
    path: str
    index: int
    backend: str
    model: str | None
    queries: list[QueryRecord]

    def to_json(self) -> dict:
        return {"version": RECORD_VERSION, **asdict(self)}

    @classmethod
    def from_json(cls, d: Any) -> AbandonedEpisode:
        """The record of one JSON object; ValueError saying what is wrong with it."""
        if not isinstance(d, dict) or d.get("version") != RECORD_VERSION:
            raise ValueError(f"not an object of version {RECORD_VERSION}")
        body = {k: v for k, v in d.items() if k != "version"}
        try:
            if not (isinstance(body["map"], str) and isinstance(body["path"], str)
                    and isinstance(body["queries"], list)):
                raise TypeError("map and path are not strings or queries not a list")
            queries = [_query(q, RECORD_VERSION) for q in body.pop("queries")]
            return cls(**body, queries=queries)
        except KeyError as err:
            raise ValueError(f"no field {err}") from None
        except TypeError as err:
            raise ValueError(str(err)) from None


_CHECKED = {"map": str, "path": str, "index": int, "optimal": int, "steps": int,
            "success": bool, "region": list, "queries": list, "trajectory": list,
            "events": list, "waypoints": list}
"""Fields whose type `from_json` checks (what keys, counts and draws an episode)."""


_QUERY_FIELDS = tuple(f.name for f in fields(QueryRecord))
_SINCE_3 = ("server", "retries", "server_errors")
"""Query fields version 2 lines lack (read with their defaults)."""


def _query(d: Any, version: int) -> QueryRecord:
    names = set(_QUERY_FIELDS) - (set(_SINCE_3) if version == 2 else set())
    if not isinstance(d, dict) or set(d) != names:
        raise TypeError(f"a query must hold exactly {sorted(names)}")
    if d["decision"] not in DECISIONS:
        raise TypeError(f"unknown query decision {d['decision']!r}")
    if version > 2 and not (type(d["retries"]) is int and isinstance(d["server_errors"], list)
                            and all(isinstance(e, list) and len(e) == 2
                                    for e in d["server_errors"])):
        raise TypeError("a query's retries is not an int or its server_errors not a list of "
                        "[url, error]")
    return QueryRecord(**d)
