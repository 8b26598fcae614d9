"""An evaluation, start to end: what `wayfinder eval`, `ablations`, the demo and the bench
scripts run. The CLI parses, calls one function here and prints what it returns.

    from wayfinder_jax import make_paths
    from wayfinder_jax.experiments.eval_options import EvalOptions
    from wayfinder_jax.experiments.evaluation import run_eval, run_low_level

    make_paths("mini", "all", 2, levels=(2, 3), show_progress=False).save("mini_paths.npz")
    options = EvalOptions(maps=("mini",), split="all", paths="mini_paths.npz",
                          high_level="planner", out="runs/mini-planner", quiet=True)
    result = run_eval(options)       # WayFinder on the 4 paths: the run directory, resumable
    low = run_low_level(options.replace(high_level="none"))   # the low level alone

`run_eval` reads top to bottom: it opens the run (`_open_run`: the policy, the client, the
run directory), then per map (`_evaluate_map`) loads the split (`load_split`), flies the
low level on every path (`_fly_low_level`, reusing stored outcomes), flies WayFinder on the
paths still to do (`_fly_wayfinder`: each finished `EpisodeRecord` appended to the run
directory as it ends) and summarises the map; last (`_finish_run`) it builds the tables of
the whole directory and writes its summary. A `Reporter` hears of each stage as it happens
(the CLI prints; the default is silent). A fatal client error raises `LoopAborted` after
every finished episode is saved; a query budget (`--max-queries-total`) ends the run early
with `RunResult.stopped` saying so.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from wayfinder_jax.experiments.eval_options import EvalOptions

if TYPE_CHECKING:
    from wayfinder_jax.closedloop.eval_dir import RunLog
    from wayfinder_jax.closedloop.evaluate import LowLevelFlight, LowLevelStore
    from wayfinder_jax.closedloop.metrics import MapSummary, Pooled, RunSummary
    from wayfinder_jax.closedloop.records import EpisodeRecord


@dataclass(frozen=True)
class LoadedSplit:
    """One map of a run: the map, its path set (`PathRecords`, after `--limit`), the grid
    and env params."""

    world: object
    path_records: object
    grid: object
    env_params: object

    @property
    def name(self) -> str:
        return self.world.name


@dataclass(frozen=True)
class MapResult:
    """What one map of a run gave. `low_level`: the low level's flight and
    `low_level_summary` its `metrics.MapSummary`; `summary`: WayFinder's `MapSummary` (None
    for a low-level run); `resumed`: paths taken from an earlier command's episodes;
    `seconds`: wall time per stage."""

    name: str
    split: LoadedSplit
    low_level: LowLevelFlight
    low_level_summary: MapSummary
    summary: MapSummary | None = None
    resumed: int = 0
    seconds: dict = field(default_factory=dict)


@dataclass(frozen=True)
class RunResult:
    """A WayFinder run: its directory, row label, per-map results, its summary
    (`metrics.RunSummary`, what summary.json holds: the table rows among it) and the tables
    written."""

    out: Path
    label: str
    maps: dict[str, MapResult]
    summary: RunSummary
    tables: dict
    written: list[Path]
    wall_s: float
    stopped: str | None = None
    """Why the run stopped before every path was flown (`--max-queries-total`), or None."""
    report: Path | None = None
    """`RUN/report/index.html` (None: `--no-report`, or it could not be written)."""
    stalled: bool = False
    """The budget stopped a command that finished no episode (`budget_stop`)."""


@dataclass(frozen=True)
class PolicyRun:
    """One policy file of a low-level run: its digest and per-map `metrics.MapSummary`s."""

    policy: str | None
    digest: str
    maps: dict[str, MapSummary]

    @property
    def overall(self) -> Pooled:
        """The maps pooled (`metrics.pool`)."""
        from wayfinder_jax.closedloop.metrics import pool

        return pool(self.maps.values())


@dataclass(frozen=True)
class LowLevelResult:
    """A low-level run: per policy file its `PolicyRun` (`per_policy`); with several
    policies, the mean over them (`over_seeds`: map or "overall" -> `intervals.over_seeds`)."""

    per_policy: list[PolicyRun]
    over_seeds: dict | None
    wall_s: float


BudgetStop = tuple[str, bool]
"""Why a query budget stopped the run, and whether it stalled (`budget_stop`)."""


class Reporter:
    """Hears of an evaluation's stages as they happen; each method does nothing here."""

    def policy_started(self, file: str | None, digest: str) -> None: ...

    def policy_done(self, run: PolicyRun) -> None: ...

    def run_started(self, out: Path, label: str, observed: str, ablation: str,
                    episodes_file: Path) -> None: ...

    def map_done(self, result: MapResult) -> None: ...


