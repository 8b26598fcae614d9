"""`wayfinder results`: WayFinder-Bench results files (docs/benchmark.md).

    wayfinder results export --store S.jsonl --policy P --map all --label shipped --out F.jsonl.gz
    wayfinder results export --run runs/planner --map neighborhood --label planner --out F.jsonl.gz
    wayfinder results validate F.jsonl.gz          # every path once, hashes match: its table
    wayfinder results compare A.jsonl.gz --against B1.jsonl.gz B2.jsonl.gz  # A - B per map

A file that fails validation exits 1 with one line per problem.
"""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
import sys
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("results", help="WayFinder-Bench results files: export, validate, "
                                        "compare")
    verbs = p.add_subparsers(dest="verb", required=True)
    e = verbs.add_parser("export", help="write a results file from an outcome store (the low "
                                        "level) or an eval run directory (WayFinder)")
    source = e.add_mutually_exclusive_group(required=True)
    source.add_argument("--store", help="outcome store of `wayfinder eval --high-level none`")
    source.add_argument("--run", dest="run_dir",
                        help="run directory of `wayfinder eval --high-level ...`")
    e.add_argument("--policy", default=None, help="the policy the store's outcomes were "
                                                  "flown with (file, `shipped`, `layouts`)")
    e.add_argument("--low-level", choices=("dqn", "greedy"), default="dqn",
                   help="greedy: the store's outcomes of the greedy baseline (no --policy)")
    e.add_argument("--map", action="append", required=True,
                   help="benchmark map (repeatable), or 'all' for the five")
    e.add_argument("--label", required=True, help="what the file reports, e.g. 'shipped'")
    e.add_argument("--command", dest="flown_by", default="",
                   help="the command that flew the episodes (recorded in the header)")
    e.add_argument("--preset", default="cpu")
    e.add_argument("--out", required=True, help="results file to write (.jsonl.gz)")
    e.set_defaults(run=_export)
    v = verbs.add_parser("validate", help="check a results file against WayFinder-Bench "
                                          "and print its table")
    v.add_argument("file")
    v.set_defaults(run=_validate)
    c = verbs.add_parser("compare", help="paired differences A - B on the same paths, per map "
                                         "(several files a side: seeds, averaged per path)")
    c.add_argument("a", nargs="+", help="results file(s) of A")
    c.add_argument("--against", nargs="+", required=True, metavar="B",
                   help="results file(s) of B")
    c.set_defaults(run=_compare)


def _maps(names: list[str]) -> list[str]:
    from wayfinder_jax.experiments.benchmark import SPLITS

    maps = list(SPLITS) if "all" in names else names
    unknown = [m for m in maps if m not in SPLITS]
    if unknown:
        raise ValueError(f"--map {unknown[0]!r} is not a benchmark map ({', '.join(SPLITS)})")
    return maps


def _commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).parent, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


def _export(args) -> int:
    import hashlib

    from wayfinder_jax.experiments import benchmark as bench

    maps = _maps(args.map)
    policy_sha = None
    if args.store:
        from wayfinder_jax.agent.lowlevel import load_low_level_policy
        from wayfinder_jax.agent.policy import SHIPPED_POLICIES
        from wayfinder_jax.closedloop.evaluate import policy_digest

        if args.low_level == "greedy":
            digest = policy_digest(load_low_level_policy("greedy"))
        else:
            file = Path(SHIPPED_POLICIES.get(args.policy or "shipped", args.policy))
            digest = policy_digest(load_low_level_policy("dqn", str(file)))
            policy_sha = hashlib.sha256(file.read_bytes()).hexdigest()
        rows = [r for m in maps for r in bench.rows_from_store(args.store, m, digest,
                                                               args.preset)]
        high_level, low_level = "none", args.low_level
    else:
        from wayfinder_jax.closedloop.eval_dir import read_config

        rows = [r for m in maps for r in bench.rows_from_run(args.run_dir, m)]
        high_level, low_level = read_config(args.run_dir)["high_level"], "dqn"
    header = {"label": args.label, "high_level": high_level, "low_level": low_level,
              "policy_sha256": policy_sha, "preset": args.preset, "command": args.flown_by,
              "commit": _commit(), "machine": f"{platform.machine()} {os.cpu_count()} cores "
                                              f"{platform.system()}",
              "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d"),
              "maps": {m: {"split": "test", "map_sha256": bench.SPLITS[m].map_sha256,
                           "paths_sha256": bench.SPLITS[m].paths_sha256} for m in maps}}
    out = bench.write_results(Path(args.out), header, rows)
    print(f"{len(rows):,} paths on {len(maps)} maps -> {out}")
    print(bench.format_table(bench.validate(bench.read_results(out))))
    return 0


def _validate(args) -> int:
    from wayfinder_jax.experiments import benchmark as bench

    try:
        table = bench.validate(bench.read_results(args.file))
    except bench.ResultsError as err:
        print(err, file=sys.stderr)
        return 1
    print(f"{args.file}: a valid {bench.BENCHMARK} {bench.VERSION} result")
    print(bench.format_table(table))
    return 0


def _compare(args) -> int:
    from wayfinder_jax.experiments import benchmark as bench

    a = [bench.read_results(f) for f in args.a]
    b = [bench.read_results(f) for f in args.against]
    for side, files in (("A", a), ("B", b)):
        print(f"{side} = " + "; ".join(f"{r.header.get('label')} ({r.source})" for r in files))
    print(bench.format_comparison(bench.compare(a, b)))
    return 0
