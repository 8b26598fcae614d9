"""Every rate published in README.md, BENCHMARKS.md and docs/**/*.md comes from a committed
record (issue 40): it sits in a region `results/publish.py` generates, or in a block that
names the committed files it came from, and the test recomputes it from them.

A **rate** is a success, recovery, failed-recovery or accuracy figure written as a
percentage, its interval, or a difference of two rates in points. In the text outside fenced
code blocks, inline code spans and HTML comments, a rate is each number with one or two
decimals (optionally signed) that is

- followed by `%`, or one of a run of such numbers joined by `/`, `-` or `to` that ends in
  `%` (`79.28 / 77.93 / 78.65%`, `81.3-82.4%`);
- a bound of a bracketed interval `[lo, hi]` of such numbers (`[76.94, 80.30]`, `[-2.97,
  +2.07]`), or the number written just before one (`87.66 [85.59, 89.46]`);
- signed with two decimals (`+6.25`, `-0.45`), or with one and followed by `points`
  (`+9.7 points`): a difference of rates in points (a signed `-6.7` alone is a Q-value).

Not rates: integers with `%` (a share: of a map, of the failures, of a roofline, of the
steps; a target such as `>= 85%`), speeds and times (no `%`), fractions (`0.612`, validation
accuracies as the training logs print them), anything in code.

A Markdown file beside a committed script of the same name (`replicas.md`, `replicas.py`) is
that script's output: it must be exactly what the script prints now, from committed files.

A **block** is a run of non-blank lines (a paragraph, a table, a list); an HTML comment line
`<!-- records: ... -->` directly above a table belongs to it, and one as a file's first line
belongs to every block of the file. A block is tied to the committed files it names (in
its text or such a comment; `results/...` and `docs/...` from the repository root, other
names from the page's folder; a table row that names files is tied to those alone):

- a results record `results/NAME.jsonl.gz`; a glob (`results/issue24-seed*-low-level.jsonl.gz`)
  names several seeds;
- an outcome CSV (`path`, then one 0/1 column per policy), or a table CSV that
  `wayfinder tables` wrote beside the Markdown it prints;
- a training run's `metrics.jsonl` (its validation accuracies);
- an analysis script committed beside its output (above), or that output: the numbers it
  prints.

A figure the paper publishes is tied by the words `paper Table N` in its block and checked
against the paper's source (`PAPER`; where that file is absent, outside this project's
sandbox, such a block is taken as the paper's). Every rate of a tied block must be one of the
figures its files give (`figures_of`) to the decimals written; every rate that is not, or
that sits in a block naming no file, is listed as `file:line: figure`.
"""

import csv
import json
import math
import re
import shutil
import subprocess
import sys
from functools import cache
from itertools import combinations
from pathlib import Path

from wayfinder_jax.base.intervals import ci95, clustered_ci95, over_seeds, paired_difference, wilson
from wayfinder_jax.experiments.benchmark import compare, read_results, split_keys
from wayfinder_jax.paths.records import BUCKETS
from wayfinder_jax.paths.records import goal_of_key as goal_of

ROOT = Path(__file__).resolve().parents[2]
NUMBER = r"[+-]?\d{1,3}\.\d{1,2}"
UNSIGNED = r"\d{1,3}\.\d{1,2}"
RUN = re.compile(rf"(?<![\w.]){NUMBER}(?:\s*(?:/|-|to)\s*{UNSIGNED})*\s*%")
INTERVAL = re.compile(
    rf"(?:(?<![\w.])({NUMBER})\s*\*{{0,2}}\s*)?\[\s*({NUMBER})\s*,\s*({NUMBER})\s*\]")
SIGNED = re.compile(r"(?<![\w.\d])[+-]\d{1,3}\.(?:\d{2}(?![\d.])|\d(?=\s*points))")
ONE = re.compile(NUMBER)
REGION = re.compile(r"<!-- results: [\w-]+ -->\n.*?<!-- /results -->", re.S)
VALIDATION = re.compile(r"\.(val_accuracy|val_per_layout\.[\w-]+)")
PAPER = Path("/work/shared/paper/wayfinder-iros2026.tex")
PAPER_CITED = re.compile(r"paper(?:'s)? Tables? [IV]+")
CITED = re.compile(r"(?<![\w./])[\w*{},-][\w./*{},-]*?\.(?:jsonl\.gz|csv|jsonl|py|md)(?![\w.])")


