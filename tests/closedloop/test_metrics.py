"""Closed-loop metrics and paper tables on hand-made records with hand-derived values."""

import csv
import io
import json

import pytest

from wayfinder_jax.closedloop.metrics import summarize_run
from wayfinder_jax.closedloop.tables import paper_tables, write_tables

RUN = {"map": "neighborhood", "split": "test", "backend": "ollama", "model": "gemma3:27b",
       "observed": "partial", "ablation": "I"}


def record(path, success, steps, ll_success, ll_steps, optimal=4, queries=(), **over):
    return {**RUN, "path": path, "index": 0, "optimal": optimal, "success": success,
            "steps": steps, "final_distance": 0.0, "trajectory": [], "events": [],
            "waypoints": [], "low_level_success": ll_success, "low_level_steps": ll_steps,
            "queries": list(queries), **over}


def query(decision, latency, overhead, reason=None, prompt=None, completion=None,
          reask=False):
    return {"decision": decision, "reason": reason, "latency_s": latency,
            "overhead_s": overhead, "prompt_tokens": prompt, "completion_tokens": completion,
            "reask": reask}


def paired_records():
    """A recovered, B failed by both, C kept, D broken, E kept."""
    return [
        record("A", True, 4, False, 16, optimal=2),
        record("B", False, 16, False, 16, optimal=4),
        record("C", True, 5, True, 10, optimal=5),
        record("D", False, 40, True, 13, optimal=13),
        record("E", True, 28, True, 14, optimal=14),
    ]


def dumps(summary):
    return json.dumps(summary, allow_nan=False)


def test_accuracy_recovery_and_buckets():
    s = summarize_run(paired_records())
    assert s["episodes"] == 5
    assert s["success_rate"] == pytest.approx(3 / 5)
    assert s["low_level_success_rate"] == pytest.approx(3 / 5)
    assert (s["recovered"], s["low_level_failures"]) == (1, 2)
    assert s["recovery_rate"] == pytest.approx(1 / 2)
    assert (s["broken"], s["low_level_successes"]) == (1, 3)
    assert s["failed_recovery_rate"] == pytest.approx(1 / 3)
    assert s["buckets"] == {"<=4": {"episodes": 2, "success_rate": 0.5},
                            "5-13": {"episodes": 2, "success_rate": 0.5},
                            ">=14": {"episodes": 1, "success_rate": 1.0}}
    dumps(s)


def test_spl_uses_action_counts():
    s = summarize_run(paired_records())
    # A 2/4, C 5/5, E 14/28; failures count 0.
    assert s["spl"] == pytest.approx((0.5 + 1.0 + 0.5) / 5)
    # Low level: C 5/10, D 13/13, E 14/14.
    assert s["low_level_spl"] == pytest.approx((0.5 + 1.0 + 1.0) / 5)


def test_relative_length_against_low_level():
    s = summarize_run(paired_records())
    # Common successes C (5/10) and E (28/14).
    assert s["relative_path_length"] == pytest.approx((0.5 + 2.0) / 2)
    assert s["relative_path_length_episodes"] == 2
    assert s["reference"] == "low-level"


def test_relative_length_against_reference_records():
    ref = {"backend": "planner", "model": "classical-planner", "observed": "full",
           "ablation": "VIII"}
    reference = [
        record("A", True, 8, True, 8, **ref),
        record("C", False, 20, True, 10, **ref),  # failed in the reference: not common
        record("E", True, 7, True, 14, **ref),
        record("Z", True, 1, True, 1, **ref),  # not in the run: ignored
    ]
    s = summarize_run(paired_records(), reference=reference)
    assert s["relative_path_length"] == pytest.approx((4 / 8 + 28 / 7) / 2)
    assert s["relative_path_length_episodes"] == 2
    assert s["reference"] == "planner/classical-planner/full/VIII"
    with pytest.raises(ValueError, match="twice"):
        summarize_run(paired_records(), reference=reference + reference[:1])


