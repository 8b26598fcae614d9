"""`wayfinder eval`, `tables` and `ablations`: their flags, and what they print.

`eval` flies the low level alone (`--high-level none`, `experiments.evaluation.run_low_level`)
or WayFinder with a high-level client (planner, ollama, openai, replay; `run_eval`) on one
or more maps; `ablations` runs the Table V suite (`experiments.suite.run_ablations`);
`tables` merges run directories' tables. The low level is the DQN policy (`--low-level
dqn`, default) or the greedy baseline (`--low-level greedy`); a greedy run's labels, rows
and default directory name say so. What a run directory holds:
`closedloop.eval_dir`. Every closed-loop flag's default is `WayFinderConfig`'s
(`closedloop.settings`), and its value lands there.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from wayfinder_jax.base.config import LOW_LEVELS
from wayfinder_jax.cli.arg_types import (
    http_url,
    non_negative_float,
    positive_int,
    seconds,
    small_count,
)
from wayfinder_jax.closedloop.settings import DEFAULTS, OBSERVED, RETRY
from wayfinder_jax.experiments.eval_options import EvalOptions
from wayfinder_jax.highlevel.clients import HIGH_LEVELS
from wayfinder_jax.highlevel.llm import API_KEY_ENV, QUERY_TIMEOUT_S


def register(sub) -> None:
    """`wayfinder eval`, `tables` and `ablations`."""
    p = sub.add_parser("eval", help="evaluate the low-level policy or WayFinder on path splits")
    add_eval_arguments(p)
    p.set_defaults(run=_eval)
    _register_tables(sub)
    _register_ablations(sub)


def add_eval_arguments(p, *, suite: bool = False) -> None:
    """The arguments of `wayfinder eval` (`suite`: those of `wayfinder ablations`, which
    sets the ablation, the observed map and the run directories itself): what is flown,
    then WayFinder's group (its configuration, the client, the loop, the outputs)."""
    _add_flown_arguments(p, suite)
    g = p.add_argument_group("WayFinder (any --high-level but none)")
    _add_configuration_arguments(g, suite)
    _add_client_arguments(g)
    _add_loop_arguments(g)
    _add_output_arguments(g, suite)


def _add_flown_arguments(p, suite: bool) -> None:
    """The maps and paths, the high and low level, the outcome store, the slots."""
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
                   help="DQN policy file, or `shipped` (the default) or `layouts` (the "
                        "policy trained on four layouts, issue 29)" + ("" if suite else
                        "; with --high-level none several files (one per seed) are each "
                        "flown and then summarised as a mean with its interval over seeds"))
    p.add_argument("--paths", help="path-set .npz to use instead of the committed split")
    p.add_argument("--store", help="low-level episodes JSONL (default: in the cache dir)")
    p.add_argument("--slots", type=positive_int, default=DEFAULTS.slots,
                   help="episodes run at once")
    if not suite:
        p.add_argument("--json", action="store_true", help="end with one JSON summary line")


def _add_configuration_arguments(g, suite: bool) -> None:
    """The observed map and the Table V ablation (`eval` only: `ablations` sets both),
    and which paths WayFinder flies (`--subset`)."""
    if not suite:
        g.add_argument("--observed", default=DEFAULTS.observed, choices=OBSERVED,
                       help="partial: the ray-traced map; full: the ground-truth grid")
        g.add_argument("--ablation", default=DEFAULTS.ablation,
                       help="Table V configuration I..VIII")
    g.add_argument("--subset", default="all", choices=["all", "low-level-failures"],
                   help="low-level-failures: only the paths the low level failed (the "
                        "recovery-rate protocol; reuses stored low-level outcomes)")


