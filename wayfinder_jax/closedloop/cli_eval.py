"""`wayfinder eval`: the low level alone (`--high-level none`) or WayFinder with a
high-level client (planner, ollama, openai, replay), on one or more maps. The low level is
the DQN policy (`--low-level dqn`, default) or the greedy baseline (`--low-level greedy`,
which flies on the `cpu` grid); a greedy run's labels, rows and default directory name say
so, so the two never overwrite or merge into each other.

A WayFinder run lives in a directory (`--out`): `config.json`, `episodes.jsonl` (one line
per finished episode, fsynced; rerunning the same command resumes), `low_level.json` (per
map, the low level's outcome on every path considered), `summary.json`, `tables.md` + one
CSV per table (the paper's Tables I-V layout), and `figures/`. The summary and tables cover
every map in the directory, not only those of the latest command. `wayfinder ablations`
runs the whole Table V suite (and I on both maps) into one directory per configuration.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

from wayfinder_jax.cli_types import (
    http_url,
    non_negative_float,
    positive_int,
    seconds,
    small_count,
)
from wayfinder_jax.closedloop.eval_options import EvalOptions

HIGH_LEVELS = ("none", "planner", "ollama", "openai", "replay")
LOW_LEVELS = ("dqn", "greedy")  # agent.lowlevel.LOW_LEVELS (kept here: no JAX import)
DEFAULT_URLS = {"ollama": "http://127.0.0.1:11434", "openai": "http://127.0.0.1:8000"}
DEFAULT_MODELS = {"ollama": "gemma3:27b", "openai": "google/gemma-3-27b-it"}


def register(sub) -> None:
    p = sub.add_parser("eval", help="evaluate the low-level policy or WayFinder on path splits")
    add_eval_arguments(p)
    p.set_defaults(run=_eval)


def add_eval_arguments(p, *, suite: bool = False) -> None:
    """The arguments of `wayfinder eval` (`suite`: those of `wayfinder ablations`, which
    sets the ablation, the observed map and the run directories itself)."""
    p.add_argument("--map", action="append", required=True,
                   help="map name (repeatable), or 'all' for the four large maps")
    p.add_argument("--split", default="test", choices=["train", "val", "test", "all"])
    p.add_argument("--high-level", default="planner" if suite else "none",
                   choices=HIGH_LEVELS[1:] if suite else HIGH_LEVELS,
                   help="none: the low-level policy alone; planner: the classical baseline; "
                        "ollama / openai: a live model; replay: answers from --recording")
    p.add_argument("--limit", type=positive_int,
                   help="evaluate a fixed random subset of N paths per map")
    p.add_argument("--low-level", default="dqn", choices=LOW_LEVELS,
                   help="dqn: the Q-network policy (--policy); greedy: the memoryless "
                        "greedy baseline (the move that most shortens the distance)")
    p.add_argument("--policy", nargs="+" if not suite else None,
                   help="DQN policy file (default: the shipped one)" + ("" if suite else
                        "; with --high-level none several files (one per seed) are each "
                        "flown and then summarised as a mean with its interval over seeds"))
    p.add_argument("--paths", help="path-set .npz to use instead of the committed split")
    p.add_argument("--store", help="low-level outcome JSONL (default: in the cache dir)")
    p.add_argument("--slots", type=positive_int, default=256, help="episodes run at once")
    if not suite:
        p.add_argument("--json", action="store_true", help="end with one JSON summary line")
    g = p.add_argument_group("WayFinder (any --high-level but none)")
    if not suite:
        g.add_argument("--observed", default="partial", choices=["partial", "full"],
                       help="partial: the ray-traced map; full: the ground-truth grid")
        g.add_argument("--ablation", default="I", help="Table V configuration I..VIII")
    g.add_argument("--subset", default="all", choices=["all", "low-level-failures"],
                   help="low-level-failures: only the paths the low level failed (the "
                        "recovery-rate protocol; reuses stored low-level outcomes)")
    g.add_argument("--model", help="model name (ollama: gemma3:27b; openai: "
                                   "google/gemma-3-27b-it)")
    g.add_argument("--url", type=http_url,
                   help="server base URL (ollama: http://127.0.0.1:11434; openai: "
                        "http://127.0.0.1:8000)")
    g.add_argument("--no-check", action="store_true",
                   help="ollama / openai: skip asking the server for the model before the "
                        "run starts")
    g.add_argument("--api-key-env", default="OPENAI_API_KEY",
                   help="environment variable holding the API key (openai)")
    g.add_argument("--timeout", type=seconds, default=120.0,
                   help="wall-time limit of each query (connect, reply, retries), s")
    g.add_argument("--recording", help="replay: the JSONL store to answer from")
    g.add_argument("--record", metavar="FILE", help="record every exchange to this JSONL store")
    g.add_argument("--retry", default="next-step", choices=["next-step", "reask"],
                   help="after a bad answer: ask again at the next trigger (released) or "
                        "re-ask once at once with the reason (NavGPT style)")
    g.add_argument("--max-queries", type=small_count, default=10, help="queries per episode")
    g.add_argument("--window", type=small_count, default=8, help="stall window N")
    g.add_argument("--epsilon", type=non_negative_float, default=1.0,
                   help="stall threshold, metres")
    g.add_argument("--allow-unknown", action="store_true",
                   help="accept waypoints on unknown cells")
    g.add_argument("--reject-repeats", action=argparse.BooleanOptionalAction, default=True,
                   help="reject a waypoint within 4 m of an earlier one (default; the "
                        "released code had no validator: --no-reject-repeats flies repeats "
                        "again, see docs/tables.md on ablation V)")
    g.add_argument("--query-batch", type=positive_int, default=32,
                   help="answer once this many episodes wait")
    g.add_argument("--max-in-flight", type=positive_int, default=4, help="concurrent client calls")
    if not suite:
        g.add_argument("--reference", metavar="DIR",
                       help="run directory whose episodes are the summary's relative-path-"
                            "length reference (default: the low-level policy on the same "
                            "paths; Table V always uses row I)")
    g.add_argument("--out", metavar="DIR", help="run directory (default runs/eval/<run name>)"
                   if not suite else "suite directory (default runs/ablations/<run name>)")
    g.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    g.add_argument("--quiet", action="store_true", help="no progress bar")


def register_tables(sub) -> None:
    p = sub.add_parser("tables", help="Tables I-V over several WayFinder run directories")
    p.add_argument("runs", nargs="+", metavar="RUN", help="run directories (summary.json)")
    p.add_argument("--out", default="runs/tables", help="where tables.md and the CSVs go")
    p.set_defaults(run=_tables)


SUITE = (("I", "partial"), ("I", "full"), ("II", "partial"), ("III", "partial"),
         ("IV", "partial"), ("V", "partial"), ("VI", "partial"), ("VII", "partial"),
         ("VIII", "full"))
"""The runs of `wayfinder ablations`: Table V's eight configurations, and (I) on the fully
observed map for Tables I-III."""
PROMPT_ABLATIONS = ("IV", "V", "VI", "VII")
NEEDS_EVERY_PATH = {"success_rate": None, "success_rate_ci95": None,
                    "failed_recovery_rate": None, "failed_recovery_rate_ci95": None}
"""Summary values a `--subset low-level-failures` run cannot know (they need every path)."""


def register_ablations(sub) -> None:
    p = sub.add_parser("ablations", help="Tables I-V in one command: configuration I on both "
                                         "maps and the Table V ablations II-VIII, same paths")
    add_eval_arguments(p, suite=True)
    p.add_argument("--model-ii", help="the smaller model of ablation II (e.g. gemma3:4b)")
    p.add_argument("--model-iii", help="the smaller model of ablation III (e.g. gemma3:12b)")
    p.set_defaults(run=_ablations)


def suite_runs(options: EvalOptions) -> tuple[list[tuple[str, str, str | None]],
                                               dict[str, str]]:
    """`(ablation, observed, model)` of every run the suite makes, and the ablations that
    do not apply (-> why)."""
    runs, skipped = [], {}
    for ablation, observed in SUITE:
        model = options.model
        if ablation in ("II", "III"):
            model = options.model_ii if ablation == "II" else options.model_iii
            if options.high_level == "planner":
                skipped[ablation] = "the planner has no model size"
                continue
            if model is None:
                skipped[ablation] = f"no --model-{ablation.lower()} given"
                continue
        if ablation in PROMPT_ABLATIONS and options.high_level == "planner":
            skipped[ablation] = ("the planner reads no prompt or image, so the same as (I)")
            continue
        runs.append((ablation, observed, model))
    return runs, skipped


def _ablations(args) -> int:
    from wayfinder_jax.closedloop.tables import paper_tables, write_tables

    options = EvalOptions.from_args(args)
    runs, skipped = suite_runs(options)
    first = options.replace(ablation="I", observed="partial", reference=None, record=None)
    base = Path(options.out) if options.out else default_out(
        first, run_label(make_client(first), options.high_level, options.low_level),
        "ablations")
    dirs = []
    for ablation, observed, model in runs:
        sub = first.replace(ablation=ablation, observed=observed, model=model,
                            record=options.record, json=False,
                            out=str(base / f"{ablation}-{observed}"))
        print(f"wayfinder ablations: ({ablation}) {observed} map -> {sub.out}")
        rc = _eval_wayfinder(sub)
        if rc:
            return rc
        dirs.append(sub.out)
    tables = paper_tables(merged_rows(dirs), merged_episodes(dirs), skipped)
    written = write_tables(tables, base)
    print("\n".join(t["markdown"] for t in tables.values()))
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


ROW_FIELDS = ("label", "map", "observed", "ablation", "summary")


def summary_rows(run) -> list[dict]:
    """The table rows of a run directory's summary.json; ValueError naming the file when it
    is missing, not JSON, or its rows lack `ROW_FIELDS`."""
    path = Path(run) / "summary.json"
    if not path.is_file():
        raise ValueError(f"{run} holds no summary.json (is it a finished eval run?)")
    try:
        data = json.loads(path.read_text())
    except ValueError as err:
        raise ValueError(f"{path} is not JSON ({err}); rerun the run's command to rewrite "
                         f"it") from err
    rows = data.get("rows") if isinstance(data, dict) else None
    if not isinstance(rows, list) or not all(
            isinstance(r, dict) and all(k in r for k in ROW_FIELDS)
            and isinstance(r["summary"], dict) for r in rows):
        raise ValueError(f"{path}: its rows are not table rows (objects with "
                         f"{', '.join(ROW_FIELDS)}); rerun the run's command to rewrite it")
    return rows


def merged_rows(run_dirs) -> list[dict]:
    """The table rows of several runs; each low-level row ("none", "greedy") of a map is kept
    once."""
    from wayfinder_jax.closedloop.tables import is_low_level

    rows, seen = [], set()
    for run in run_dirs:
        for row in summary_rows(run):
            key = (row["label"], row["map"], row["observed"], row["ablation"])
            if is_low_level(row) and key in seen:
                continue
            seen.add(key)
            rows.append(row)
    return rows


def merged_episodes(run_dirs) -> dict:
    """`row_key` -> episode records of every WayFinder row of the runs (Table V's lengths)."""
    from wayfinder_jax.closedloop.runlog import EPISODES_FILE, load_episodes
    from wayfinder_jax.closedloop.tables import is_low_level, row_key

    episodes = {}
    for run in run_dirs:
        rows = summary_rows(run)
        records = load_episodes(Path(run) / EPISODES_FILE)  # none when no path needed one
        for row in rows:
            if not is_low_level(row):
                episodes[row_key(row)] = [r for r in records if r["map"] == row["map"]]
    return episodes


def _tables(args) -> int:
    from wayfinder_jax.closedloop.tables import paper_tables, write_tables

    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise ValueError(f"--out {args.out} is a file, not a directory")

    tables = paper_tables(merged_rows(args.runs), merged_episodes(args.runs))
    print("\n".join(t["markdown"] for t in tables.values()))
    print("wrote " + ", ".join(str(p) for p in write_tables(tables, Path(args.out))))
    return 0


def fixed_subset(records, limit: int | None):
    """A fixed random subset of `limit` paths (seed 0), in their original order."""
    import numpy as np

    if limit is None or limit >= len(records):
        return records
    return records.take(np.sort(np.random.default_rng(0).permutation(len(records))[:limit]))



def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.2f}%"


