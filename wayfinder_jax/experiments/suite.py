"""`wayfinder ablations` and `wayfinder tables`: several runs of one experiment, and the
paper's Tables I-V over them.

    suite = run_ablations(options)     # (I) on both maps and Table V's II-VIII, same paths
    tables, written = tables_of_runs(["runs/eval/a", "runs/eval/b"], Path("runs/tables"))

Each configuration is an ordinary `experiment.run_eval` run in its own directory under the
suite's; the tables merge the directories' summaries (`eval_dir.merged_rows`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from wayfinder_jax.experiments.eval_options import EvalOptions
from wayfinder_jax.experiments.evaluation import (
    Reporter,
    RunResult,
    default_out,
    run_eval,
    run_label,
)

SUITE = (("I", "partial"), ("I", "full"), ("II", "partial"), ("III", "partial"),
         ("IV", "partial"), ("V", "partial"), ("VI", "partial"), ("VII", "partial"),
         ("VIII", "full"))
"""The runs of `wayfinder ablations`: Table V's eight configurations, and (I) on the fully
observed map for Tables I-III."""
PROMPT_ABLATIONS = ("IV", "V", "VI", "VII")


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


@dataclass(frozen=True)
class SuiteResult:
    """`wayfinder ablations`: its directory, one run per configuration, the merged tables."""

    out: Path
    runs: list[RunResult]
    tables: dict
    written: list[Path]


def run_ablations(options: EvalOptions, reporter: Reporter | None = None) -> SuiteResult:
    """Every configuration of `suite_runs` on the same paths, one run directory each under
    the suite's, then Tables I-V over all of them."""
    from wayfinder_jax.closedloop.eval_dir import merged_episodes, merged_rows
    from wayfinder_jax.closedloop.tables import paper_tables, write_tables
    from wayfinder_jax.highlevel.clients import make_client

    configs, skipped = suite_runs(options)
    first = options.with_settings(ablation="I", observed="partial").replace(
        reference=None, record=None)
    base = Path(options.out) if options.out else default_out(
        first, run_label(make_client(first), options.high_level, options.low_level),
        "ablations")
    runs = []
    for ablation, observed, model in configs:
        sub = first.with_settings(ablation=ablation, observed=observed).replace(
            model=model, record=options.record, json=False,
            out=str(base / f"{ablation}-{observed}"))
        runs.append(run_eval(sub, reporter))
    dirs = [run.out for run in runs]
    tables = paper_tables(merged_rows(dirs), merged_episodes(dirs), skipped)
    return SuiteResult(base, runs, tables, write_tables(tables, base))


def tables_of_runs(run_dirs, out: Path) -> tuple[dict, list[Path]]:
    """Tables I-V over several run directories (`wayfinder tables`), written to `out`."""
    from wayfinder_jax.closedloop.eval_dir import merged_episodes, merged_rows
    from wayfinder_jax.closedloop.tables import paper_tables, write_tables

    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a directory")
    tables = paper_tables(merged_rows(run_dirs), merged_episodes(run_dirs))
    return tables, write_tables(tables, out)