def _add_client_arguments(g) -> None:
    """The high-level client: model, servers, query budget, key, timeout, recordings."""
    g.add_argument("--model", help="model name (ollama: gemma3:27b; openai: "
                                   "google/gemma-3-27b-it)")
    g.add_argument("--url", type=http_url, action="append", dest="urls", metavar="URL",
                   help="server base URL (ollama: http://127.0.0.1:11434; openai: "
                        "http://127.0.0.1:8000); give it several times for several servers "
                        "of the model: each query goes to the least-loaded one, a failing "
                        "one is backed off")
    g.add_argument("--servers", metavar="FILE",
                   help="a file of server URLs, one per line (# comments), added to --url")
    g.add_argument("--max-queries-total", type=positive_int, metavar="N",
                   help="stop cleanly before the round of queries that would take this "
                        "command past N queries (all maps together; exit status 3): the "
                        "finished episodes are saved and the same command resumes, with N "
                        "more; exit status 4 when no episode finished (the same command "
                        "would stop there again: the message says what N would not)")
    g.add_argument("--no-check", action="store_true",
                   help="ollama / openai: skip asking the server for the model before the "
                        "run starts")
    g.add_argument("--api-key-env", default=API_KEY_ENV,
                   help="environment variable holding the API key (openai)")
    g.add_argument("--timeout", type=seconds, default=QUERY_TIMEOUT_S,
                   help="wall-time limit of each query (connect, reply, retries), s")
    g.add_argument("--recording", help="replay: the JSONL store to answer from")
    g.add_argument("--record", metavar="FILE", help="record every exchange to this JSONL store")


def _add_loop_arguments(g) -> None:
    """The closed loop's settings (`WayFinderConfig`'s defaults): retries, query limit,
    stall trigger, waypoint checks, batching."""
    g.add_argument("--retry", default=DEFAULTS.retry, choices=RETRY,
                   help="after a bad answer: ask again at the next trigger (released) or "
                        "re-ask once at once with the reason (NavGPT style)")
    g.add_argument("--max-queries", type=small_count, default=DEFAULTS.max_queries,
                   help="queries per episode")
    g.add_argument("--window", type=small_count, default=DEFAULTS.window, help="stall window N")
    g.add_argument("--epsilon", type=non_negative_float, default=DEFAULTS.epsilon_m,
                   dest="epsilon_m", help="stall threshold, metres")
    g.add_argument("--allow-unknown", action="store_true",
                   help="accept waypoints on unknown cells")
    g.add_argument("--reject-repeats", action=argparse.BooleanOptionalAction,
                   default=DEFAULTS.reject_repeats,
                   help="reject a waypoint within 4 m of an earlier one (default; the "
                        "released code had no validator: --no-reject-repeats flies repeats "
                        "again, see docs/tables.md on ablation V)")
    g.add_argument("--query-batch", type=positive_int, default=DEFAULTS.query_batch,
                   help="answer once this many episodes wait")
    g.add_argument("--max-in-flight", type=positive_int, default=DEFAULTS.max_in_flight,
                   help="concurrent queries per server")


def _add_output_arguments(g, suite: bool) -> None:
    """The run directory and what goes in it, the reference run, the progress bar."""
    if not suite:
        g.add_argument("--reference", metavar="DIR",
                       help="run directory whose episodes are the summary's relative-path-"
                            "length reference (default: the low-level policy on the same "
                            "paths; Table V always uses row I)")
    g.add_argument("--out", metavar="DIR", help="run directory (default runs/eval/<run name>)"
                   if not suite else "suite directory (default runs/ablations/<run name>)")
    g.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    g.add_argument("--no-report", action="store_true",
                   help="skip RUN/report/index.html (`wayfinder report RUN` writes it later)")
    g.add_argument("--quiet", action="store_true", help="no progress bar")


def _register_tables(sub) -> None:
    p = sub.add_parser("tables", help="Tables I-V over several WayFinder run directories")
    p.add_argument("runs", nargs="+", metavar="RUN", help="run directories (summary.json)")
    p.add_argument("--out", default="runs/tables", help="where tables.md and the CSVs go")
    p.set_defaults(run=_tables)