def fixed_subset(paths, limit: int | None):
    """A fixed random subset of `limit` of the `PathRecords` `paths` (seed 0), in their
    original order."""
    import numpy as np

    if limit is None or limit >= len(paths):
        return paths
    return paths.take(np.sort(np.random.default_rng(0).permutation(len(paths))[:limit]))


def load_split(options: EvalOptions, name: str, preset: str) -> LoadedSplit:
    """One `--map` (a reference name or a `.npz`) and its path set (`--paths`, else the
    committed `--split`) after `--limit`; ValueError when the path set was made for another
    map (content hash) or region."""
    from wayfinder_jax.envs.env import WayFinderEnv
    from wayfinder_jax.paths.committed import load_paths
    from wayfinder_jax.paths.records import PathRecords
    from wayfinder_jax.world.grid import load_grid
    from wayfinder_jax.world.maps import load_map, reference_names

    world = load_map(name)
    if not options.paths and name not in reference_names():
        raise ValueError(f"--map {name} is not a reference map, so it has no committed "
                         f"--split {options.split!r}; make one with `wayfinder paths --map {name} "
                         f"--split test --out SET.npz` and pass --paths SET.npz")
    paths = PathRecords.load(options.paths) if options.paths else load_paths(name, options.split)
    made_for = paths.meta.get("map_sha256")
    if options.paths and made_for != world.sha256():
        raise ValueError(f"--paths {options.paths} was made for map {paths.meta.get('map')!r} "
                         f"(sha256 {str(made_for)[:12]}...), not for --map {name} (sha256 "
                         f"{world.sha256()[:12]}...); pass the map the set was made on")
    paths = fixed_subset(paths, options.limit)
    grid = load_grid(world, preset, region=paths.meta.get("region"),
                     show_progress=not options.quiet)
    try:
        pathset = paths.to_pathset(grid)
    except ValueError as err:
        if not options.paths:
            raise
        raise ValueError(f"--paths {options.paths} does not belong to --map {name}: {err}") from err
    return LoadedSplit(world, paths, grid, WayFinderEnv.make_params(grid, pathset))


def path_set_sha256(options: EvalOptions) -> str | None:
    """The `--paths` set's content hash (`PathRecords.content_sha256`), which a run directory
    pins: another set under the same file name is refused, not mixed in. None for the
    committed splits (fixed by the code and the map, whose hash each episode carries)."""
    from wayfinder_jax.paths.records import PathRecords

    return PathRecords.load(options.paths).content_sha256() if options.paths else None


def outcome_store(options: EvalOptions):
    """The low level's outcome store: `--store`, else `eval/low_level_episodes.jsonl` in the
    cache (the `eval/outcomes.jsonl` of older versions is left unread)."""
    from wayfinder_jax.base.cachedir import cache_dir
    from wayfinder_jax.closedloop.evaluate import STORE_FILE, LowLevelStore

    return LowLevelStore(Path(options.store) if options.store else cache_dir() / STORE_FILE)


def _fly_low_level(options: EvalOptions, policy, split: LoadedSplit,
                   store: LowLevelStore) -> LowLevelFlight:
    """The low level alone on every path of `split`, its episodes reused from and added to
    `store`."""
    from wayfinder_jax.closedloop.evaluate import evaluate_records

    return evaluate_records(policy, split.env_params, split.grid, split.path_records,
                            map_name=split.name, split=options.split, store=store,
                            slots=options.wayfinder.slots)