def documents(root: Path) -> list[Path]:
    return [root / "README.md", root / "BENCHMARKS.md", *sorted((root / "docs").rglob("*.md"))]


def _prose(text: str) -> str:
    """`text` with fenced code, inline code, HTML comments and generated regions blanked
    (newlines kept, so line numbers hold)."""
    blank = lambda m: re.sub(r"[^\n]", " ", m[0])  # noqa: E731
    text = REGION.sub(blank, text)
    text = re.sub(r"^```.*?^```", blank, text, flags=re.S | re.M)
    text = re.sub(r"<!--.*?-->", blank, text, flags=re.S)
    return re.sub(r"`[^`\n]*`", blank, text)


def rates(line: str) -> list[str]:
    """The rates of one prose line, as written (module docstring), in order of position."""
    found = {}
    for m in RUN.finditer(line):
        for i, n in enumerate(ONE.finditer(m[0])):
            found[m.start() + n.start()] = n[0] if i == 0 else n[0].lstrip("+-")
    for m in INTERVAL.finditer(line):
        for g in (1, 2, 3):
            if m[g] is not None:
                found[m.start(g)] = m[g]
    for m in SIGNED.finditer(line):
        found[m.start()] = m[0]
    return [found[k] for k in sorted(found)]


def blocks(text: str) -> list[tuple[int, list[str]]]:
    """(first line number, lines) of each run of non-blank lines."""
    out, start, lines = [], None, []
    for number, line in enumerate(text.split("\n"), 1):
        if line.strip():
            start = number if start is None else start
            lines.append(line)
        elif lines:
            out.append((start, lines))
            start, lines = None, []
    if lines:
        out.append((start, lines))
    return out


# -- what a committed file gives --------------------------------------------------------
def _expand(pattern: str, sources: Path) -> list[Path]:
    alternatives = re.fullmatch(r"(.*)\{([^}]*)\}(.*)", pattern)
    if alternatives:
        head, options, tail = alternatives.groups()
        return [p for o in options.split(",") for p in _expand(head + o + tail, sources)]
    return sorted(sources.glob(pattern))


def _rate_figures(hits: list[bool], goals: list[str]) -> list[float]:
    if not hits:
        return []
    k, n = sum(hits), len(hits)
    return [k / n, *clustered_ci95(hits, goals), *ci95(k, n)]


@cache
def _record_figures(path: Path) -> tuple[float, ...]:
    """Per map of a results record: success (also per path-length bucket, `BUCKETS` of
    optimal actions, as `wayfinder maps --stats` prints them), low-level success, recovery
    (success where the low level failed), failed recovery (failure where it succeeded), each
    with its goal-clustered and Wilson intervals."""
    out = []
    for name, rows in _read(path).by_map().items():
        goals = [goal_of(r["key"]) for r in rows]
        out += _rate_figures([bool(r["success"]) for r in rows], goals)
        optimal = split_keys(name)
        for _, low, high in BUCKETS:
            bucket = [r for r in rows if low <= optimal[r["key"]] <= high]
            out += _rate_figures([bool(r["success"]) for r in bucket],
                                 [goal_of(r["key"]) for r in bucket])
        if all(isinstance(r["low_level_success"], bool) for r in rows):
            out += _rate_figures([r["low_level_success"] for r in rows], goals)
            for low, won in ((False, True), (True, False)):
                subset = [r for r in rows if r["low_level_success"] is low]
                out += _rate_figures([r["success"] is won for r in subset],
                                     [goal_of(r["key"]) for r in subset])
    return tuple(out)


def _outcome_columns(path: Path) -> tuple[list[list[int]], list[str]]:
    """An outcome CSV's 0/1 columns (one per policy) and its paths' goals."""
    with path.open(newline="") as f:
        rows = list(csv.reader(f))[1:]
    columns = [[int(r[i]) for r in rows] for i in range(1, len(rows[0]))]
    return columns, [goal_of(r[0]) for r in rows]


def _over_outcome_files(paths: list[Path]) -> list[float]:
    """Outcome CSVs of the same policies on several sets: the mean over the sets of each
    policy's rate, of each pair's difference and of each policy minus the others' mean."""
    per_set = []
    for p in paths:
        columns, _ = _outcome_columns(p)
        rates_ = [sum(c) / len(c) for c in columns]
        pairs = [x - y for x, y in combinations(rates_, 2)]
        rest = [r - (sum(rates_) - r) / (len(rates_) - 1) for r in rates_]
        per_set.append(rates_ + pairs + [-d for d in pairs] + rest)
    width = min(len(s) for s in per_set)
    return [sum(s[i] for s in per_set) / len(per_set) for i in range(width)]