def make_client(options: EvalOptions):
    """The high-level client the options name (wrapped for recording with --record)."""
    hl = options.high_level
    if hl == "planner":
        from wayfinder_jax.highlevel.planner import PlannerClient

        client = PlannerClient()
    elif hl == "ollama":
        from wayfinder_jax.highlevel.ollama import OllamaClient

        client = OllamaClient(options.url or DEFAULT_URLS[hl], options.model or DEFAULT_MODELS[hl],
                              timeout_s=options.timeout)
    elif hl == "openai":
        from wayfinder_jax.highlevel.openai_compat import OpenAIClient

        client = OpenAIClient(options.url or DEFAULT_URLS[hl], options.model or DEFAULT_MODELS[hl],
                              api_key_env=options.api_key_env, timeout_s=options.timeout)
    elif hl == "replay":
        from wayfinder_jax.highlevel.recording import ReplayClient

        client = ReplayClient(options.recording, model=options.model)
    else:
        raise ValueError(f"no client for --high-level {hl}")
    if hl in ("ollama", "openai") and not options.no_check:
        _check_server(client, hl)
    if options.record:
        from wayfinder_jax.highlevel.recording import RecordingClient

        client = RecordingClient(client, options.record)
    return client


def _check_server(client, backend: str) -> None:
    """ValueError (one line, before any episode is flown) unless the server answers and
    serves the model with vision."""
    from wayfinder_jax.highlevel.llm import LLMError

    try:
        client.check()
    except LLMError as err:
        raise ValueError(f"the {backend} server is not ready ({type(err).__name__}: {err}); "
                         f"start it, fix --url / --model, or pass --no-check to go on "
                         f"without this check") from err


