"""Closed-loop metrics and paper tables on hand-made records with hand-derived values."""

import csv
import io
import json
from types import SimpleNamespace

import pytest
from episode_factory import query, record

from wayfinder_jax.closedloop.metrics import (
    INTERVAL_NOTE,
    SUMMARY_FORMAT,
    Accounting,
    MapSummary,
    QueryCost,
    Rate,
    RunSummary,
    ServerCost,
    SummaryRow,
    accounting,
    pool,
    summarize_low_level,
    summarize_run,
)
from wayfinder_jax.closedloop.tables import paper_tables, write_tables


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
    assert s.episodes == 5 and s.goals == 1  # the factory's records share goal (5, 5)
    assert s.success.value == pytest.approx(3 / 5)
    assert s.low_level_success.value == pytest.approx(3 / 5)
    assert (s.recovery.count, s.recovery.n) == (1, 2)
    assert s.recovery.value == pytest.approx(1 / 2)
    assert (s.failed_recovery.count, s.failed_recovery.n) == (1, 3)
    assert s.failed_recovery.value == pytest.approx(1 / 3)
    # One goal: no between-goal variance, so the clustered interval is Wilson's at n.
    # Wilson by hand: 1 of 2 -> [0.5 - 0.40547, 0.5 + 0.40547]; 1 of 3 -> 0.42691 -+ 0.36543
    assert s.recovery.ci95 == pytest.approx([0.094531, 0.905469], abs=1e-6)
    assert s.recovery.wilson_ci95 == pytest.approx([0.094531, 0.905469], abs=1e-6)
    assert s.failed_recovery.ci95 == pytest.approx([0.061490, 0.792340], abs=1e-5)
    # Wilson by hand (z = 1.96): 1 of 2 -> 0.5 -+ 0.40547; 1 of 1 -> lo 0.60327 - 0.39672
    half = pytest.approx([0.094531, 0.905469], abs=1e-6)
    assert {b: (r.n, r.value) for b, r in s.buckets.items()} == {
        "<=4": (2, 0.5), "5-13": (2, 0.5), ">=14": (1, 1.0)}
    assert s.buckets["<=4"].ci95 == half and s.buckets["5-13"].ci95 == half
    assert s.buckets[">=14"].ci95 == pytest.approx([0.206549, 1.0], abs=1e-6)
    dumps(s.to_json())


def test_goal_clustered_interval_by_hand_in_the_tables_and_the_json_line():
    """Three goals: A 3 of 4 paths reached, B 0 of 3, C 3 of 3; n = 10, p = 0.6.
    Residuals per goal (successes - p x paths): A 3 - 2.4 = 0.6, B -1.8, C 1.2; squares sum
    to 5.04. Cluster-robust variance: G / (G - 1) x 5.04 / n^2 = 1.5 x 0.0504 = 0.0756;
    binomial p (1 - p) / n = 0.024; design effect 3.15, effective n = 10 / 3.15 = 3.1746.
    Wilson at p = 0.6, n = 3.1746 (z^2 = 3.8415, z^2 / n = 1.2101): centre (0.6 + 0.60503)
    / 2.2101 = 0.54524, half 1.96 / 2.2101 x sqrt(0.0756 + 0.095293) = 0.36661 ->
    [0.17864, 0.91186]; Wilson over the 10 episodes as if independent: [0.31267, 0.83182]."""
    from wayfinder_jax.cli.eval import _json_line

    outcomes = {(1, 1): [True, True, True, False], (2, 2): [False] * 3, (3, 3): [True] * 3}
    records = [record(f"0,0,{k}->{gx},{gy}", hit, 4, False, 16, goal=[gx, gy])
               for (gx, gy), hits in outcomes.items() for k, hit in enumerate(hits)]
    s = summarize_run(records)
    assert (s.success.count, s.success.n, s.goals) == (6, 10, 3)
    assert s.success.ci95 == pytest.approx([0.17864, 0.91186], abs=1e-5)
    assert s.success.wilson_ci95 == pytest.approx([0.31267, 0.83182], abs=1e-5)
    table = paper_tables([row("planner", "m1", "partial", "I", s)])["table4_accuracy"]
    assert "| planner | 60.00% [17.86, 91.19] |" in table["markdown"]
    assert table["csv"].splitlines()[1] == "planner,0.6,0.178637,0.911858"
    assert INTERVAL_NOTE in table["markdown"]
    result = SimpleNamespace(maps={"m1": SimpleNamespace(summary=s)}, wall_s=1.0,
                             label="planner")
    options = SimpleNamespace(high_level="planner", low_level="dqn", split="test",
                              subset="all")
    line = json.loads(dumps(_json_line(result, options)))
    assert line["format"] == SUMMARY_FORMAT and line["episodes"] == 10
    assert line["success"]["rate"] == 0.6 and line["success"]["goals"] == 3
    assert line["success"]["ci95"] == pytest.approx([0.17864, 0.91186], abs=1e-5)
    assert line["success"]["ci95_wilson"] == pytest.approx([0.31267, 0.83182], abs=1e-5)
    assert line["maps"]["m1"] == json.loads(dumps(s.to_json()))


