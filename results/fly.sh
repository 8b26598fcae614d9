#!/usr/bin/env bash
# Re-flies every published policy once on the WayFinder-Bench 1.0 test splits and writes the
# results files beside this script (issue 40: "re-fly what has no record once, under the
# protocol": each policy below is finished and its test figures were already reported; the
# loop is deterministic, so a re-flight gives the reported outcomes). Runs from the repository
# root: `bash results/fly.sh`. Needs the five `cpu` caches (built on first use, ~2 min each).
# Writes only under runs/results-fly/ (its stores and run directories) and results/*.jsonl.gz.
set -euo pipefail
cd "$(dirname "$0")/.."
work=runs/results-fly
mkdir -p "$work"
maps=(--map neighborhood --map neighborhood-s24 --map blocks --map coastline --map city)
git show c6d58e2^:wayfinder_jax/data/policy.msgpack > "$work/policy-2026-12-14.msgpack"
declare -A policies=(
  [issue24-seed0]=docs/training/issue24/seed0/policy.msgpack
  [issue24-seed1]=docs/training/issue24/seed1/policy.msgpack
  [issue24-seed2-shipped]=docs/training/issue24/seed2/policy.msgpack
  [issue29-layouts-seed0]=docs/training/issue29/seed0/policy.msgpack
  [issue29-layouts-seed1]=docs/training/issue29/seed1/policy.msgpack
  [policy-2026-12-14]=$work/policy-2026-12-14.msgpack
)
for label in "${!policies[@]}"; do
  policy=${policies[$label]}
  store=$work/$label-store.jsonl
  cmd="wayfinder eval ${maps[*]} --split test --high-level none --policy $policy --store $store --json"
  $cmd > "$work/$label-low-level.json"
  wayfinder results export --store "$store" --policy "$policy" --map all --label "$label low level" \
    --command "$cmd" --out "results/$label-low-level.jsonl.gz"
done
store=$work/greedy-store.jsonl
cmd="wayfinder eval ${maps[*]} --split test --high-level none --low-level greedy --store $store --json"
$cmd > "$work/greedy-low-level.json"
wayfinder results export --store "$store" --low-level greedy --map all --label "greedy low level" \
  --command "$cmd" --out "results/greedy-low-level.jsonl.gz"
for label in issue24-seed2-shipped issue29-layouts-seed1; do
  policy=${policies[$label]}
  out=$work/$label-planner
  cmd="wayfinder eval --map all --split test --high-level planner --policy $policy --out $out --json --quiet"
  $cmd > "$work/$label-planner.json"
  wayfinder results export --run "$out" --map neighborhood --map blocks --map coastline --map city \
    --label "$label + planner" --command "$cmd" --out "results/$label-planner.jsonl.gz"
done