def _load_split(options: EvalOptions, name: str, preset: str):
    """`(world, records, grid, env_params)` of one `--map` (a reference name or a `.npz`)
    and its path set (`--paths`, else the committed `--split`); ValueError when the path
    set was made for another map (content hash) or region."""
    from wayfinder_jax.env import WayFinderEnv
    from wayfinder_jax.paths.committed import load_paths
    from wayfinder_jax.paths.records import PathRecords
    from wayfinder_jax.world.grid import load_grid
    from wayfinder_jax.world.maps import load_map, reference_names

    world = load_map(name)
    if not options.paths and name not in reference_names():
        raise ValueError(f"--map {name} is not a reference map, so it has no committed "
                         f"--split {options.split!r}; make one with `wayfinder paths --map {name} "
                         f"--split test --out SET.npz` and pass --paths SET.npz")
    records = PathRecords.load(options.paths) if options.paths else load_paths(name, options.split)
    made_for = records.meta.get("map_sha256")
    if options.paths and made_for != world.sha256():
        raise ValueError(f"--paths {options.paths} was made for map {records.meta.get('map')!r} "
                         f"(sha256 {str(made_for)[:12]}...), not for --map {name} (sha256 "
                         f"{world.sha256()[:12]}...); pass the map the set was made on")
    records = fixed_subset(records, options.limit)
    grid = load_grid(world, preset, region=records.meta.get("region"))
    try:
        pathset = records.to_pathset(grid)
    except ValueError as err:
        if not options.paths:
            raise
        raise ValueError(f"--paths {options.paths} does not belong to --map {name}: {err}") from err
    return world, records, grid, WayFinderEnv.make_params(grid, pathset)