def test_the_json_line_pools_the_maps_from_counts():
    """m1: 1 of 3 reached (goal (1, 1)); m2: 2 of 2 (goal (2, 2)). Pooled from counts: 3 of
    5 = 0.6, where the mean of the per-map rates would give 0.667 and rates rounded to two
    digits 0.33 x 3 + 1.00 x 2 = 2.99 of 5. Clustered over the two goals: residuals 1 - 1.8
    = -0.8 and 2 - 1.2 = 0.8, variance 2 x 1.28 / 25 = 0.1024 over binomial 0.048: design
    effect 2.1333, effective n 2.3438; Wilson there (z^2 / n = 1.63904): centre (0.6 +
    0.81952) / 2.63904 = 0.53789, half 1.96 / 2.63904 x sqrt(0.1024 + 0.17483) = 0.39105 ->
    [0.14685, 0.92894].
    Recovery (every low-level outcome a failure) pools the same way; a rate one map cannot
    know (`every_path=False`) makes the pooled rate unknown."""
    from wayfinder_jax.cli.eval import _json_line

    m1 = summarize_run([record(f"0,0,{k}->1,1", k == 0, 4, False, 9, goal=[1, 1])
                        for k in range(3)])
    m2 = summarize_run([record(f"0,0,{k}->2,2", True, 4, False, 9, goal=[2, 2],
                               map="blocks") for k in range(2)])
    pooled = pool([m1, m2])
    assert (pooled.episodes, pooled.success.count, pooled.success.n) == (5, 3, 5)
    assert pooled.success.ci95 == pytest.approx([0.14685, 0.92894], abs=1e-5)
    assert pooled.recovery == pooled.success
    result = SimpleNamespace(maps={"neighborhood": SimpleNamespace(summary=m1),
                                   "blocks": SimpleNamespace(summary=m2)},
                             wall_s=2.5, label="planner")
    options = SimpleNamespace(high_level="planner", low_level="dqn", split="test",
                              subset="all")
    line = _json_line(result, options)
    assert line["success"]["rate"] == 0.6 and line["success"]["count"] == 3
    assert line["success"]["ci95"] == pytest.approx([0.14685, 0.92894], abs=1e-5)
    assert line["recovery"]["rate"] == 0.6 and line["failed_recovery"]["n"] == 0
    assert list(line["maps"]) == ["neighborhood", "blocks"]
    unknown = summarize_run([record("0,0,0->2,2", True, 4, False, 9, goal=[2, 2],
                                    map="blocks")], every_path=False)
    partial = pool([m1, unknown])
    assert partial.success is None and partial.failed_recovery is None
    assert (partial.recovery.count, partial.recovery.n) == (2, 4)


def test_a_summary_round_trips_through_json_and_refuses_the_old_format():
    s = summarize_run(paired_records())
    low = summarize_low_level(["0,0,0->1,1", "0,0,0->2,2"], [True, False], [3, 20])
    rows = (SummaryRow("none", "m1", None, None, low), SummaryRow("planner", "m1", "partial",
                                                                  "I", s))
    run = RunSummary("planner", "dqn", {"m1": s}, rows, 1.5, {"observed": "partial"},
                     accounting([]), None)
    text = dumps(run.to_json())
    assert RunSummary.from_json(json.loads(text)) == run
    assert low.success.per_goal == ((1, 1), (0, 1)) and low.buckets["5-13"].n == 0
    with pytest.raises(ValueError, match="path key 'p0' names no goal"):
        summarize_low_level(["p0"], [True])
    old = {"label": "planner", "rows": [{"label": "none", "map": "m1", "observed": None,
                                         "ablation": None, "summary": {"success_rate": 0.5}}]}
    with pytest.raises(ValueError, match="summary format 1, not 2 .*rerun the run's "
                                         "`wayfinder eval` command"):
        RunSummary.from_json(old)
    edited = json.loads(text)
    edited["rows"][1]["summary"]["success"]["count"] = 4
    with pytest.raises(ValueError, match=r"rows\[1\]\.summary\.success\.count = 4 is not 3"):
        RunSummary.from_json(edited)
    edited = json.loads(text)
    edited["maps"]["m1"]["spl"] = "abc"
    with pytest.raises(ValueError, match=r"maps\.m1\.spl = 'abc' is not a number or null"):
        RunSummary.from_json(edited)


