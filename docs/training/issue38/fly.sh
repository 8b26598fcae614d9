#!/bin/bash
# issue 38: fly policies on a path set that none of them was selected on (never a test split).
#   bash docs/training/issue38/fly.sh MAP PATHS.npz TAG POLICY...
# HEAD's code from its own worktree /tmp/wt-head (its committed files untouched), the
# whole-map grid cache /tmp/wfcache-head; per-episode outcomes in /tmp/i38/store-TAG-*.jsonl.
set -eu
map=$1 paths=$2 tag=$3; shift 3
cd /tmp/wt-head
export PYTHONPATH=/tmp/wt-head WAYFINDER_CACHE=/tmp/wfcache-head
for p in "$@"; do
  name=$(basename "$(dirname "$p")")-$(basename "$p" .msgpack)
  echo "== $tag $name ($p)"
  python -m wayfinder_jax.cli eval --map "$map" --split val --paths "$paths" --high-level none \
      --policy "$p" --store "/tmp/i38/store-$tag-$name.jsonl" --json --quiet 2>&1 | tail -4
done