def _eval(options) -> int:
    options = EvalOptions.from_args(options)  # everything checked before any work
    if options.high_level == "none":
        return _eval_low_level(options)
    return _eval_wayfinder(options)


def low_level_label(low_level: str) -> str:
    """The table label of the low level's own row: "none" for the DQN (the paper's Table I
    layout), else the low level's name."""
    return "none" if low_level == "dqn" else low_level


def _low_level_tag(low_level: str) -> str:
    """Console text naming a non-default low level ("" for the DQN)."""
    return "" if low_level == "dqn" else f" low-level {low_level}"


def _eval_low_level(options: EvalOptions) -> int:
    """Fly the low level on each map; with several `--policy` files (seeds), each in turn
    and then their mean over seeds with its interval (`intervals.over_seeds`)."""
    from wayfinder_jax.agent.evaluate import OutcomeStore, policy_digest
    from wayfinder_jax.agent.lowlevel import load_low_level_policy
    from wayfinder_jax.cachedir import cache_dir
    from wayfinder_jax.intervals import format_over_seeds, over_seeds

    t0 = time.perf_counter()
    store = OutcomeStore(Path(options.store) if options.store else
                         cache_dir() / "eval" / "outcomes.jsonl")
    files = options.policies or (None,)
    runs = []
    for file in files:
        policy = load_low_level_policy(options.low_level, file)
        digest = policy_digest(policy)
        if len(files) > 1:
            print(f"policy {file} ({digest[:12]}):")
        runs.append({"policy": file, "digest": digest,
                     **_low_level_run(options, policy, store)})
    wall = time.perf_counter() - t0
    line = {k: runs[0][k] for k in ("success_rate", "success_rate_ci95", "episodes",
                                    "buckets", "maps")}
    if len(runs) > 1:
        over = {name: over_seeds([r["maps"][name]["success_rate"] for r in runs])
                for name in runs[0]["maps"]}
        over["overall"] = over_seeds([r["success_rate"] for r in runs])
        for name, summary in over.items():
            print(f"{name}/{options.split} over {len(runs)} policies: success "
                  f"{format_over_seeds(summary)}; per policy "
                  + ", ".join(_pct(r["maps"][name]["success_rate"] if name != "overall"
                                   else r["success_rate"]) for r in runs))
        line = {"success_rate": over["overall"]["mean"],
                "success_rate_ci95": [over["overall"]["lo"], over["overall"]["hi"]],
                "interval": over["overall"]["method"], "over_seeds": over,
                "episodes": runs[0]["episodes"], "per_policy": runs}
    if options.json:
        print(json.dumps({**line, "wall_s": round(wall, 3), "split": options.split,
                          "high_level": "none", "low_level": options.low_level,
                          "label": low_level_label(options.low_level)}, allow_nan=False))
    sys.stdout.flush()
    return 0


