"""Markdown and CSV tables laid out like the paper's Tables I-V.

    tables = paper_tables(rows)
    write_tables(tables, "results/")   # tables.md + one <id>.csv per table

A row is a `metrics.SummaryRow` (label, map, observed, ablation and its `MapSummary`, from
`summarize_run` or, for a low-level-only row, `summarize_low_level`). A low-level row
has observed and ablation None; it is labelled "none" for the DQN (the paper's layout) and
by its low level otherwise ("greedy"). Tables I-IV take the ablation "I" rows of their
observed map, and the low-level rows (first, "none" before the others) are the baseline of
the accuracy tables. Table V takes the partially observed rows of every
ablation plus VIII (ground truth, recorded as observed "full") and pools each
configuration over all maps; its relative length is relative to row I of the default model
on the paths both solved, from the rows' episodes. Markdown shows percentages and "-" for
missing cells; CSV holds plain fractions and empty cells. Every rate carries its
goal-clustered 95% interval (`metrics.Rate.ci95`; Table V's pooled over the maps' goals by
`metrics.pool_rates`): in Markdown as "82.79% [80.46, 84.90]" (points), in CSV as two more
columns `<column>_lo`, `<column>_hi` beside each rate.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

from wayfinder_jax.base.intervals import format_rate
from wayfinder_jax.closedloop.metrics import INTERVAL_NOTE, pool_rates

BASELINE = "none"
"""The label of the DQN low level's own row."""
LOW_LEVEL_NOTES = {"greedy": "greedy: the greedy low level alone"}
PAPER_MAPS = {"neighborhood": "AirSimNH", "blocks": "Blocks", "coastline": "Coastline",
              "city": "CityEnviron"}
ABLATION_LABELS = {
    "I": "WayFinder (default settings)",
    "II": "Using {label}",
    "III": "Using {label}",
    "IV": "No Coordinates in Language",
    "V": "No Waypoint History",
    "VI": "No Visual Component",
    "VII": "No Path History",
    "VIII": "Ground Truth Occupancy Grid",
}
"""Table V's row name of each ablation (`{label}`: the row's model)."""
MODEL_ABLATIONS = ("II", "III")
"""Model changes, named by the row's label."""
MAP_TABLES = (
    # id, title, observed, MapSummary rate, markdown sign, with the baseline row
    ("table1", "Navigation accuracy, fully observed map", "full", "success", "", True),
    ("table2", "Recovery rate, fully observed map", "full", "recovery", "+", False),
    ("table3", "Failed recovery rate, fully observed map", "full", "failed_recovery",
     "-", False),
    ("table4", "Recovery rate, partially observed map", "partial", "recovery", "+",
     False),
    ("table4_accuracy", "Navigation accuracy, partially observed map", "partial",
     "success", "", True),
)


def is_low_level(row) -> bool:
    """A low-level-only row: the DQN's "none" row, or any row with no observed map."""
    return row.label == BASELINE or row.observed is None


def map_order(maps) -> list[str]:
    """The paper's four maps first (in its column order), then the others alphabetically."""
    maps = set(maps)
    return [m for m in PAPER_MAPS if m in maps] + sorted(maps - set(PAPER_MAPS))


def _markdown(title: str, notes: list[str], header: list[str], body: list[list[str]]) -> str:
    lines = [f"**{title}**", ""] + [f"_{note}_" for note in notes] + ([""] if notes else [])
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cells) + " |" for cells in body]
    return "\n".join(lines) + "\n"


def _csv(header: list[str], body: list[list]) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(header)
    writer.writerows([[_plain(v) for v in cells] for cells in body])
    return out.getvalue()


def _plain(value):
    """CSV cell: floats rounded to six decimals, None empty."""
    if value is None:
        return ""
    return round(value, 6) if isinstance(value, float) else value


def _show(value: float | None, fmt: str) -> str:
    return "-" if value is None else fmt.format(value)


def _with_bounds(names: list[str]) -> list[str]:
    """CSV header of rate columns: each name, then its interval's `_lo` and `_hi`."""
    return [col for name in names for col in (name, f"{name}_lo", f"{name}_hi")]


