"""Why WayFinder + planner loses episodes the low level finishes alone (issue 38, "failed
recovery"), on the `val-far` selection set: the shipped policy with the planner, one record
per path in `outcomes/val-far-planner.csv`, made from a run directory by

    wayfinder eval --map neighborhood --paths reference_maps/paths/neighborhood-val-far.npz \
        --high-level planner --out RUN --store STORE --quiet --no-report
    python docs/training/issue38/failed_recovery.py --extract RUN

Without arguments it prints the analysis (failed_recovery.md is that output):

    python docs/training/issue38/failed_recovery.py
"""

import csv
import json
import math
import statistics
import sys
from pathlib import Path

from wayfinder_jax.base.intervals import clustered_ci95, format_rate
from wayfinder_jax.paths.records import goal_of_key

HERE = Path(__file__).parent
TABLE = HERE / "outcomes" / "val-far-planner.csv"
COLUMNS = ["path", "low_level_success", "success", "steps", "limit", "low_level_steps",
           "queries", "waypoints_reached", "first_trigger"]


def extract(run_dir: Path) -> None:
    """One row per episode of `run_dir/episodes.jsonl` (COLUMNS; first_trigger -1: none)."""
    with open(TABLE, "w", newline="") as out:
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(COLUMNS)
        for line in open(run_dir / "episodes.jsonl"):
            r = json.loads(line)
            triggers = [step for step, event in r["events"] if event == "trigger"]
            writer.writerow([r["path"], int(r["low_level_success"]), int(r["success"]),
                             r["steps"], math.ceil(r["multiplier"] * r["optimal"]),
                             r["low_level_steps"], len(r["queries"]),
                             sum(event == "waypoint_reached" for _, event in r["events"]),
                             min(triggers, default=-1)])


def describe(name: str, rows: list[dict]) -> str:
    queries = [int(r["queries"]) for r in rows]
    reached = [int(r["waypoints_reached"]) for r in rows]
    return (f"| {name} | {len(rows)} | {statistics.median(queries):g} | "
            f"{sum(reached) / max(sum(queries), 1):.2f} | "
            f"{statistics.median(int(r['first_trigger']) for r in rows):g} |")


def main() -> None:
    rows = list(csv.DictReader(open(TABLE)))
    alone = [r for r in rows if r["low_level_success"] == "1"]
    lost = [r for r in alone if r["success"] == "0"]
    failed = [int(r["success"] == "0") for r in alone]
    rate = format_rate(sum(failed) / len(alone),
                       clustered_ci95(failed, [goal_of_key(r["path"]) for r in alone]))
    triggered = [r for r in alone if int(r["first_trigger"]) >= 0]
    kept = [r for r in triggered if r["success"] == "1"]
    at_limit = sum(int(r["steps"]) == int(r["limit"]) for r in lost)
    late = sum(int(r["low_level_steps"]) - int(r["first_trigger"]) <= 5 for r in lost)
    print(f"On the {len(rows)} `val-far` paths the low level alone finishes {len(alone)}; "
          f"WayFinder + planner loses {len(lost)} of them (failed recovery {rate}, "
          f"goal-clustered). All but {len(lost) - at_limit} of the {len(lost)} end at the "
          f"step limit; in {late} the low level alone would have finished within 5 steps "
          f"of the first trigger. The trigger fires on {len(triggered)} of the "
          f"{len(alone)} episodes the low level finishes alone:")
    print()
    print("| episodes the low level finishes alone, triggered | episodes | median queries | "
          "waypoints reached per query | median first trigger step |")
    print("|---|---|---|---|---|")
    print(describe("still finished by WayFinder", kept))
    print(describe("lost (failed recovery)", lost))


if __name__ == "__main__":
    if sys.argv[1:2] == ["--extract"]:
        extract(Path(sys.argv[2]))
    else:
        main()