def test_query_counts_percentiles_and_tokens():
    records = [
        record("A", True, 4, False, 16, queries=[
            query("accepted", 1.0, 0.1, prompt=100, completion=10),
            query("rejected", 2.0, 0.2, reason="on an obstacle", prompt=200),
            query("parse_error", 3.0, 0.3, reason="no waypoint", reask=True),
        ]),
        record("B", False, 16, False, 16, queries=[
            query("client_error", None, 0.4, reason="timeout"),
            query("rejected", 4.0, 0.5, reason="on an obstacle", reask=True),
            query("rejected", 5.0, 0.6, reason="out of bounds"),
        ]),
        record("C", True, 4, True, 4),
    ]
    s = summarize_run(records)
    assert (s["queries"], s["reasks"], s["episodes_with_queries"]) == (6, 2, 2)
    assert s["queries_per_episode"] == pytest.approx(2.0)
    assert (s["accepted"], s["parse_failures"], s["client_errors"], s["rejected"]) == (1, 1, 1, 3)
    assert s["rejected_by_reason"] == {"on an obstacle": 2, "out of bounds": 1}
    # Latencies 1..5 (the client error has none): linear percentiles.
    assert s["latency_p50_s"] == pytest.approx(3.0)
    assert s["latency_p95_s"] == pytest.approx(4.8)
    # Overheads 0.1..0.6: p50 at index 2.5, p95 at index 4.75.
    assert s["overhead_p50_s"] == pytest.approx(0.35)
    assert s["overhead_p95_s"] == pytest.approx(0.575)
    assert s["overhead_mean_s"] == pytest.approx(0.35)
    assert (s["prompt_tokens"], s["completion_tokens"]) == (300, 10)
    dumps(s)


def test_undefined_values_are_none():
    empty = summarize_run([])
    assert empty["episodes"] == 0 and empty["queries"] == 0
    for key in ("success_rate", "low_level_success_rate", "recovery_rate",
                "failed_recovery_rate", "relative_path_length", "spl", "low_level_spl",
                "queries_per_episode", "latency_p50_s", "latency_p95_s", "overhead_p50_s",
                "overhead_p95_s", "overhead_mean_s", "prompt_tokens", "completion_tokens"):
        assert empty[key] is None, key
    assert empty["buckets"]["<=4"] == {"episodes": 0, "success_rate": None}
    assert empty["rejected_by_reason"] == {}
    dumps(empty)

    all_kept = summarize_run([record("A", True, 4, True, 4)])
    assert all_kept["recovery_rate"] is None and all_kept["failed_recovery_rate"] == 0.0
    all_lost = summarize_run([record("A", True, 4, False, 16, queries=[
        query("client_error", None, 0.2)])])
    assert all_lost["failed_recovery_rate"] is None and all_lost["recovery_rate"] == 1.0
    assert all_lost["relative_path_length"] is None
    assert all_lost["latency_p50_s"] is None and all_lost["overhead_p50_s"] == 0.2
    assert all_lost["prompt_tokens"] is None
    dumps(all_lost)


def test_rejects_mixed_runs_and_unknown_decisions():
    with pytest.raises(ValueError, match="mix runs"):
        summarize_run([record("A", True, 4, True, 4), record("B", True, 4, True, 4, map="city")])
    with pytest.raises(ValueError, match="unknown query decisions"):
        summarize_run([record("A", True, 4, True, 4, queries=[query("maybe", 1.0, 0.1)])])


def summary(success_rate=None, recovered=0, failures=0, broken=0, successes=0,
            length=None, length_episodes=0, reference="ollama/gemma3:27b/partial/I"):
    return {"success_rate": success_rate, "recovered": recovered,
            "low_level_failures": failures,
            "recovery_rate": recovered / failures if failures else None, "broken": broken,
            "low_level_successes": successes,
            "failed_recovery_rate": broken / successes if successes else None,
            "relative_path_length": length, "relative_path_length_episodes": length_episodes,
            "reference": reference}


def row(label, map_name, observed, ablation, summ):
    return {"label": label, "map": map_name, "observed": observed, "ablation": ablation,
            "summary": summ}


def map_rows():
    return [
        row("gemma3:4b", "alpha", "full", "I", summary(0.5)),
        row("gemma3:4b", "blocks", "full", "I", summary(0.8957, 5964, 10000, 0, 7)),
        row("none", "blocks", None, None, {"success_rate": 0.8371, "episodes": 10}),
        row("none", "city", None, None, {"success_rate": 0.4455, "episodes": 10}),
        row("planner", "city", "full", "I", summary(1.0, 1, 8, 118, 10000)),
        row("planner", "zeta", "full", "IV", summary(0.1)),  # an ablation: not in Table I
    ]