def _low_level_run(options: EvalOptions, policy, store) -> dict:
    """One low level on every map of `options`: its per-map results (printed as they come)
    and the pooled success over all maps, each rate with its Wilson interval."""
    from wayfinder_jax.agent.evaluate import evaluate_records, summarize
    from wayfinder_jax.intervals import format_rate

    per_map, everything = {}, []
    for arg in options.maps:
        world, records, grid, env_params = _load_split(options, arg, policy.preset)
        name = world.name
        res = evaluate_records(policy, env_params, grid, records, map_name=name,
                               split=options.split, store=store, slots=options.slots)
        everything += res.pop("outcomes")
        per_map[name] = res
        buckets = ", ".join(f"{b} {format_rate(v['success_rate'], v['success_rate_ci95'])} "
                            f"(n={v['episodes']})" for b, v in res["buckets"].items())
        print(f"{name}/{options.split} high-level none{_low_level_tag(options.low_level)}: "
              f"{res['episodes']} episodes, success "
              f"{format_rate(res['success_rate'], res['success_rate_ci95'])}  [{buckets}]  "
              f"{res['wall_s']:.1f} s ({res['reused']} reused)")
    total = summarize(everything)
    if len(options.maps) > 1:
        print(f"overall: {total['episodes']} episodes, success "
              f"{format_rate(total['success_rate'], total['success_rate_ci95'])}")
    return {**total, "maps": per_map}


def run_label(client, high_level: str, low_level: str = "dqn") -> str:
    """The WayFinder row's label: the planner or the model, + the low level unless DQN."""
    label = "planner" if high_level == "planner" else str(client.model)
    return label if low_level == "dqn" else f"{label}+{low_level}"


def default_out(options: EvalOptions, label: str, kind: str = "eval") -> Path:
    slug = re.sub(r"[^A-Za-z0-9.]+", "-", label).strip("-")
    name = f"{slug}-{options.observed}-{options.ablation}-{options.split}"
    if options.subset != "all":
        name += "-ll-failures"
    if not options.reject_repeats:
        name += "-repeats"
    if kind == "ablations":
        name = name.replace(f"-{options.observed}-{options.ablation}-", "-")
    return Path("runs") / kind / name


