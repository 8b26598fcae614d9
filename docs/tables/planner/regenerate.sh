#!/usr/bin/env bash
# Regenerate docs/tables/planner/: Tables I-V of the classical planner from one command,
# `wayfinder ablations`, over the four maps (configuration I on the partially and the fully
# observed map, and ablation VIII; the ablations that do not apply to a planner are "n/a").
# LIMIT paths per map (a fixed random subset, seed 0, the same for every configuration);
# 100 keeps the script to a few minutes on 2 busy cores. The low-level phase reuses the
# default outcome store in the cache dir. Usage: docs/tables/planner/regenerate.sh
set -euo pipefail
cd "$(dirname "$0")/../../.."
LIMIT="${LIMIT:-100}"
RUN="${RUN:-runs/ablations/planner-limit${LIMIT}}"
DEST=docs/tables/planner
/usr/bin/time -f "wall %e s" wayfinder ablations --map all --high-level planner \
    --limit "$LIMIT" --out "$RUN" --quiet --no-figures
cp "$RUN"/table*.csv "$DEST"/
# the first line names the CSVs the figures come from (tests/package/test_rates_recorded.py)
{ echo "<!-- records: docs/tables/planner/table*.csv -->"; cat "$RUN"/tables.md; } > "$DEST"/tables.md
echo "copied $RUN/tables.md and its CSVs to $DEST"