def test_accuracy_table_layout():
    tables = paper_tables(map_rows())
    assert list(tables) == ["table1", "table2", "table3"]
    t1 = tables["table1"]
    assert t1["title"] == "Navigation accuracy, fully observed map"
    assert t1["markdown"] == (
        "**Navigation accuracy, fully observed map**\n\n"
        "_Paper maps: blocks ~ Blocks, city ~ CityEnviron_\n\n"
        "| MLLM model | blocks | city | alpha |\n"
        "|---|---|---|---|\n"
        "| none | 83.71% | 44.55% | - |\n"
        "| gemma3:4b | 89.57% | - | 50.00% |\n"
        "| planner | - | 100.00% | - |\n")
    assert t1["csv"] == ("label,blocks,city,alpha\nnone,0.8371,0.4455,\n"
                         "gemma3:4b,0.8957,,0.5\nplanner,,1.0,\n")


def test_recovery_tables_signs_and_csv():
    tables = paper_tables(map_rows())
    assert tables["table2"]["markdown"].splitlines()[4:] == [
        "| MLLM model | blocks | city | alpha |", "|---|---|---|---|",
        "| gemma3:4b | +59.64% | - | - |", "| planner | - | +12.50% | - |"]
    assert tables["table3"]["markdown"].splitlines()[6:] == [
        "| gemma3:4b | -0.00% | - | - |", "| planner | - | -1.18% | - |"]
    cells = list(csv.reader(io.StringIO(tables["table3"]["csv"])))
    assert cells == [["label", "blocks", "city", "alpha"], ["gemma3:4b", "0.0", "", ""],
                     ["planner", "", "0.0118", ""]]

def test_partial_tables_and_summary_rows():
    summ = summarize_run(paired_records())
    rows = [row("gemma3:27b", "neighborhood", "partial", "I", summ),
            row("none", "neighborhood", None, None, {"success_rate": 0.6, "episodes": 5})]
    tables = paper_tables(rows)
    assert list(tables) == ["table4", "table4_accuracy", "table5"]
    assert "| gemma3:27b | +50.00% |" in tables["table4"]["markdown"]
    assert tables["table4_accuracy"]["csv"] == "label,neighborhood\nnone,0.6\ngemma3:27b,0.6\n"


def test_a_greedy_low_level_row_is_its_own_baseline_row():
    rows = [row("planner+greedy", "m1", "partial", "I", summary(0.7, recovered=1, failures=4)),
            row("greedy", "m1", None, None, {"success_rate": 0.25, "episodes": 4}),
            row("planner", "m1", "partial", "I", summary(0.9, recovered=1, failures=2)),
            row("none", "m1", None, None, {"success_rate": 0.5, "episodes": 4})]
    tables = paper_tables(rows)
    assert tables["table4_accuracy"]["csv"] == (
        "label,m1\nnone,0.5\ngreedy,0.25\nplanner+greedy,0.7\nplanner,0.9\n")
    assert "_greedy: the greedy low level alone_" in tables["table4_accuracy"]["markdown"]
    assert "greedy low level" not in paper_tables(rows[2:])["table4_accuracy"]["markdown"]
    assert tables["table4"]["csv"] == "label,m1\nplanner+greedy,0.25\nplanner,0.5\n"
    configs = [r[0] for r in csv.reader(io.StringIO(tables["table5"]["csv"]))][1:]
    assert len(configs) == 2 and not any(c.endswith(" greedy") for c in configs)


def ep(path, success, steps):
    return {"path": path, "success": success, "steps": steps}


