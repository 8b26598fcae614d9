"""`experiments.evaluation`'s documented example, run as written: WayFinder with the planner
on four `mini` paths into a run directory, then the low level alone on the same paths."""

from __future__ import annotations

import json
import re
import textwrap
from pathlib import Path

from wayfinder_jax.closedloop.eval_dir import read_summary
from wayfinder_jax.experiments import evaluation


def docstring_example() -> str:
    """The indented block at the head of `experiments.evaluation`'s docstring, as code."""
    block = re.search(r"\n\n((?:    .*\n|\n)+)\n(?=\S)", evaluation.__doc__)[1]
    return textwrap.dedent(block)


def test_the_documented_example_runs(mini_cache_copy, tmp_path, monkeypatch):
    """The block as written, in an empty working directory with a private cache
    (`mini_cache_copy`: the session's `mini` grid and no stored outcomes). Of the 4 paths
    (optimal 2, 2, 3, 3) the low level fails one, -10,-19,270 -> 0,6; WayFinder flies all
    4, asks the planner once on that one and does not recover it."""
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(docstring_example(), namespace)
    result, low = namespace["result"], namespace["low"]
    out = Path("runs/mini-planner")
    assert result.out == out and result.label == "planner" and list(result.maps) == ["mini"]
    mini = result.maps["mini"]
    assert [(r.path, r.optimal, r.success) for r in mini.low_level.episodes] == [
        ("-10,12,0->0,6", 2, True), ("5,-13,180->0,6", 2, True), ("6,-1,270->0,6", 3, True),
        ("-10,-19,270->0,6", 3, False)]
    assert mini.low_level.reused == 0 and mini.resumed == 0 and result.stopped is None
    assert mini.low_level_summary.success.per_goal == ((3, 4),)
    assert mini.summary.episodes == 4 and mini.summary.success.per_goal == ((3, 4),)
    assert mini.summary.recovery.per_goal == ((0, 1),) and mini.summary.queries == 1

    episodes = sorted((json.loads(line) for line in
                       (out / "episodes.jsonl").read_text().splitlines()),
                      key=lambda r: r["index"])
    assert [(r["index"], r["success"], r["low_level_success"], len(r["queries"]))
            for r in episodes] == [(0, True, True, 0), (1, True, True, 0), (2, True, True, 0),
                                   (3, False, False, 1)]
    assert result.written == [out / name for name in ("summary.json", "tables.md", "table4.csv",
                                                      "table4_accuracy.csv", "table5.csv")]
    assert all(path.is_file() for path in result.written)
    assert read_summary(out) == result.summary
    assert [(r.label, r.summary.episodes) for r in result.summary.rows] == [("none", 4),
                                                                           ("planner", 4)]
    assert sorted(p.name for p in (out / "figures").iterdir()) == [
        "state_map_mini_episode3_query0.png", "trajectories_mini.png"]
    assert result.report == tmp_path / out / "report" / "index.html" and result.report.is_file()

    assert low.over_seeds is None and len(low.per_policy) == 1
    assert low.per_policy[0].maps == {"mini": mini.low_level_summary}