def _eval_wayfinder(options: EvalOptions) -> int:
    from wayfinder_jax.agent.evaluate import (
        OutcomeStore,
        evaluate_records,
        path_key,
        policy_digest,
    )
    from wayfinder_jax.agent.lowlevel import load_low_level_policy
    from wayfinder_jax.cachedir import cache_dir
    from wayfinder_jax.closedloop.driver import LoopAborted, WayFinderConfig, run_wayfinder
    from wayfinder_jax.closedloop.metrics import summarize_run
    from wayfinder_jax.closedloop.runlog import RunLog
    from wayfinder_jax.closedloop.tables import is_low_level, paper_tables, row_key, write_tables
    from wayfinder_jax.highlevel.recording import client_options
    from wayfinder_jax.paths.records import grid_meta

    t0 = time.perf_counter()
    maps = options.maps
    policy = load_low_level_policy(options.low_level, options.policy)
    config = WayFinderConfig(observed=options.observed, ablation=options.ablation.upper(),
                             window=options.window, epsilon_m=options.epsilon,
                             max_queries=options.max_queries, retry=options.retry,
                             allow_unknown=options.allow_unknown,
                             reject_repeats=options.reject_repeats, slots=options.slots,
                             query_batch=options.query_batch, max_in_flight=options.max_in_flight)
    client = make_client(options)
    label = run_label(client, options.high_level, options.low_level)
    out = Path(options.out) if options.out else default_out(options, label)
    upgrade_config(out)
    log = RunLog(out, {"split": options.split, "subset": options.subset, "paths": options.paths,
                       "high_level": options.high_level, "model": client.model,
                       "client_options": client_options(client),
                       "policy": policy_digest(policy), "wayfinder": config.to_json()})
    reference = RunLog.read(Path(options.reference)) if options.reference else None
    store = OutcomeStore(Path(options.store) if options.store else
                         cache_dir() / "eval" / "outcomes.jsonl")
    print(f"WayFinder run {out} ({label}, {config.effective_observed} map, ablation "
          f"{config.ablation}); episodes go to {log.episodes_path} as they finish")
    per_map = {}
    for arg in maps:
        world, records, grid, env_params = _load_split(options, arg, policy.preset)
        name = world.name
        low = evaluate_records(policy, env_params, grid, records, map_name=name,
                               split=options.split, store=store, slots=options.slots)
        keys = [path_key(records, i) for i in range(len(records))]
        low_by_key = {o["path"]: o for o in low["outcomes"]}
        add_low_level(out, name, {k: bool(low_by_key[k]["success"]) for k in keys})
        chosen = [i for i, k in enumerate(keys)
                  if options.subset == "all" or not low_by_key[k]["success"]]
        sha256, region = world.sha256(), grid_meta(grid)["region"]
        log.keep_map_version(name, sha256, region)
        done = log.done_keys(name)
        todo = [i for i in chosen if keys[i] not in done]
        if todo:
            def on_episode(rec, todo=todo, name=name, low_by_key=low_by_key, sha256=sha256,
                           region=region):
                ll = low_by_key[rec["path"]]
                rec.update(map=name, map_sha256=sha256, region=region,
                           split=options.split, high_level=options.high_level,
                           low_level=options.low_level,
                           index=int(todo[rec["index"]]), low_level_success=ll["success"],
                           low_level_steps=ll["steps"])
                log.append(rec)

            try:
                run_wayfinder(policy, env_params, grid, records.take(todo), client, config,
                              world=world, on_episode=on_episode,
                              show_progress=not options.quiet, label=f"{name} {label}")
            except LoopAborted as err:
                print(f"wayfinder eval: the high-level client failed: {err}\n"
                      f"{len(log.records)} finished episodes are saved in "
                      f"{log.episodes_path}; run the same command again to resume.",
                      file=sys.stderr)
                return 1
        ref = [r for r in reference if r["map"] == name] if reference is not None else None
        per_map[name] = summarize_run(log.of_map(name), reference=ref)
        if options.subset != "all":  # accuracy and failed recovery need every path
            per_map[name].update(NEEDS_EVERY_PATH)
        _print_map(name, options, label, low, per_map[name], len(chosen) - len(todo))
        if not options.no_figures:
            _figures(out, name, world, grid, log.of_map(name))
    rows, everything = run_rows(log.records, read_low_level(out), label,
                                low_level_label(options.low_level), config, options.subset,
                                own=per_map)
    episodes = {row_key(r): log.of_map(r["map"]) for r in rows if not is_low_level(r)}
    tables = paper_tables(rows, episodes)
    written = write_tables(tables, out)
    wall = time.perf_counter() - t0
    (out / "summary.json").write_text(json.dumps(
        {"label": label, "low_level": options.low_level, "maps": everything,
         "wall_s": round(wall, 3), "config": config.to_json(), "rows": rows}, indent=2,
        allow_nan=False) + "\n")
    print("\n".join(t["markdown"] for t in tables.values()))
    print(f"wrote {out / 'summary.json'}, " + ", ".join(str(p) for p in written))
    if options.json:
        print(json.dumps(_json_line(per_map, wall, options, label), allow_nan=False))
    sys.stdout.flush()
    return 0