def run_low_level(options: EvalOptions, reporter: Reporter | None = None) -> LowLevelResult:
    """Fly the low level on each map; with several `--policy` files (seeds), each in turn
    and then their mean over seeds with its interval (`intervals.over_seeds`)."""
    from wayfinder_jax.agent.lowlevel import load_low_level_policy
    from wayfinder_jax.base.intervals import over_seeds
    from wayfinder_jax.closedloop.evaluate import policy_digest

    reporter = reporter or Reporter()
    t0 = time.perf_counter()
    store = outcome_store(options)
    files = options.policies or (None,)
    runs = []
    for file in files:
        policy = load_low_level_policy(options.low_level, file)
        digest = policy_digest(policy)
        reporter.policy_started(file, digest)
        per_map = {}
        for name in options.maps:
            t1 = time.perf_counter()
            split = load_split(options, name, policy.preset)
            t2 = time.perf_counter()
            low = _fly_low_level(options, policy, split, store)
            result = MapResult(split.name, split, low, low.summary(), seconds={
                "load_s": t2 - t1, "low_level_s": time.perf_counter() - t2})
            reporter.map_done(result)
            per_map[split.name] = result.low_level_summary
        runs.append(PolicyRun(file, digest, per_map))
        reporter.policy_done(runs[-1])
    over = None
    if len(runs) > 1:
        over = {name: over_seeds([r.maps[name].success.value for r in runs])
                for name in runs[0].maps}
        over["overall"] = over_seeds([r.overall.success.value for r in runs])
    return LowLevelResult(runs, over, time.perf_counter() - t0)


def run_label(client, high_level: str, low_level: str = "dqn") -> str:
    """The WayFinder row's label: the planner or the model, + the low level unless DQN."""
    label = "planner" if high_level == "planner" else str(client.model)
    return label if low_level == "dqn" else f"{label}+{low_level}"


def low_level_label(low_level: str) -> str:
    """The table label of the low level's own row: "none" for the DQN (the paper's Table I
    layout), else the low level's name."""
    return "none" if low_level == "dqn" else low_level


def default_out(options: EvalOptions, label: str, kind: str = "eval") -> Path:
    """`runs/<kind>/<label>-<observed>-<ablation>-<split>[-ll-failures][-repeats]`."""
    config = options.wayfinder
    slug = re.sub(r"[^A-Za-z0-9.]+", "-", label).strip("-")
    name = f"{slug}-{config.observed}-{config.ablation}-{options.split}"
    if options.subset != "all":
        name += "-ll-failures"
    if not config.reject_repeats:
        name += "-repeats"
    if kind == "ablations":
        name = name.replace(f"-{config.observed}-{config.ablation}-", "-")
    return Path("runs") / kind / name


def run_eval(options: EvalOptions, reporter: Reporter | None = None) -> RunResult | None:
    """WayFinder on every map of `options` into its run directory (resuming what is there).
    As one of several `jax.distributed` processes, each flies its share of the paths and
    process 0 writes the run directory and returns the result; the others return None."""
    from wayfinder_jax.base.distributed import is_writer

    reporter = reporter or Reporter()
    t0 = time.perf_counter()
    run = _open_run(options)
    if run.log is not None:
        reporter.run_started(run.out, run.label, run.observed, options.wayfinder.ablation,
                             run.log.episodes_file)
    per_map, stop = _fly_maps(run, reporter)
    return _finish_run(run, per_map, stop, t0) if is_writer() else None


@dataclass(frozen=True)
class _OpenRun:
    """A WayFinder run with its directory open: what each of its maps flies with. `settings`:
    the closed loop's (`WayFinderConfig.to_json`, what config.json and summary.json hold);
    `flown_split`: the path set the episodes name; `observed`: the map the high level sees."""

    options: EvalOptions
    policy: object
    client: object
    label: str
    out: Path
    log: RunLog | None  # None on a process other than process 0: it writes nothing
    reference: list[EpisodeRecord] | None
    store: LowLevelStore
    settings: dict
    flown_split: str
    observed: str