def test_spl_uses_action_counts():
    s = summarize_run(paired_records())
    # A 2/4, C 5/5, E 14/28; failures count 0.
    assert s.spl == pytest.approx((0.5 + 1.0 + 0.5) / 5)
    # Low level: C 5/10, D 13/13, E 14/14.
    assert s.low_level_spl == pytest.approx((0.5 + 1.0 + 1.0) / 5)


def test_relative_length_against_low_level():
    s = summarize_run(paired_records())
    # Common successes C (5/10) and E (28/14).
    assert s.relative_path_length == pytest.approx((0.5 + 2.0) / 2)
    assert s.relative_path_length_episodes == 2
    assert s.reference == "low-level"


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
    assert s.relative_path_length == pytest.approx((4 / 8 + 28 / 7) / 2)
    assert s.relative_path_length_episodes == 2
    assert s.reference == "planner/classical-planner/full/VIII"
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
    assert (s.queries, s.reasks, s.episodes_with_queries) == (6, 2, 2)
    assert s.queries_per_episode == pytest.approx(2.0)
    assert (s.accepted, s.parse_failures, s.client_errors, s.rejected) == (1, 1, 1, 3)
    assert s.rejected_by_reason == {"on an obstacle": 2, "out of bounds": 1}
    # Latencies 1..5 (the client error has none): linear percentiles.
    assert s.latency_p50_s == pytest.approx(3.0)
    assert s.latency_p95_s == pytest.approx(4.8)
    # Overheads 0.1..0.6: p50 at index 2.5, p95 at index 4.75.
    assert s.overhead_p50_s == pytest.approx(0.35)
    assert s.overhead_p95_s == pytest.approx(0.575)
    assert s.overhead_mean_s == pytest.approx(0.35)
    assert (s.prompt_tokens, s.completion_tokens) == (300, 10)
    dumps(s.to_json())


def test_undefined_values_are_none():
    empty = summarize_run([])
    assert empty.episodes == 0 and empty.queries == 0
    for name in ("success", "low_level_success", "recovery", "failed_recovery"):
        rate = getattr(empty, name)
        assert (rate.n, rate.value, rate.ci95, rate.wilson_ci95) == (0, None, None, None), name
    for key in ("relative_path_length", "spl", "low_level_spl", "queries_per_episode",
                "latency_p50_s", "latency_p95_s", "overhead_p50_s", "overhead_p95_s",
                "overhead_mean_s", "prompt_tokens", "completion_tokens"):
        assert getattr(empty, key) is None, key
    assert empty.buckets["<=4"] == Rate(()) and empty.buckets["<=4"].value is None
    assert empty.rejected_by_reason == {}
    dumps(empty.to_json())

    all_kept = summarize_run([record("A", True, 4, True, 4)])
    assert all_kept.recovery.value is None and all_kept.failed_recovery.value == 0.0
    all_lost = summarize_run([record("A", True, 4, False, 16, queries=[
        query("client_error", None, 0.2)])])
    assert all_lost.failed_recovery.value is None and all_lost.recovery.value == 1.0
    assert all_lost.relative_path_length is None
    assert all_lost.latency_p50_s is None and all_lost.overhead_p50_s == 0.2
    assert all_lost.prompt_tokens is None
    dumps(all_lost.to_json())


def test_rejects_mixed_runs_and_unknown_decisions():
    with pytest.raises(ValueError, match="mix runs"):
        summarize_run([record("A", True, 4, True, 4), record("B", True, 4, True, 4, map="city")])
    with pytest.raises(ValueError, match="unknown query decisions"):
        summarize_run([record("A", True, 4, True, 4, queries=[query("maybe", 1.0, 0.1)])])