@cache
def _csv_figures(path: Path) -> list[float]:
    """A table CSV (`label,<column>,<column>_lo,<column>_hi,...`): every number in it. An
    outcome CSV (`path` then 0/1 per policy): each policy's rate with its Wilson interval,
    each policy minus the mean of the others and each pair both ways (`_paired`)."""
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if rows[0][0] != "path":  # a table of rates (`wayfinder tables`): its cells, either sign
        cells = [float(c) for r in rows[1:] for c in r[1:] if re.fullmatch(r"-?[\d.]+", c)]
        return cells + [-c for c in cells]
    columns, goals = _outcome_columns(path)
    out = []
    for col in columns:
        out += [sum(col) / len(col), *wilson(sum(col), len(col)), *wilson(sum(col), len(col), 1.96)]
    for i, col in enumerate(columns):  # one policy against the mean of the others
        rest = [c for j, c in enumerate(columns) if j != i]
        out += _paired(col, [sum(v) / len(rest) for v in zip(*rest, strict=True)], goals)
    for a, b in combinations(columns, 2):
        out += _paired(a, b, goals) + _paired(b, a, goals)
    return out


def _paired(x: list[float], y: list[float], goals: list[str]) -> list[float]:
    """x - y over the same paths: the mean, its normal interval on the per-path differences
    (docs/training/issue38/paired.py) and its goal-clustered one."""
    d = [p - q for p, q in zip(x, y, strict=True)]
    m = sum(d) / len(d)
    h = 1.96 * math.sqrt(sum((v - m) ** 2 for v in d) / (len(d) - 1) / len(d))
    paired = paired_difference(x, y, goals)
    return [m, m - h, m + h, paired["lo"], paired["hi"]]


def _metrics_figures(path: Path) -> list[float]:
    """Every validation accuracy a training run logged (`val_accuracy`, per layout
    `val_per_layout`) and its Wilson interval over the 450 or 900 paths it is a whole count
    of."""
    out = []

    def walk(key, value):
        if isinstance(value, dict):
            for k, v in value.items():
                walk(f"{key}.{k}", v)
        elif (isinstance(value, (int, float)) and not isinstance(value, bool)
              and 0 <= value <= 1 and VALIDATION.fullmatch(key)):
            out.append(float(value))
            for n in (450, 900):
                if abs(value * n - round(value * n)) < 1e-6:
                    out.extend(wilson(round(value * n), n))

    for line in path.read_text().splitlines():
        if line.strip():
            walk("", json.loads(line))
    return out


@cache
def printed_by(script: Path) -> str:
    """What a committed analysis script prints (run from the repository root)."""
    done = subprocess.run([sys.executable, str(script)], cwd=ROOT, capture_output=True,
                          text=True, timeout=120, check=True)
    return done.stdout


def _script_figures(script: Path) -> list[float]:
    """Every decimal number a script prints, read as points (a percentage)."""
    return [float(x) / 100 for x in re.findall(r"[+-]?\d+\.\d+", printed_by(script))]


def _paper_figures() -> list[float] | None:
    """Every decimal number of the paper's source, as a fraction (None without the file)."""
    if not PAPER.exists():
        return None
    return [float(x) / 100 for x in re.findall(r"\d+\.\d+", PAPER.read_text())]


@cache
def _success_in(path: Path, name: str) -> float:
    rows = _read(path).by_map()[name]
    return sum(r["success"] for r in rows) / len(rows)


@cache
def _read(path: Path):
    return read_results(path)


@cache
def _maps(path: Path) -> frozenset:
    return frozenset(_read(path).by_map())


@cache
def _compared(a: tuple[Path, ...], b: tuple[Path, ...]) -> tuple[float, ...]:
    """`benchmark.compare` of two sides of records, both ways: mean, lo, hi per map."""
    out = []
    for d in compare([_read(p) for p in a], [_read(p) for p in b]).values():
        out += [d["mean"], d["lo"], d["hi"], -d["mean"], -d["hi"], -d["lo"]]
    return tuple(out)