def _register_ablations(sub) -> None:
    p = sub.add_parser("ablations", help="Tables I-V in one command: configuration I on both "
                                         "maps and the Table V ablations II-VIII, same paths")
    add_eval_arguments(p, suite=True)
    p.add_argument("--model-ii", help="the smaller model of ablation II (e.g. gemma3:4b)")
    p.add_argument("--model-iii", help="the smaller model of ablation III (e.g. gemma3:12b)")
    p.set_defaults(run=_ablations)


def _eval(args) -> int:
    from wayfinder_jax.closedloop.driver import LoopAborted
    from wayfinder_jax.experiments.evaluation import run_eval, run_low_level

    options = EvalOptions.from_args(args)  # everything checked before any work
    if options.high_level == "none":
        result = run_low_level(options, _Printer(options))
        if result.over_seeds is not None:
            _print_over_seeds(result, options.split)
        if options.json:
            print(json.dumps(_low_level_json(result, options), allow_nan=False))
        return 0
    try:
        result = run_eval(options, _Printer(options))
    except LoopAborted as err:
        print(f"wayfinder eval: the high-level client failed: {err}; run the same command "
              f"again to resume.", file=sys.stderr)
        return 1
    if result is None:  # one of several processes, not process 0: nothing of its own to print
        print("wayfinder eval: this process flew its share of the paths; process 0 writes "
              "the run directory")
        return 0
    _print_tables(result.tables, result.written)
    _print_servers(result.summary.accounting)
    if result.report is not None:
        print(f"report: {result.report} (open it in a browser; `wayfinder report "
              f"{result.out}` rewrites it)")
    if options.json:
        print(json.dumps(_json_line(result, options), allow_nan=False))
    sys.stdout.flush()
    if result.stopped:
        print(f"wayfinder eval: {result.stopped}.", file=sys.stderr)
        return STALLED_EXIT if result.stalled else BUDGET_EXIT
    return 0


BUDGET_EXIT = 3
"""`wayfinder eval`'s exit status when `--max-queries-total` stopped it (resumable)."""
STALLED_EXIT = 4
"""... and when that stop finished no episode: the same command would stop there again."""


def _print_servers(accounting) -> None:
    """Per server (`metrics.Accounting.per_server`): queries answered, errors, latency
    p50 / p95 (runs with servers only)."""
    for url, s in accounting.per_server.items():
        latency = ("" if s.latency_p50_s is None else
                   f", latency p50 {1000 * s.latency_p50_s:.1f} ms / p95 "
                   f"{1000 * s.latency_p95_s:.1f} ms")
        print(f"server {url}: {s.queries} queries answered, {s.errors} errors{latency}")


def _ablations(args) -> int:
    from wayfinder_jax.experiments.suite import run_ablations

    options = EvalOptions.from_args(args)
    suite = run_ablations(options, _Printer(options))
    _print_tables(suite.tables, suite.written)
    return 0


def _tables(args) -> int:
    from wayfinder_jax.experiments.suite import tables_of_runs

    tables, written = tables_of_runs(args.runs, Path(args.out))
    _print_tables(tables, written)
    return 0


def _print_tables(tables: dict, written: list) -> None:
    print("\n".join(t["markdown"] for t in tables.values()))
    print("wrote " + ", ".join(str(p) for p in written))


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.2f}%"


def _rate(rate) -> str:
    """A `metrics.Rate` with its goal-clustered interval ('-' for None)."""
    from wayfinder_jax.base.intervals import format_rate

    return "-" if rate is None else format_rate(rate.value, rate.ci95)