def _cells_with_bounds(cells: list[tuple]) -> list:
    """CSV cells of `(rate, ci)` pairs: rate, lo, hi each (None when unknown)."""
    return [v for rate, ci in cells for v in (rate, *(ci if ci else (None, None)))]


def _value_and_ci(rate) -> tuple:
    """`(value, goal-clustered ci95)` of a `metrics.Rate` (None, None for None)."""
    return (None, None) if rate is None else (rate.value, rate.ci95)


def _unique(rows: list, key) -> dict:
    cells = {}
    for row in rows:
        k = key(row)
        if k in cells:
            raise ValueError(f"two rows for {k}")
        cells[k] = row
    return cells


def _map_table(rows: list, title: str, observed: str, metric: str, sign: str,
               with_baseline: bool) -> dict | None:
    own = [r for r in rows if not is_low_level(r) and r.observed == observed
           and r.ablation == "I"]
    if not own:
        return None
    low = [r for r in rows if is_low_level(r)] if with_baseline else []
    chosen = low + own
    cells = _unique(chosen, lambda r: (r.label, r.map))
    labels = list(dict.fromkeys(r.label for r in chosen))
    low_labels = {r.label for r in low}
    labels.sort(key=lambda label: (label not in low_labels, label != BASELINE))
    maps = map_order(r.map for r in chosen)

    def cell(label, m):
        row = cells.get((label, m))
        return _value_and_ci(None if row is None else getattr(row.summary, metric))

    body = [[label] + [cell(label, m) for m in maps] for label in labels]
    paper = [f"{m} ~ {PAPER_MAPS[m]}" for m in maps if m in PAPER_MAPS]
    notes = ["Paper maps: " + ", ".join(paper)] if paper else []
    notes += [LOW_LEVEL_NOTES[label] for label in labels if label in LOW_LEVEL_NOTES
              and label in low_labels]
    notes.append(INTERVAL_NOTE)
    return {
        "title": title,
        "markdown": _markdown(title, notes, ["MLLM model"] + maps,
                              [[label] + [format_rate(v, ci, sign) for v, ci in vs]
                               for label, *vs in body]),
        "csv": _csv(["label"] + _with_bounds(maps),
                    [[label] + _cells_with_bounds(vs) for label, *vs in body]),
    }


def _length_ratios(records: list, reference: list) -> list[float]:
    """steps / reference steps on the paths both solved (matched by path key), of two runs'
    `EpisodeRecord`s."""
    solved = {r.path: r.steps for r in reference if r.success}
    return [r.steps / solved[r.path] for r in records if r.success and r.path in solved]


def _ablation_configs(chosen: list) -> tuple[list[tuple[str, str]], str]:
    """The `(ablation, label)` configurations of Table V's `chosen` rows in table order
    (the default model's first within an ablation), and the default model's label: the one
    with row I and the most configurations."""
    _unique(chosen, lambda r: (r.ablation, r.label, r.map))
    configs = list(dict.fromkeys((r.ablation, r.label) for r in chosen))
    ablations_of = {label: {a for a, lab in configs if lab == label} for _, label in configs}
    default = max(ablations_of, key=lambda label: ("I" in ablations_of[label],
                                                   len(ablations_of[label])))
    order = list(ABLATION_LABELS)
    configs.sort(key=lambda c: (order.index(c[0]), c[1] != default))
    return configs, default