def test_ablation_table_pools_over_maps():
    rows = [
        row("gemma3:4b", "m1", "partial", "I", summary(recovered=1, failures=4)),
        row("gemma3:27b", "m1", "partial", "I", summary(recovered=1, failures=2, length=3.0)),
        row("gemma3:27b", "m2", "partial", "I", summary(recovered=9, failures=10)),
        row("gemma3:27b", "m1", "full", "I", summary(recovered=0, failures=9)),  # Tables I-III
        row("gemma3:27b", "m1", "partial", "IV", summary(recovered=0, failures=4)),
        row("gemma3:27b", "m2", "partial", "IV", summary(recovered=1, failures=1)),
        row("gemma3:27b", "m1", "full", "VIII", summary(recovered=3, failures=4)),
        row("gemma3:12b", "m1", "partial", "II", summary()),
        row("none", "m1", None, None, {"success_rate": 0.5, "episodes": 4}),
    ]
    episodes = {
        ("gemma3:27b", "m1", "partial", "I"): [ep("P1", True, 10), ep("P2", True, 20),
                                               ep("P3", False, 40)],
        ("gemma3:27b", "m2", "partial", "I"): [ep("Q1", True, 8)],
        # P3 is solved only here, so it is not a pair; m1 gives 1.5, 1.5 and m2 0.5
        ("gemma3:27b", "m1", "partial", "IV"): [ep("P1", True, 15), ep("P2", True, 30),
                                                ep("P3", True, 7)],
        ("gemma3:27b", "m2", "partial", "IV"): [ep("Q1", True, 4)],
        ("gemma3:27b", "m1", "full", "VIII"): [ep("P1", True, 9), ep("P2", False, 40)],
    }
    t5 = paper_tables(rows, episodes)["table5"]
    # Pooled (I): 10 of 12 failures (per-map means would give 70%); the summary's own
    # length (3.0, against the low level) is not used. (IV): (1.5 + 1.5 + 0.5) / 3 pairs
    # (per-map means would give 1.00).
    assert t5["markdown"].splitlines()[4:] == [
        "| Configuration | Recovery Rate | Rel. Length |",
        "|---|---|---|",
        "| (I) WayFinder (default settings) | 83.33% | 1.00 |",
        "| (I) gemma3:4b | 25.00% | - |",
        "| (II) Using gemma3:12b | - | - |",
        "| (IV) No Coordinates in Language | 20.00% | 1.17 |",
        "| (VIII) Ground Truth Occupancy Grid | 75.00% | 0.90 |",
    ]
    assert "so (I) is 1.00 by construction; default model gemma3:27b" in t5["markdown"]
    cells = list(csv.reader(io.StringIO(t5["csv"])))
    assert cells[0] == ["configuration", "recovery_rate", "relative_path_length"]
    assert cells[1][0] == "(I) WayFinder (default settings)"
    assert float(cells[1][1]) == pytest.approx(10 / 12, abs=1e-6)
    assert float(cells[1][2]) == 1.0
    assert cells[2][2] == ""
    assert float(cells[4][2]) == pytest.approx(3.5 / 3, abs=1e-6)
    assert "| (IV) No Coordinates in Language | 20.00% | - |" in paper_tables(rows)[
        "table5"]["markdown"]  # without episodes there is no length


def test_ablation_table_lists_configurations_that_do_not_apply():
    rows = [row("planner", "m1", "partial", "I", summary(recovered=1, failures=2))]
    t5 = paper_tables(rows, {("planner", "m1", "partial", "I"): [ep("P1", True, 5)]},
                      {"V": "the planner reads no prompt", "II": "no smaller model"})["table5"]
    assert t5["markdown"].splitlines()[-3:] == [
        "| (I) WayFinder (default settings) | 50.00% | 1.00 |",
        "| (II) Using a smaller model | n/a | n/a |",
        "| (V) No Waypoint History | n/a | n/a |"]
    assert "_(V) n/a: the planner reads no prompt_" in t5["markdown"]
    assert t5["csv"].splitlines()[-1] == "(V) No Waypoint History,n/a,n/a"
    with pytest.raises(ValueError, match="unknown ablations"):
        paper_tables(rows, None, {"IX": "?"})


def test_duplicate_cells_and_empty_input():
    rows = map_rows()
    with pytest.raises(ValueError, match="two rows"):
        paper_tables(rows + rows[:1])
    assert paper_tables([]) == {}
    assert paper_tables([row("none", "m1", None, None, {"success_rate": 0.5})]) == {}


def test_write_tables(tmp_path):
    tables = paper_tables(map_rows())
    written = write_tables(tables, tmp_path / "out")
    assert [p.name for p in written] == ["tables.md", "table1.csv", "table2.csv", "table3.csv"]
    md = written[0].read_text()
    titles = [t["title"] for t in tables.values()]
    assert [md.index(f"**{t}**") for t in titles] == sorted(md.index(f"**{t}**") for t in titles)
    assert written[1].read_text() == tables["table1"]["csv"]
