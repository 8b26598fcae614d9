"""`wayfinder eval` / `ablations` options: parsed once into a typed, checked, frozen record.

    options = EvalOptions.from_args(args)     # every value checked before any work
    options = EvalOptions(maps=("mini",), high_level="planner",
                          wayfinder=WayFinderConfig(max_queries=5))   # from code

The closed loop's settings are one nested `WayFinderConfig` (`options.wayfinder`), whose
fields are also the flags' destinations (`cli.eval`), so no setting is copied by hand.

argparse's value types (`cli.arg_types`, over `values`) check each value on its own (finite,
in range, a URL);
`from_args` checks what only the whole command can: maps that exist, files that exist, a
`--paths` with one map, a replay with its recording, a `--record` file that can be written,
the ablation's name. The run code reads the record, never the argparse namespace.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from pathlib import Path

from wayfinder_jax.closedloop.settings import DEFAULTS, WayFinderConfig
from wayfinder_jax.highlevel.llm import API_KEY_ENV, QUERY_TIMEOUT_S
from wayfinder_jax.highlevel.prompt import ABLATIONS

LARGE_MAPS = ("neighborhood", "blocks", "coastline", "city")
ABLATION_NAMES = tuple(ABLATIONS)


@dataclass(frozen=True)
class EvalOptions:
    """One evaluation command (see `wayfinder eval --help` for each option)."""

    maps: tuple[str, ...]
    split: str = "test"
    high_level: str = "none"
    low_level: str = "dqn"
    limit: int | None = None
    policies: tuple[str, ...] = ()
    paths: str | None = None
    store: str | None = None
    json: bool = False
    subset: str = "all"
    model: str | None = None
    urls: tuple[str, ...] = ()
    """Server base URLs (several: a `ServerPool`); () takes the backend's default."""
    servers: str | None = None
    """A file of server URLs, one per line (`#` comments), added to `urls`."""
    max_queries_total: int | None = None
    """Stop this command cleanly before the round of queries that would take it past this
    many (every map's together); the same command resumes with as many more."""
    no_report: bool = False
    no_check: bool = False
    api_key_env: str = API_KEY_ENV
    timeout: float = QUERY_TIMEOUT_S
    recording: str | None = None
    record: str | None = None
    reference: str | None = None
    out: str | None = None
    no_figures: bool = False
    quiet: bool = False
    model_ii: str | None = None
    model_iii: str | None = None
    wayfinder: WayFinderConfig = DEFAULTS
    """The closed loop's settings (and `slots`, which the low level's evaluation uses too)."""

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> EvalOptions:
        """The options of a parsed command line; ValueError (one line) for what is wrong."""
        known = {f.name for f in dataclasses.fields(cls)} - {"maps", "policies", "wayfinder",
                                                             "urls"}
        values = {k: v for k, v in vars(args).items() if k in known}
        values["urls"] = tuple(getattr(args, "urls", None) or ())
        if values.get("servers"):
            values["urls"] += read_servers(values["servers"])
        maps = tuple(m for name in args.map for m in (LARGE_MAPS if name == "all" else [name]))
        from wayfinder_jax.agent.policy import policy_file

        given = getattr(args, "policy", None)
        policies = tuple(map(policy_file, [given] if isinstance(given, str) else given or ()))
        ablation = getattr(args, "ablation", DEFAULTS.ablation)
        if str(ablation).upper() not in ABLATION_NAMES:
            raise ValueError(f"--ablation {ablation}: choose one of {', '.join(ABLATION_NAMES)}")
        settings = {k: v for k, v in vars(args).items() if k in WayFinderConfig.field_names()}
        options = cls(maps=maps, policies=policies, wayfinder=WayFinderConfig(**settings),
                      **values)
        options.check()
        return options

    def replace(self, **changes) -> EvalOptions:
        return dataclasses.replace(self, **changes)

    def with_settings(self, **changes) -> EvalOptions:
        """These options with the closed-loop settings `changes` (`WayFinderConfig` fields)."""
        return dataclasses.replace(self, wayfinder=dataclasses.replace(self.wayfinder,
                                                                       **changes))

    @property
    def flown_split(self) -> str:
        """What the run flies: the `--paths` file when given (then `--split` names nothing
        flown), else the committed `--split`."""
        return self.paths if self.paths is not None else self.split

    @property
    def policy(self) -> str | None:
        """The one DQN policy file of a WayFinder run (None: the shipped policy)."""
        return self.policies[0] if self.policies else None

    def check(self) -> None:
        from wayfinder_jax.highlevel.http_common import redact_url, server_id
        from wayfinder_jax.world.maps import reference_names

        names = reference_names()
        for name in self.maps:
            if name not in names and not Path(name).is_file():
                raise ValueError(f"--map {name}: not a reference map ({', '.join(names)}, "
                                 f"or all) nor a map file")
        if self.paths is not None:
            if len(self.maps) > 1:
                raise ValueError("--paths names one path set; give a single --map with it")
            if not Path(self.paths).is_file():
                raise ValueError(f"--paths {self.paths} is not a file")
        policies = self.policies if self.low_level == "dqn" else ()  # greedy: refused later
        checked = [("--policy", p) for p in policies] + [("--recording", self.recording)]
        for flag, value in checked:
            if value is not None and not Path(value).is_file():
                raise ValueError(f"{flag} {value} is not a file")
        if len(set(policies)) != len(policies):
            raise ValueError(f"--policy names a file twice: {list(policies)}")
        if len(policies) > 1 and self.high_level != "none":
            raise ValueError(f"--policy with {len(policies)} files is for --high-level none "
                             f"(the low level over seeds); a WayFinder run flies one policy")
        if self.reference is not None and not Path(self.reference).is_dir():
            raise ValueError(f"--reference {self.reference} is not a run directory")
        if self.high_level == "none" and self.subset != "all":
            raise ValueError("--subset low-level-failures needs a high level (e.g. "
                             "--high-level planner)")
        if self.urls and self.high_level not in ("ollama", "openai"):
            raise ValueError(f"--url / --servers name model servers; --high-level "
                             f"{self.high_level} asks none")
        ids = [server_id(url) for url in self.urls]  # credentials do not make a server
        if len(set(ids)) != len(ids):
            raise ValueError(f"a server is named twice: {[redact_url(u) for u in self.urls]}")
        if self.high_level == "replay" and self.recording is None:
            raise ValueError("--high-level replay needs --recording FILE (a store written "
                             "with --record)")
        if self.record is not None:
            record = Path(self.record)
            if record.is_dir() or not record.parent.is_dir():
                raise ValueError(f"--record {record}: must name a file in an existing "
                                 f"directory")
        if self.out is not None and Path(self.out).exists() and not Path(self.out).is_dir():
            raise ValueError(f"--out {self.out} is a file, not a directory")
        if self.store is not None and Path(self.store).is_dir():
            raise ValueError(f"--store {self.store} is a directory; name the outcome file "
                             f"(JSONL) inside it")


def read_servers(path: str) -> tuple[str, ...]:
    """The server URLs of a `--servers` file: one per line, blank lines and `#` comments
    skipped; ValueError naming the file and line of anything that is not an http(s) URL."""
    from wayfinder_jax.highlevel.http_common import check_http_url

    file = Path(path)
    if not file.is_file():
        raise ValueError(f"--servers {path} is not a file")
    urls = []
    for number, line in enumerate(file.read_text().splitlines(), 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        try:
            urls.append(check_http_url(text))
        except ValueError as err:
            raise ValueError(f"--servers {path}, line {number}: {err}") from None
    if not urls:
        raise ValueError(f"--servers {path} names no server")
    return tuple(urls)