def _ablation_body(chosen: list, configs: list[tuple[str, str]], default: str,
                   episodes: dict, not_applicable: dict) -> list[list]:
    """Table V's rows, `[name, recovery rate, rel. length, interval]` each, in ablation
    order; the `not_applicable` ablations without rows are "n/a"."""
    base = {r.map: episodes.get(r.key) for r in chosen
            if (r.ablation, r.label) == ("I", default)}
    body = []
    for ablation, label in configs:
        name = ABLATION_LABELS[ablation].format(label=label)
        if label != default and ablation not in MODEL_ABLATIONS:
            name = label if ablation == "I" else f"{name}, {label}"
        own = [r for r in chosen if (r.ablation, r.label) == (ablation, label)]
        recovery = _value_and_ci(pool_rates(r.summary.recovery for r in own))
        ratios = []
        for r in own:
            ref, mine = base.get(r.map), episodes.get(r.key)
            if ref is not None and mine is not None:
                ratios += _length_ratios(mine, ref)
        body.append([f"({ablation}) {name}", recovery[0],
                     sum(ratios) / len(ratios) if ratios else None, recovery[1]])
    for ablation in not_applicable:
        if ablation not in {a for a, _ in configs}:
            name = ABLATION_LABELS[ablation].format(label="a smaller model")
            body.append([f"({ablation}) {name}", "n/a", "n/a", None])
    order = list(ABLATION_LABELS)
    body.sort(key=lambda cells: order.index(cells[0][1:cells[0].index(")")]))
    return body


def _ablation_table(rows: list, episodes: dict | None = None,
                    not_applicable: dict | None = None) -> dict | None:
    """Table V: each configuration pooled over its maps. Rel. length is relative to row I
    of the default model on the paths both solved (row I is 1.00 by construction); it needs
    the rows' `episodes` (`SummaryRow.key` -> records), else "-"."""
    not_applicable = not_applicable or {}
    unknown = set(not_applicable) - set(ABLATION_LABELS)
    if unknown:
        raise ValueError(f"not_applicable names unknown ablations {sorted(unknown)}; "
                         f"expected some of {list(ABLATION_LABELS)}")
    chosen = [r for r in rows if not is_low_level(r) and r.ablation in ABLATION_LABELS
              and (r.observed == "partial" or r.ablation == "VIII")]
    if not chosen:
        return None
    configs, default = _ablation_configs(chosen)
    body = _ablation_body(chosen, configs, default, episodes or {}, not_applicable)
    title = "Ablation: recovery rate and relative path length over all maps"
    notes = [f"Recovery Rate: recovered / low-level failures, pooled over the maps. Rel. "
             f"Length: mean of steps / steps of (I) {default} over the paths both solved, "
             f"pooled over the maps, so (I) is 1.00 by construction; default model {default}"]
    notes += [f"({a}) n/a: {why}" for a, why in not_applicable.items()
              if a not in {c for c, _ in configs}]
    notes.append(INTERVAL_NOTE + ", over the low-level failures of every map pooled")

    def na_or(v, show):
        return v if v == "n/a" else show(v)

    return {
        "title": title,
        "markdown": _markdown(title, notes, ["Configuration", "Recovery Rate", "Rel. Length"], [
            [name, na_or(rate, lambda v, ci=ci: format_rate(v, ci)),
             na_or(length, lambda v: _show(v, "{:.2f}"))] for name, rate, length, ci in body]),
        "csv": _csv(["configuration", *_with_bounds(["recovery_rate"]), "relative_path_length"],
                    [[name, *(_cells_with_bounds([(rate, ci)]) if rate != "n/a"
                              else ["n/a", "", ""]), length]
                     for name, rate, length, ci in body]),
    }


def paper_tables(rows: list, episodes: dict | None = None,
                 not_applicable: dict | None = None) -> dict[str, dict]:
    """Table id -> {"title", "markdown", "csv"}, for the tables that have data rows.

    `rows`: `metrics.SummaryRow`s; `episodes`: `SummaryRow.key` -> episode records, for
    Table V's relative length;
    `not_applicable`: ablation id -> reason, listed in Table V as "n/a".
    """
    tables = {tid: _map_table(rows, *spec) for tid, *spec in MAP_TABLES}
    tables["table5"] = _ablation_table(rows, episodes, not_applicable)
    return {tid: table for tid, table in tables.items() if table is not None}


def write_tables(tables: dict[str, dict], out_dir: str | Path) -> list[Path]:
    """Write `tables.md` (every table in order) and one `<id>.csv` per table."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    md = out_dir / "tables.md"
    md.write_text("\n".join(table["markdown"] for table in tables.values()))
    written = [md]
    for tid, table in tables.items():
        file = out_dir / f"{tid}.csv"
        file.write_text(table["csv"])
        written.append(file)
    return written