class _Printer:
    """The console side of an evaluation (`experiments.evaluation.Reporter`)."""

    def __init__(self, options: EvalOptions):
        self.options = options
        self.several_policies = len(options.policies) > 1

    def policy_started(self, file, digest) -> None:
        if self.several_policies:
            print(f"policy {file} ({digest[:12]}):")

    def policy_done(self, run) -> None:
        if len(self.options.maps) > 1:
            overall = run.overall
            print(f"overall: {overall.episodes} episodes, success {_rate(overall.success)}")

    def run_started(self, out, label, observed, ablation, episodes_file) -> None:
        self.label = label
        print(f"WayFinder run {out} ({label}, {observed} map, ablation {ablation}); "
              f"episodes go to {episodes_file} as they finish")

    def map_done(self, result) -> None:
        o, low, s = self.options, result.low_level_summary, result.summary
        tag = "" if o.low_level == "dqn" else f" low-level {o.low_level}"
        if s is None:
            buckets = ", ".join(f"{b} {_rate(v)} (n={v.n})" for b, v in low.buckets.items())
            print(f"{result.name}/{o.split} high-level none{tag}: {low.episodes} episodes, "
                  f"success {_rate(low.success)}  [{buckets}]  "
                  f"{result.low_level.wall_s:.1f} s ({result.low_level.reused} reused)")
            return
        extra = ""
        if s.latency_p50_s is not None:
            extra = (f", latency p50 {1000 * s.latency_p50_s:.1f} ms / p95 "
                     f"{1000 * s.latency_p95_s:.1f} ms")
        print(f"{result.name}/{o.split} {self.label}: {s.episodes} episodes "
              f"({result.resumed} resumed), success {_rate(s.success)} (low level{tag} "
              f"{_rate(low.success)}), recovery {_rate(s.recovery)}, failed "
              f"recovery {_rate(s.failed_recovery)}, {s.queries_per_episode or 0:.2f} "
              f"queries/episode, {s.parse_failures} parse failures, {s.rejected} "
              f"rejected, {s.client_errors} client errors" + extra)


def _print_over_seeds(result, split: str) -> None:
    """Each map's (and the overall) success over several policies, with its interval."""
    from wayfinder_jax.base.intervals import format_over_seeds

    runs = result.per_policy
    for name, summary in result.over_seeds.items():
        print(f"{name}/{split} over {len(runs)} policies: success "
              f"{format_over_seeds(summary)}; per policy "
              + ", ".join(_pct((r.maps[name] if name != "overall" else r.overall)
                               .success.value) for r in runs))


def _low_level_json(result, options: EvalOptions) -> dict:
    """The `--json` line of a low-level run (`metrics.SUMMARY_FORMAT`): the rates pooled over
    the maps and each map's summary; with several policies the success over seeds (its
    `interval` "t" or "min-max", `intervals.over_seeds`) and each policy's line."""
    from wayfinder_jax.closedloop.metrics import SUMMARY_FORMAT
    from wayfinder_jax.experiments.evaluation import low_level_label

    def policy_line(run):
        return {**run.overall.to_json(), "policy": run.policy, "digest": run.digest,
                "maps": {name: s.to_json() for name, s in run.maps.items()}}

    runs = result.per_policy
    line = policy_line(runs[0])
    if result.over_seeds is not None:
        over = result.over_seeds["overall"]
        line = {"success": {"rate": over["mean"], "ci95": [over["lo"], over["hi"]],
                            "interval": over["method"], "seeds": over["n"]},
                "over_seeds": result.over_seeds, "episodes": line["episodes"],
                "per_policy": [policy_line(r) for r in runs]}
    return {"format": SUMMARY_FORMAT, **line, "wall_s": round(result.wall_s, 3),
            "split": options.split, "high_level": "none", "low_level": options.low_level,
            "label": low_level_label(options.low_level)}


def _json_line(result, options: EvalOptions) -> dict:
    """The `--json` line of a WayFinder run (`metrics.SUMMARY_FORMAT`): its rates pooled
    over this command's maps from their counts (`metrics.pool`: goal-clustered intervals
    over every map's goals) and each map's summary as summary.json holds it."""
    from wayfinder_jax.closedloop.metrics import SUMMARY_FORMAT, pool

    per_map = {name: m.summary for name, m in result.maps.items()}
    return {"format": SUMMARY_FORMAT, **pool(per_map.values()).to_json(),
            "wall_s": round(result.wall_s, 3), "high_level": options.high_level,
            "low_level": options.low_level, "label": result.label, "split": options.split,
            "subset": options.subset,
            "maps": {name: s.to_json() for name, s in per_map.items()}}