def rate(count, n):
    """A `Rate` whose goal-clustered interval is Wilson's at n, so that the hand values of
    the layout tests below are Wilson's: one goal (no between-goal variance) for 0 < count
    < n, else one goal per episode (at 0 or n successes the effective n is the number of
    goals)."""
    if 0 < count < n:
        return Rate(((count, n),))
    return Rate(((1 if count else 0, 1),) * n)


def summary(success_rate=None, recovered=0, failures=0, broken=0, successes=0,
            length=None, length_episodes=0, reference="ollama/gemma3:27b/partial/I",
            episodes=10000):
    wins = None if success_rate is None else round(success_rate * episodes)
    return MapSummary(episodes, success=None if wins is None else rate(wins, episodes),
                      recovery=rate(recovered, failures),
                      failed_recovery=rate(broken, successes), relative_path_length=length,
                      relative_path_length_episodes=length_episodes, reference=reference)


def low_row(label, map_name, success_rate, episodes):
    return row(label, map_name, None, None, MapSummary(
        episodes, success=rate(round(success_rate * episodes), episodes)))


def row(label, map_name, observed, ablation, summ):
    return SummaryRow(label, map_name, observed, ablation, summ)


def map_rows():
    return [
        row("gemma3:4b", "alpha", "full", "I", summary(0.5)),
        row("gemma3:4b", "blocks", "full", "I", summary(0.8957, 5964, 10000, 0, 7)),
        low_row("none", "blocks", 0.8371, 10000),
        low_row("none", "city", 0.4455, 10000),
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
        "_Paper maps: blocks ~ Blocks, city ~ CityEnviron_\n"
        f"_{INTERVAL_NOTE}_\n\n"
        "| MLLM model | blocks | city | alpha |\n"
        "|---|---|---|---|\n"
        "| none | 83.71% [82.97, 84.42] | 44.55% [43.58, 45.53] | - |\n"
        "| gemma3:4b | 89.57% [88.96, 90.15] | - | 50.00% [49.02, 50.98] |\n"
        "| planner | - | 100.00% [99.96, 100.00] | - |\n")
    assert t1["csv"] == (
        "label,blocks,blocks_lo,blocks_hi,city,city_lo,city_hi,alpha,alpha_lo,alpha_hi\n"
        "none,0.8371,0.829733,0.844208,0.4455,0.435781,0.455261,,,\n"
        "gemma3:4b,0.8957,0.889557,0.901539,,,,0.5,0.490202,0.509798\n"
        "planner,,,,1.0,0.999616,1.0,,,\n")


def test_recovery_tables_signs_and_csv():
    tables = paper_tables(map_rows())
    # 1 of 8 recovered, by hand: centre 0.24666, half 0.22424 -> [2.24, 47.09]
    assert tables["table2"]["markdown"].splitlines()[5:] == [
        "| MLLM model | blocks | city | alpha |", "|---|---|---|---|",
        "| gemma3:4b | +59.64% [58.67, 60.60] | - | - |",
        "| planner | - | +12.50% [2.24, 47.09] | - |"]
    # 0 of 7 broken: [0, 0.17716 + 0.17717]
    assert tables["table3"]["markdown"].splitlines()[7:] == [
        "| gemma3:4b | -0.00% [0.00, 35.43] | - | - |",
        "| planner | - | -1.18% [0.99, 1.41] | - |"]
    cells = list(csv.reader(io.StringIO(tables["table3"]["csv"])))
    assert cells == [["label", "blocks", "blocks_lo", "blocks_hi", "city", "city_lo",
                      "city_hi", "alpha", "alpha_lo", "alpha_hi"],
                     ["gemma3:4b", "0.0", "0.0", "0.35433", "", "", "", "", "", ""],
                     ["planner", "", "", "", "0.0118", "0.009863", "0.014112", "", "", ""]]

def test_partial_tables_and_summary_rows():
    summ = summarize_run(paired_records())
    rows = [row("gemma3:27b", "neighborhood", "partial", "I", summ),
            low_row("none", "neighborhood", 0.6, 5)]
    tables = paper_tables(rows)
    assert list(tables) == ["table4", "table4_accuracy", "table5"]
    assert "| gemma3:27b | +50.00% [9.45, 90.55] |" in tables["table4"]["markdown"]
    assert tables["table4_accuracy"]["csv"] == (
        "label,neighborhood,neighborhood_lo,neighborhood_hi\n"
        "none,0.6,0.230724,0.882379\ngemma3:27b,0.6,0.230724,0.882379\n")