def figures_of(cited: list[str], sources: Path) -> list[float]:
    return list(_figures_of(tuple(cited), sources))


@cache
def _figures_of(cited: tuple[str, ...], sources: Path) -> tuple[float, ...]:
    """Every figure (a fraction; differences signed) the cited files give. Each cited name is
    a side: a record, a CSV, a metrics file, or a glob of records (seeds). A side of several
    records adds its per-map mean over seeds with its interval (`over_seeds`); a side adds
    the difference of its rates between two maps (per record and of the means); every pair
    of record sides of two citations (a glob's seeds also one by one) adds their paired
    differences (`benchmark.compare`), both ways."""
    out, sides = [], []
    for name in cited:
        paths = _expand(name, sources)
        assert paths, f"{name} names no committed file"
        records = [p for p in paths if p.name.endswith(".jsonl.gz")]
        outcomes = [p for p in paths if p.suffix == ".csv" and p.read_text().startswith("path,")]
        if len(outcomes) > 1:
            out += _over_outcome_files(outcomes)
        for p in paths:
            if p in records:
                out += _record_figures(p)
            elif p.suffix == ".csv":
                out += _csv_figures(p)
            elif p.suffix in (".py", ".md"):
                out += _script_figures(p.with_suffix(".py"))
            else:
                out += _metrics_figures(p)
        if records:
            sides += [(name, tuple(records))] + ([(name, (p,)) for p in records]
                                                 if len(records) > 1 else [])
            shared = sorted(frozenset.intersection(*[_maps(p) for p in records]))
            rates_ = {m: [_success_in(p, m) for p in records] for m in shared}
            for m in shared if len(records) > 1 else ():
                s = over_seeds(rates_[m])
                out += [s["mean"], s["lo"], s["hi"]]
            for a, b in combinations(shared, 2):  # one map against another, per seed and mean
                for x, y in ((a, b), (b, a)):
                    out += [p - q for p, q in zip(rates_[x], rates_[y], strict=True)]
                    out.append(sum(rates_[x]) / len(records) - sum(rates_[y]) / len(records))
    for (cite_a, a), (cite_b, b) in combinations(sides, 2):
        if cite_a != cite_b and frozenset.intersection(*[_maps(p) for p in a + b]):
            out += _compared(a, b)
    return tuple(out)


def _matches(written: str, value: float) -> bool:
    decimals = len(written.split(".")[1])
    return abs(float(written) - 100 * value) <= 0.5 * 10 ** -decimals + 1e-9


def _sources(names: list[str], here: Path, sources: Path) -> list[str]:
    """The names that are committed source files, repository-relative: `results/...` and
    `docs/...` as written (ValueError when one names nothing), others relative to the citing
    file's folder `here` when they name something there; a `.py` or `.md` only as a script
    and its output committed side by side (no other script is run)."""
    out = []
    for name in names:
        if name.startswith(("results/", "docs/")):
            if not _expand(name, sources):
                raise ValueError(f"{name} names no committed file")
        elif _expand(str(here / name), sources):
            name = str(here / name)
        else:
            continue
        script, output = ((sources / name).with_suffix(s) for s in (".py", ".md"))
        if not name.endswith((".md", ".py")) or (script.exists() and output.exists()):
            out.append(name)
    return out


def unrecorded(root: Path, sources: Path = ROOT) -> list[str]:
    """`file:line: figure` for every rate under `root` that is neither generated nor given by
    the files its block names (paths resolved under `sources`)."""
    problems = []
    for doc in documents(root):
        raw = doc.read_text()
        script = sources / doc.relative_to(root).with_suffix(".py")
        if script.exists():  # a script's output, committed beside it: all of it must match
            if raw != printed_by(script):
                problems.append(f"{doc.relative_to(root)}: differs from what "
                                f"{script.relative_to(sources)} prints")
            continue
        prose = _prose(raw).split("\n")
        raw_lines = raw.split("\n")
        here = doc.parent.relative_to(root)
        whole = (_sources(CITED.findall(raw_lines[0]), here, sources)
                 if raw_lines[0].startswith("<!-- records:") else [])
        for start, lines in blocks(raw):
            text = "\n".join(lines)
            found = [(n, r) for n in range(start, start + len(lines)) for r in rates(prose[n - 1])]
            if not found:
                continue
            cited = sorted(set(_sources(CITED.findall(text), here, sources)) | set(whole))
            known = figures_of(cited, sources) if cited else []
            if PAPER_CITED.search(text):
                paper = _paper_figures()
                if paper is None:
                    continue
                known += paper
                cited.append("the paper")
            rows = {}  # a table row that names files of its own is held to those alone
            for n, _ in found:
                own = _sources(CITED.findall(raw_lines[n - 1]), here, sources)
                if raw_lines[n - 1].startswith("|") and own and n not in rows:
                    paper = PAPER_CITED.search(raw_lines[n - 1]) and _paper_figures()
                    rows[n] = figures_of(own, sources) + (paper or [])
            for n, r in found:
                if not any(_matches(r, v) for v in rows.get(n, known)):
                    why = "" if cited else " (its block names no committed record)"
                    problems.append(f"{doc.relative_to(root)}:{n}: {r}{why}")
    return problems


