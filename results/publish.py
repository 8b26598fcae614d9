"""Writes the published figure tables of README.md, BENCHMARKS.md and docs/ from results/.

    python results/publish.py           # rewrite every marked region from the records
    python results/publish.py --check   # exit 1 naming each region that differs (the suite runs it)

A region is the text between `<!-- results: NAME -->` and `<!-- /results -->` in a Markdown
file; NAME is one of `TABLES`, each a function of the results files under this folder. Rates
carry goal-clustered 95% intervals (docs/benchmark.md); over seeds, the mean with Student's t
(3 seeds) or the min-max (2), as docs/protocol.md says.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DOCUMENTS = ("README.md", "BENCHMARKS.md", *sorted(
    str(p.relative_to(ROOT)) for p in (ROOT / "docs").rglob("*.md")))
REGION = re.compile(r"(<!-- results: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /results -->)",
                    re.S)
MAPS = ("neighborhood", "neighborhood-s24", "blocks", "coastline", "city")
MAP_LABELS = {"neighborhood": "neighborhood test", "neighborhood-s24": "seed-24 layout",
              "blocks": "blocks", "coastline": "coastline", "city": "city"}
NH_ONLY = ("issue24-seed0", "issue24-seed1", "issue24-seed2-shipped")
LAYOUTS = ("issue29-layouts-seed0", "issue29-layouts-seed1")


def _load(name: str):
    from wayfinder_jax.experiments.benchmark import read_results

    return read_results(HERE / f"{name}.jsonl.gz")


def _rate(rate, ci) -> str:
    from wayfinder_jax.base.intervals import format_rate

    return format_rate(rate, ci)


def _over_seeds(labels, name: str) -> str:
    from wayfinder_jax.base.intervals import format_rate, over_seeds

    summary = over_seeds([_load(f"{s}-low-level").header["maps"][name]["success_rate"]
                          for s in labels])
    return format_rate(summary["mean"], (summary["lo"], summary["hi"]))


def _points(d: dict) -> str:
    text = f"{100 * d['mean']:+.2f} [{100 * d['lo']:+.2f}, {100 * d['hi']:+.2f}]"
    return f"**{text}**" if d["lo"] > 0 or d["hi"] < 0 else text


def layouts_vs_nh_only() -> str:
    """README: the issue-29 comparison, means over seeds and the paired difference."""
    from wayfinder_jax.experiments.benchmark import compare

    diff = compare([_load(f"{s}-low-level") for s in LAYOUTS],
                   [_load(f"{s}-low-level") for s in NH_ONLY])
    files = compare(_load("issue29-layouts-seed1-low-level"),
                    _load("issue24-seed2-shipped-low-level"))
    shipped = _load("issue29-layouts-seed1-low-level").header["maps"]
    lines = ["| low level | " + " | ".join(MAP_LABELS[m] for m in MAPS) + " |",
             "|---" * (len(MAPS) + 1) + "|",
             "| NH-only, 3 seeds (issue 24; seed 2 ships as the default): mean [t] | "
             + " | ".join(_over_seeds(NH_ONLY, m) for m in MAPS) + " |",
             "| 4 layouts, 2 seeds (issue 29): mean [min-max] | "
             + " | ".join(_over_seeds(LAYOUTS, m) for m in MAPS) + " |",
             "| 4 layouts, seed 1 (`--policy layouts`, the better on validation) "
             "[goal-clustered] | "
             + " | ".join(_rate(shipped[m]["success_rate"], shipped[m]["success_ci95"])
                          for m in MAPS) + " |",
             "| layouts - NH-only, points, paired per path (these seeds averaged; their "
             "spread is not in the interval) [goal-clustered] | "
             + " | ".join(_points(diff[m]) for m in MAPS) + " |",
             "| the two shipped files, `layouts` - default (seed 1 - seed 2), points, paired "
             "[goal-clustered] | " + " | ".join(_points(files[m]) for m in MAPS) + " |"]
    return "\n".join(lines) + "\n"


def _recovery(rows: list[dict]) -> tuple[dict, dict]:
    """Recovery (WayFinder succeeds where the low level failed) and failed recovery (fails
    where the low level succeeded): each {"rate", "ci"} over its subset, goal-clustered."""
    from wayfinder_jax.base.intervals import clustered_ci95
    from wayfinder_jax.paths.records import goal_of_key

    out = []
    for low, won in ((False, True), (True, False)):
        subset = [r for r in rows if r["low_level_success"] is low]
        hits = [r["success"] is won for r in subset]
        goals = [goal_of_key(r["key"]) for r in subset]
        out.append({"rate": sum(hits) / len(hits) if hits else None,
                    "ci": clustered_ci95(hits, goals)})
    return out[0], out[1]


def planner_table() -> str:
    """README: the shipped low level, the greedy baseline and WayFinder + planner per map."""
    low = _load("issue24-seed2-shipped-low-level").header["maps"]
    greedy = _load("greedy-low-level").header["maps"]
    planner = _load("issue24-seed2-shipped-planner")
    lines = ["| map | low level alone | greedy low level | WayFinder + planner | recovery | "
             "failed recovery | queries per episode |", "|---|---|---|---|---|---|---|"]
    groups = planner.by_map()
    for name in (m for m in MAPS if m in groups):
        rows, wf = groups[name], planner.header["maps"][name]
        recovered, lost = _recovery(rows)
        lines.append(f"| {name} | {_rate(low[name]['success_rate'], low[name]['success_ci95'])}"
                     f" | {_rate(greedy[name]['success_rate'], greedy[name]['success_ci95'])}"
                     f" | {_rate(wf['success_rate'], wf['success_ci95'])}"
                     f" | {_rate(recovered['rate'], recovered['ci'])}"
                     f" | {_rate(lost['rate'], lost['ci'])}"
                     f" | {wf['queries'] / wf['episodes']:.2f} |")
    return "\n".join(lines) + "\n"


def planner_on_both() -> str:
    """README: WayFinder + planner on the two shipped low levels, and their paired difference."""
    from wayfinder_jax.experiments.benchmark import compare

    shipped = _load("issue24-seed2-shipped-planner")
    layouts = _load("issue29-layouts-seed1-planner")
    diff = compare(layouts, shipped)
    lines = ["| map | + planner on the default (NH-only seed 2) | + planner on `--policy layouts` "
             "| layouts - default, points, paired [goal-clustered] |", "|---|---|---|---|"]
    for name in (m for m in MAPS if m in diff):
        a, b = layouts.header["maps"][name], shipped.header["maps"][name]
        lines.append(f"| {name} | {_rate(b['success_rate'], b['success_ci95'])} | "
                     f"{_rate(a['success_rate'], a['success_ci95'])} | {_points(diff[name])} |")
    return "\n".join(lines) + "\n"


TABLES = {"layouts-vs-nh-only": layouts_vs_nh_only, "planner": planner_table,
          "planner-on-both": planner_on_both}


def regions(text: str) -> list[re.Match]:
    return list(REGION.finditer(text))


def rewrite(text: str, where: str) -> str:
    """`text` with every region's body regenerated; ValueError naming an unknown region."""
    def fill(m: re.Match) -> str:
        if m["name"] not in TABLES:
            raise ValueError(f"{where}: unknown results region {m['name']!r} "
                             f"(known: {', '.join(TABLES)})")
        return m[1] + TABLES[m["name"]]() + m[4]

    return REGION.sub(fill, text)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="change nothing; exit 1 when a "
                                                             "region differs from its records")
    args = parser.parse_args(argv)
    stale = []
    for doc in DOCUMENTS:
        path = ROOT / doc
        text = path.read_text()
        fresh = rewrite(text, doc)
        if fresh != text:
            stale += [f"{doc}: region {m['name']!r} differs from results/"
                      for m, n in zip(regions(text), regions(fresh), strict=True)
                      if m["body"] != n["body"]]
            if not args.check:
                path.write_text(fresh)
    for line in stale:
        print(line, file=sys.stderr if args.check else sys.stdout)
    return 1 if args.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