def test_a_greedy_low_level_row_is_its_own_baseline_row():
    rows = [row("planner+greedy", "m1", "partial", "I", summary(0.7, recovered=1, failures=4)),
            low_row("greedy", "m1", 0.25, 4),
            row("planner", "m1", "partial", "I", summary(0.9, recovered=1, failures=2)),
            low_row("none", "m1", 0.5, 4)]
    tables = paper_tables(rows)
    assert tables["table4_accuracy"]["csv"] == (
        "label,m1,m1_lo,m1_hi\nnone,0.5,0.150039,0.849961\ngreedy,0.25,0.045587,0.699358\n"
        "planner+greedy,0.7,0.690943,0.708903\nplanner,0.9,0.893966,0.905727\n")
    assert "_greedy: the greedy low level alone_" in tables["table4_accuracy"]["markdown"]
    assert "greedy low level" not in paper_tables(rows[2:])["table4_accuracy"]["markdown"]
    assert tables["table4"]["csv"] == ("label,m1,m1_lo,m1_hi\nplanner+greedy,0.25,0.045587,"
                                       "0.699358\nplanner,0.5,0.094531,0.905469\n")
    configs = [r[0] for r in csv.reader(io.StringIO(tables["table5"]["csv"]))][1:]
    assert len(configs) == 2 and not any(c.endswith(" greedy") for c in configs)


def ep(path, success, steps):
    return record(path, success, steps, True, steps)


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
        low_row("none", "m1", 0.5, 4),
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
    # (per-map means would give 1.00). Intervals clustered over both maps' goals: (I) m1's
    # one goal 1 of 2, m2's 9 of 10; p = 10/12, residuals -0.6667 and 0.6667, variance
    # 2 x 0.8889 / 144 = 0.012346 over binomial 0.011574: effective n 12 / 1.0667 = 11.25,
    # Wilson there [54.22, 95.48] (Wilson at 12: [55.20, 95.30]). (IV) m1 0 of 4 on four
    # goals, m2 1 of 1: p = 0.2, residuals -0.2 x 4 and 0.8, variance 5/4 x 0.8 / 25 = 0.04
    # over 0.032: effective n 4, Wilson at (0.2, 4) [3.08, 66.32].
    assert t5["markdown"].splitlines()[5:] == [
        "| Configuration | Recovery Rate | Rel. Length |",
        "|---|---|---|",
        "| (I) WayFinder (default settings) | 83.33% [54.22, 95.48] | 1.00 |",
        "| (I) gemma3:4b | 25.00% [4.56, 69.94] | - |",
        "| (II) Using gemma3:12b | - | - |",
        "| (IV) No Coordinates in Language | 20.00% [3.08, 66.32] | 1.17 |",
        "| (VIII) Ground Truth Occupancy Grid | 75.00% [30.06, 95.44] | 0.90 |",
    ]
    assert "so (I) is 1.00 by construction; default model gemma3:27b" in t5["markdown"]
    cells = list(csv.reader(io.StringIO(t5["csv"])))
    assert cells[0] == ["configuration", "recovery_rate", "recovery_rate_lo",
                        "recovery_rate_hi", "relative_path_length"]
    assert cells[1][0] == "(I) WayFinder (default settings)"
    assert float(cells[1][1]) == pytest.approx(10 / 12, abs=1e-6)
    assert [float(c) for c in cells[1][2:4]] == pytest.approx([0.542202, 0.954768], abs=1e-6)
    assert float(cells[1][4]) == 1.0
    assert cells[2][4] == ""
    assert float(cells[4][4]) == pytest.approx(3.5 / 3, abs=1e-6)
    assert "| (IV) No Coordinates in Language | 20.00% [3.08, 66.32] | - |" in paper_tables(rows)[
        "table5"]["markdown"]  # without episodes there is no length


def test_ablation_table_lists_configurations_that_do_not_apply():
    rows = [row("planner", "m1", "partial", "I", summary(recovered=1, failures=2))]
    t5 = paper_tables(rows, {("planner", "m1", "partial", "I"): [ep("P1", True, 5)]},
                      {"V": "the planner reads no prompt", "II": "no smaller model"})["table5"]
    assert t5["markdown"].splitlines()[-3:] == [
        "| (I) WayFinder (default settings) | 50.00% [9.45, 90.55] | 1.00 |",
        "| (II) Using a smaller model | n/a | n/a |",
        "| (V) No Waypoint History | n/a | n/a |"]
    assert "_(V) n/a: the planner reads no prompt_" in t5["markdown"]
    assert t5["csv"].splitlines()[-1] == "(V) No Waypoint History,n/a,,,n/a"
    with pytest.raises(ValueError, match="unknown ablations"):
        paper_tables(rows, None, {"IX": "?"})