def _open_run(options: EvalOptions) -> _OpenRun:
    """The policy, the client and the run directory (`RunLog`: its config.json written, or
    checked against the one there, and its finished episodes read to resume; process 0's
    alone when several processes run)."""
    from wayfinder_jax.agent.lowlevel import load_low_level_policy
    from wayfinder_jax.base.distributed import is_writer
    from wayfinder_jax.closedloop.eval_dir import RunLog
    from wayfinder_jax.closedloop.evaluate import policy_digest
    from wayfinder_jax.highlevel.clients import make_client
    from wayfinder_jax.highlevel.recording import client_options

    policy = load_low_level_policy(options.low_level, options.policy)
    client = make_client(options)
    label = run_label(client, options.high_level, options.low_level)
    out = Path(options.out) if options.out else default_out(options, label)
    settings, flown_split = options.wayfinder.to_json(), options.flown_split
    check_processes(options)
    log = None if not is_writer() else RunLog(out, {"split": flown_split, "subset": options.subset,
                       "paths": options.paths, "paths_sha256": path_set_sha256(options),
                       "high_level": options.high_level, "model": client.model,
                       "client_options": client_options(client),
                       "policy": policy_digest(policy), "wayfinder": settings})
    reference = (RunLog.read(Path(options.reference)) if options.reference and log is not None
                 else None)
    return _OpenRun(options, policy, client, label, out, log, reference, outcome_store(options),
                    settings, flown_split, options.wayfinder.effective_observed)


def _fly_maps(run: _OpenRun,
              reporter: Reporter) -> tuple[dict[str, MapResult], BudgetStop | None]:
    """Each map in turn (`_evaluate_map`), its result reported as it ends; a query budget
    is shared by the maps, and its stop (`budget_stop`'s why and stalled) ends the run after
    the map it stopped on."""
    per_map: dict[str, MapResult] = {}
    budget, stop = run.options.max_queries_total, None
    for name in run.options.maps:
        if stop:
            break
        asked_before = run.log.queries_asked if run.log is not None else 0
        result, stop = _evaluate_map(run, name, budget)
        if result is None:  # a process other than process 0: its share flown
            continue
        if budget is not None:
            budget -= run.log.queries_asked - asked_before
        per_map[result.name] = result
        reporter.map_done(result)
    return per_map, stop


def _evaluate_map(run: _OpenRun, name: str,
                  budget: int | None) -> tuple[MapResult | None, BudgetStop | None]:
    """One map: its split, the low level on every path (added to the run directory's
    low-level episodes), WayFinder on the chosen paths not yet done, its summary (and
    figures); with the budget's stop, if it stopped there. A process other than process 0
    flies its share and returns (None, None)."""
    from wayfinder_jax.base.distributed import broadcast_json
    from wayfinder_jax.closedloop.eval_dir import add_low_level
    from wayfinder_jax.closedloop.metrics import summarize_run

    options, log = run.options, run.log
    t1 = time.perf_counter()
    split = load_split(options, name, run.policy.preset)
    t2 = time.perf_counter()
    low = _fly_low_level(options, run.policy, split, run.store)
    t3 = time.perf_counter()
    chosen = [i for i, r in enumerate(low.episodes)
              if options.subset == "all" or not r.success]
    if log is not None:
        add_low_level(run.out, split.name, low.episodes)
        log.keep_map_version(split.name, split.grid.map_sha256, list(split.grid.region.bounds))
    done = log.done_keys(split.name) if log is not None else set()
    todo = broadcast_json([i for i in chosen if low.episodes[i].path not in done])
    stop = _fly_wayfinder(run, split, low, todo, budget) if todo else None
    if log is None:
        return None, None
    reference = (None if run.reference is None else
                 [r for r in run.reference if r.map == split.name])
    summary = summarize_run(log.of_map(split.name), reference=reference,
                            every_path=options.subset == "all")
    if not options.no_figures:
        write_figures(run.out, split, log.of_map(split.name))
    return MapResult(split.name, split, low, low.summary(), summary, len(chosen) - len(todo),
                     {"load_s": t2 - t1, "low_level_s": t3 - t2,
                      "wayfinder_s": time.perf_counter() - t3}), stop