# -- the tests --------------------------------------------------------------------------
def test_what_counts_as_a_rate():
    line = ("seed 2 79.28 / 77.93 / 78.65% (+6.25 points), mean **78.62% [76.94, 80.30]**, "
            "NH 87.66 [85.59, 89.46] vs 78.65%, 81.3-82.4%; 47% of failures, 18.9 s, "
            "0.612, 1,256 env steps/s, gamma 0.95, [-2.97, +2.07], Q -6.7, +9.7 points")
    assert rates(line) == ["79.28", "77.93", "78.65", "+6.25", "78.62", "76.94", "80.30",
                           "87.66", "85.59", "89.46", "78.65", "81.3", "82.4", "-2.97", "+2.07",
                           "+9.7"]
    assert _prose("a `82.79%` b\n```\n1.5%\n```\n<!-- 3.5% -->") == "a " + " " * 8 + " b\n" \
        + " " * 3 + "\n" + " " * 4 + "\n" + " " * 3 + "\n" + " " * 13


def test_a_cited_record_gives_its_figures():
    # the shipped policy's neighborhood test rate is 873 of 1,110 = 78.65%, its paired
    # difference from the 2026-12-14 policy (919 of 1,110) is -46/1,110 = -4.14 points
    shipped = ["results/issue24-seed2-shipped-low-level.jsonl.gz"]
    assert any(_matches("78.65", v) for v in figures_of(shipped, ROOT))
    assert not any(_matches("78.66", v) for v in figures_of(shipped, ROOT))
    pair = shipped + ["results/policy-2026-12-14-low-level.jsonl.gz"]
    assert any(_matches("-4.14", v) for v in figures_of(pair, ROOT))
    seeds = ["results/issue24-seed*-low-level.jsonl.gz"]  # mean of 3 seeds, t interval
    assert any(_matches("78.62", v) for v in figures_of(seeds, ROOT))
    assert any(_matches("76.94", v) for v in figures_of(seeds, ROOT))


def test_every_published_rate_has_a_record():
    missing = unrecorded(ROOT)
    assert not missing, f"{len(missing)} rates without a record:\n" + "\n".join(missing)


def test_a_figure_edited_by_hand_is_caught(tmp_path):
    for doc in documents(ROOT):
        target = tmp_path / doc.relative_to(ROOT)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(doc, target)
    assert unrecorded(tmp_path) == unrecorded(ROOT)
    bench = tmp_path / "BENCHMARKS.md"
    lines = bench.read_text().split("\n")
    number, line = next((i, s) for i, s in enumerate(lines, 1)
                        if "results/" in s and rates(_prose(s)))
    figure = rates(_prose(line))[0]
    edited = f"{float(figure) + 0.37:.2f}"  # no record gives it (checked by the assert)
    lines[number - 1] = line.replace(figure, edited, 1)
    lines.append("\nA new sentence with an unsourced 12.34% in it.")
    bench.write_text("\n".join(lines))
    output = tmp_path / "docs/training/issue38/replicas.md"  # a script's committed output
    output.write_text(output.read_text().replace("82.07%", "82.08%", 1))
    assert set(unrecorded(tmp_path)) - set(unrecorded(ROOT)) == {
        f"BENCHMARKS.md:{number}: {edited}",
        f"BENCHMARKS.md:{len(lines) + 1}: 12.34 (its block names no committed record)",
        "docs/training/issue38/replicas.md: differs from what "
        "docs/training/issue38/replicas.py prints"}