def test_duplicate_cells_and_empty_input():
    rows = map_rows()
    with pytest.raises(ValueError, match="two rows"):
        paper_tables(rows + rows[:1])
    assert paper_tables([]) == {}
    assert paper_tables([low_row("none", "m1", 0.5, 2)]) == {}


def test_write_tables(tmp_path):
    tables = paper_tables(map_rows())
    written = write_tables(tables, tmp_path / "out")
    assert [p.name for p in written] == ["tables.md", "table1.csv", "table2.csv", "table3.csv"]
    md = written[0].read_text()
    titles = [t["title"] for t in tables.values()]
    assert [md.index(f"**{t}**") for t in titles] == sorted(md.index(f"**{t}**") for t in titles)
    assert written[1].read_text() == tables["table1"]["csv"]


def test_accounting_totals_per_map_model_and_server():
    """Hand-counted: two maps, one server failing a query the other then answered."""
    a, b = "http://a:1", "http://b:2"
    nh = record("p0", True, 4, False, 9, queries=[
        query("accepted", 1.0, 0.1, prompt=100, completion=10, server=a, retries=2),
        query("rejected", 3.0, 0.1, prompt=120, completion=12, server=b,
              server_errors=[[a, "LLMTimeout: no reply"]])])
    blocks = record("p1", False, 9, False, 9, map="blocks", queries=[
        query("client_error", None, 0.1, reason="LLMBadResponse: empty")])
    acc = accounting([nh, blocks])
    assert acc.total == QueryCost(queries=3, client_errors=1, retries=2, server_errors=1,
                                  prompt_tokens=220, completion_tokens=22, wall_s=4.0,
                                  latency_p50_s=2.0, latency_p95_s=2.9)
    assert acc.per_map["neighborhood"].queries == 2
    assert acc.per_map["blocks"] == QueryCost(queries=1, client_errors=1, retries=0,
                                              server_errors=0, prompt_tokens=None,
                                              completion_tokens=None, wall_s=0.0,
                                              latency_p50_s=None, latency_p95_s=None)
    assert list(acc.per_model) == ["gemma3:27b"]
    other = record("p2", True, 4, True, 4, queries=[
        query("accepted", 2.0, 0.1, model="gemma3:4b", server=b),
        query("client_error", None, 0.1, reason="LLMBadResponse: empty")])
    by_model = accounting([nh, other]).per_model  # by the model that answered
    assert {m: s.queries for m, s in by_model.items()} == {"gemma3:27b": 3, "gemma3:4b": 1}
    assert acc.per_server == {a: ServerCost(queries=1, errors=1, latency_p50_s=1.0,
                                            latency_p95_s=1.0),
                              b: ServerCost(queries=1, errors=0, latency_p50_s=3.0,
                                            latency_p95_s=3.0)}
    assert Accounting.from_json(json.loads(dumps(acc.to_json())), "") == acc
    assert acc.to_json()["per_server"][a] == {"queries": 1, "errors": 1,
                                              "latency_p50_s": 1.0, "latency_p95_s": 1.0}


def test_accounting_counts_the_queries_of_abandoned_episodes():
    """An episode a budget stop left in flight was answered: its queries are paid for."""
    from wayfinder_jax.closedloop.records import AbandonedEpisode

    done = record("p0", True, 4, False, 9, queries=[query("accepted", 1.0, 0.1, server="s")])
    left = AbandonedEpisode("blocks", "p1", 1, "ollama", "gemma3:27b", [
        query("rejected", 2.0, 0.1, server="s"), query("accepted", 4.0, 0.1, server="s")])
    assert AbandonedEpisode.from_json(json.loads(json.dumps(left.to_json()))) == left
    acc = accounting([done], [left])
    assert acc.total.queries == 3 and acc.total.wall_s == 7.0
    assert acc.abandoned.queries == 2 and acc.per_map["blocks"].queries == 2
    assert acc.per_server["s"].queries == 3
    assert accounting([done]).abandoned.queries == 0