def _fly_wayfinder(run: _OpenRun, split: LoadedSplit, low: LowLevelFlight, todo: list[int],
                   budget: int | None) -> BudgetStop | None:
    """WayFinder on the paths `todo` (positions in the split), each finished episode appended
    to the run directory as it ends; the budget's stop (`budget_stop`) if it stopped."""
    import jax

    from wayfinder_jax.closedloop.driver import (
        Flight,
        LoopAborted,
        QueryBudgetReached,
        run_wayfinder,
    )

    options, log = run.options, run.log
    if jax.process_count() > 1:
        _fly_wayfinder_shared(run, split, low, todo)
        return None
    flight = Flight(world=split.world, indices=todo, low_level=[low.episodes[i] for i in todo],
                    split=run.flown_split, high_level=options.high_level,
                    on_episode=log.append, on_state_map=log.save_state_map,
                    query_budget=budget, show_progress=not options.quiet,
                    label=f"{split.name} {run.label}")
    try:
        run_wayfinder(run.policy, split.env_params, split.grid, split.path_records.take(todo),
                      run.client, options.wayfinder, flight)
    except LoopAborted as err:
        log.append_abandoned(err.abandoned)
        raise LoopAborted(f"{err}\n{len(log.records)} finished episodes are saved in "
                          f"{log.episodes_file}") from err
    except QueryBudgetReached as err:
        log.append_abandoned(err.abandoned)
        return budget_stop(split.name, err, options, log)
    return None


def _fly_wayfinder_shared(run: _OpenRun, split: LoadedSplit, low: LowLevelFlight,
                          todo: list[int]) -> None:
    """`_fly_wayfinder` over several `jax.distributed` processes: each flies its
    `process_block` of `todo`; process 0 appends every episode (in `todo` order) and state
    map once all have ended (a process that dies loses the map's episodes in flight, and
    the same command resumes the run from what process 0 wrote)."""
    import base64

    from wayfinder_jax.base.distributed import gather_json, process_block
    from wayfinder_jax.closedloop.driver import Flight, run_wayfinder
    from wayfinder_jax.closedloop.records import EpisodeRecord

    mine = todo[process_block(len(todo))]
    state_maps: list[tuple[str, str]] = []
    flight = Flight(world=split.world, indices=mine, low_level=[low.episodes[i] for i in mine],
                    split=run.flown_split, high_level=run.options.high_level,
                    on_state_map=lambda sha, png: state_maps.append(
                        (sha, base64.b64encode(png).decode())),
                    show_progress=not run.options.quiet, label=f"{split.name} {run.label}")
    flown = (run_wayfinder(run.policy, split.env_params, split.grid,
                           split.path_records.take(mine), run.client, run.options.wayfinder,
                           flight) if mine else [])
    parts = gather_json({"episodes": [r.to_json() for r in flown], "state_maps": state_maps})
    if run.log is not None:
        for part in parts:
            for record in part["episodes"]:
                run.log.append(EpisodeRecord.from_json(record))
            for sha, png in part["state_maps"]:
                run.log.save_state_map(sha, base64.b64decode(png))


def check_processes(options: EvalOptions) -> None:
    """ValueError for what several `jax.distributed` processes cannot share: a query budget
    (it is counted per round of one loop)."""
    import jax

    if jax.process_count() > 1 and options.max_queries_total is not None:
        raise ValueError(f"--max-queries-total is counted by one process; "
                         f"{jax.process_count()} processes run: leave it out, or run one")


def budget_stop(name: str, err, options: EvalOptions, log) -> BudgetStop:
    """Why a run stopped at its query budget (`QueryBudgetReached` on map `name`), and
    whether the command finished no episode: then a rerun with the same budget would spend
    it on the same episodes and stop at the same place, so it says what budget would not."""
    spent = sum(len(a.queries) for a in err.abandoned)
    head = (f"stopped before {name}'s next round: {err} (--max-queries-total "
            f"{options.max_queries_total}); the {spent} queries of the {len(err.abandoned)} "
            f"episodes in flight are in the accounting, and those episodes are flown again "
            f"from their start")
    if log.appended:
        return (f"{head}; the {len(log.records)} finished episodes are saved in "
                f"{log.episodes_file}, and the same command resumes the run"), False
    enough = err.in_flight * options.wayfinder.max_queries
    return (f"{head}; no episode finished, so the same command would stop here again: "
            f"--max-queries-total {enough} is sure to finish one ({err.in_flight} episodes "
            f"in flight x --max-queries {options.wayfinder.max_queries}; fewer --slots "
            f"need less)"), True