LOW_LEVEL_FILE = "low_level.json"
"""Per map, path key -> low-level success of every path a run considered."""


def read_low_level(out: Path) -> dict[str, dict[str, bool]]:
    """Per map, path key -> low-level success ({} without the file); ValueError naming the
    file when it is not that."""
    path = Path(out) / LOW_LEVEL_FILE
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text())
    except ValueError as err:
        raise ValueError(f"{path} is not JSON ({err}); delete it and rerun the command to "
                         f"fly the low level again") from err
    if not isinstance(data, dict) or not all(
            isinstance(v, dict) and all(isinstance(s, bool) for s in v.values())
            for v in data.values()):
        raise ValueError(f"{path} is not a map -> {{path: success}} object; delete it and "
                         f"rerun the command to fly the low level again")
    return data


def add_low_level(out: Path, name: str, outcomes: dict[str, bool]) -> None:
    """Merge one map's low-level outcomes into the run directory's `low_level.json`."""
    merged = read_low_level(out)
    merged[name] = {**merged.get(name, {}), **outcomes}
    tmp = Path(out) / (LOW_LEVEL_FILE + ".tmp")
    tmp.write_text(json.dumps(merged, sort_keys=True) + "\n")
    tmp.replace(Path(out) / LOW_LEVEL_FILE)


def upgrade_config(out: Path) -> None:
    """A run directory written before `--reject-repeats` existed rejected repeats: say so
    in its config.json, so that resuming it with the default is not refused."""
    path = Path(out) / "config.json"
    if path.is_file():
        try:
            stored = json.loads(path.read_text())
        except ValueError:
            return  # RunLog names the file and what to do
        wayfinder = stored.get("wayfinder") if isinstance(stored, dict) else None
        if isinstance(wayfinder, dict) and "reject_repeats" not in wayfinder:
            wayfinder["reject_repeats"] = True
            path.write_text(json.dumps(stored, indent=2, sort_keys=True) + "\n")