def _finish_run(run: _OpenRun, per_map: dict[str, MapResult], stop: BudgetStop | None,
                t0: float) -> RunResult:
    """The rows and tables of the whole run directory, its summary.json and report."""
    from wayfinder_jax.closedloop.eval_dir import read_low_level, write_summary
    from wayfinder_jax.closedloop.metrics import RunSummary, accounting
    from wayfinder_jax.closedloop.tables import is_low_level, paper_tables, write_tables

    options, log = run.options, run.log
    rows, everything = run_rows(log.records, read_low_level(run.out), run.label,
                                low_level_label(options.low_level), options,
                                own={n: m.summary for n, m in per_map.items()})
    tables = paper_tables(rows, {r.key: log.of_map(r.map) for r in rows if not is_low_level(r)})
    written = write_tables(tables, run.out)
    wall = time.perf_counter() - t0
    stopped, stalled = stop or (None, False)
    summary = RunSummary(run.label, options.low_level, everything, tuple(rows), round(wall, 3),
                         run.settings, accounting(log.records, log.abandoned), stopped)
    written.insert(0, write_summary(run.out, summary))
    report = None if options.no_report else _write_report(run.out)
    return RunResult(run.out, run.label, per_map, summary, tables, written, wall, stopped,
                     report, stalled)


def _write_report(out: Path) -> Path | None:
    """`RUN/report/index.html` (`experiments.report`), or None with a warning when it cannot
    be written: the run itself is complete either way."""
    import warnings

    from wayfinder_jax.experiments.report import write_report

    try:
        return write_report(out)
    except ValueError as err:
        warnings.warn(f"the run's report was not written: {err}", stacklevel=4)
        return None


def run_rows(episodes: list, low_level_episodes: list, label: str,
             low_label: str, options: EvalOptions,
             own: dict | None = None) -> tuple[list, dict]:
    """The table rows (`metrics.SummaryRow`s) and per-map `MapSummary`s of a whole run
    directory: every map with episodes in it (`episodes`: WayFinder's `EpisodeRecord`s;
    `low_level_episodes`: the low level's alone, whose row each map has), whatever maps each
    command named (the run is the union of its episodes). `own`: summaries this command
    computed (kept as they are, e.g. with a `--reference`)."""
    from wayfinder_jax.closedloop.eval_dir import LOW_LEVEL_FILE
    from wayfinder_jax.closedloop.metrics import SummaryRow, summarize_low_level, summarize_run
    from wayfinder_jax.closedloop.tables import map_order

    own = own or {}
    rows, per_map = [], {}
    for name in map_order({r.map for r in episodes} | {r.map for r in low_level_episodes}
                          | set(own)):
        lows = [r for r in low_level_episodes if r.map == name]
        if not lows:
            raise ValueError(f"the run has no low-level outcomes for map {name!r} "
                             f"({LOW_LEVEL_FILE}); rerun its command to add them")
        summary = own.get(name)
        if summary is None:
            summary = summarize_run([r for r in episodes if r.map == name],
                                    every_path=options.subset == "all")
        per_map[name] = summary
        rows += [SummaryRow(low_label, name, None, None,
                            summarize_low_level([r.path for r in lows], [r.success for r in lows])),
                 SummaryRow(label, name, options.wayfinder.effective_observed,
                            options.wayfinder.ablation, summary)]
    return rows, per_map


def write_figures(out: Path, split: LoadedSplit, episodes: list) -> list[Path]:
    """`figures/trajectories_<map>.png` and the state map of one query (a recovered
    episode's first, else the first episode's with an image) of one map."""
    from wayfinder_jax.closedloop.figures import query_image, trajectory_figure
    from wayfinder_jax.world.maps import path_slug

    if not episodes:
        return []
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    slug = path_slug(split.name)
    written = [fig_dir / f"trajectories_{slug}.png"]
    trajectory_figure(split.world, episodes).save(written[0])
    queried = [r for r in episodes if any(q.image_sha256 for q in r.queries)]
    if queried:
        rec = min(queried, key=lambda r: (not (r.success and r.low_level_success is False),
                                          r.index))
        k = next(i for i, q in enumerate(rec.queries) if q.image_sha256)
        written.append(fig_dir / f"state_map_{slug}_episode{rec.index}_query{k}.png")
        written[-1].write_bytes(query_image(split.grid, split.world, rec, k))
    return written