def run_rows(records: list[dict], low_level: dict[str, dict[str, bool]], label: str,
             low_label: str, config, subset: str,
             own: dict | None = None) -> tuple[list[dict], dict]:
    """The table rows and per-map summaries of a whole run directory: every map with
    episodes or low-level outcomes in it (the run is the union of its episodes, whatever
    maps each command named). `own`: summaries this command computed (kept as they are,
    e.g. with a `--reference`). The low-level row covers the map's low-level outcomes."""
    from wayfinder_jax.closedloop.metrics import summarize_run
    from wayfinder_jax.closedloop.tables import map_order
    from wayfinder_jax.intervals import ci95

    own = own or {}
    rows, per_map = [], {}
    for name in map_order({r["map"] for r in records} | set(low_level) | set(own)):
        episodes = [r for r in records if r["map"] == name]
        outcomes = low_level.get(name)
        if outcomes is None:  # a directory from before low_level.json: its episodes
            if subset != "all":
                raise ValueError(f"the run has no low-level outcomes for map {name!r} "
                                 f"({LOW_LEVEL_FILE}); rerun its command to add them")
            outcomes = {r["path"]: bool(r["low_level_success"]) for r in episodes}
        summary = own.get(name)
        if summary is None:
            summary = summarize_run(episodes)
            if subset != "all":
                summary.update(NEEDS_EVERY_PATH)
        per_map[name] = summary
        n, wins = len(outcomes), sum(outcomes.values())
        rows += [{"label": low_label, "map": name, "observed": None, "ablation": None,
                  "summary": {"success_rate": wins / n if n else None,
                              "success_rate_ci95": ci95(wins, n), "episodes": n}},
                 {"label": label, "map": name, "observed": config.effective_observed,
                  "ablation": config.ablation, "summary": summary}]
    return rows, per_map


def _print_map(name, options: EvalOptions, label, low, s, reused) -> None:
    from wayfinder_jax.intervals import format_rate

    def rate(key, summary=s):
        return format_rate(summary[key], summary.get(f"{key}_ci95"))

    extra = ""
    if s.get("latency_p50_s") is not None:
        extra = (f", latency p50 {1000 * s['latency_p50_s']:.1f} ms / p95 "
                 f"{1000 * s['latency_p95_s']:.1f} ms")
    alone = "low level" + ("" if options.low_level == "dqn" else f" {options.low_level}")
    print(f"{name}/{options.split} {label}: {s['episodes']} episodes ({reused} resumed), "
          f"success {rate('success_rate')} ({alone} {rate('success_rate', low)}), "
          f"recovery {rate('recovery_rate')}, failed recovery "
          f"{rate('failed_recovery_rate')}, {s['queries_per_episode'] or 0:.2f} "
          f"queries/episode, {s['parse_failures']} parse failures, {s['rejected']} rejected, "
          f"{s['client_errors']} client errors"
          + extra)


def _json_line(per_map: dict, wall: float, options: EvalOptions, label: str) -> dict:
    """The `--json` line: rates pooled over the maps' episodes, each with its Wilson
    interval (`<rate>_ci95`)."""
    from wayfinder_jax.intervals import ci95

    def counts(num: str, den: str) -> tuple[int, int]:
        return (sum(s[num] for s in per_map.values()), sum(s[den] for s in per_map.values()))

    episodes = sum(s["episodes"] for s in per_map.values())
    wins = sum(round(s["success_rate"] * s["episodes"]) for s in per_map.values()
               if s["success_rate"] is not None)
    full = options.subset == "all" and episodes
    rec, broken = counts("recovered", "low_level_failures"), counts("broken",
                                                                   "low_level_successes")
    return {"success_rate": wins / episodes if full else None,
            "success_rate_ci95": ci95(wins, episodes) if full else None,
            "episodes": episodes, "wall_s": round(wall, 3),
            "recovery_rate": rec[0] / rec[1] if rec[1] else None,
            "recovery_rate_ci95": ci95(*rec),
            "failed_recovery_rate": broken[0] / broken[1] if full and broken[1] else None,
            "failed_recovery_rate_ci95": ci95(*broken) if options.subset == "all" else None,
            "high_level": options.high_level, "low_level": options.low_level, "label": label,
            "split": options.split, "subset": options.subset, "maps": per_map}


def _figures(out: Path, name: str, world, grid, episodes: list[dict]) -> None:
    from wayfinder_jax.closedloop.figures import query_image, trajectory_figure
    from wayfinder_jax.world.maps import path_slug

    if not episodes:
        return
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    name = path_slug(name)
    trajectory_figure(world, episodes).save(fig_dir / f"trajectories_{name}.png")
    queried = [r for r in episodes if any(q["image_sha256"] for q in r["queries"])]
    if queried:
        rec = min(queried, key=lambda r: r["index"])
        k = next(i for i, q in enumerate(rec["queries"]) if q["image_sha256"])
        (fig_dir / f"state_map_{name}_episode{rec['index']}_query{k}.png").write_bytes(
            query_image(grid, world, rec, k))
