#!/bin/bash
# issue 38: a short cpu-hour seed-0 run of commit SHA, stopped after N chunks, compared with a
# reference metrics.jsonl (default: the 12-14 run's).
#   bash docs/training/issue38/short_run.sh SHA N [REFERENCE.jsonl] [GRIDS_DIR]
# The commit runs from its own worktree /tmp/wt-SHA (PYTHONPATH shadows the editable install)
# with the 45e1acc validation file (git show 45e1acc:reference_maps/paths/neighborhood-val.npz)
# in place of the committed one, and its own cache dir /tmp/wfcache-SHA whose grids/ is a
# hard-linked copy of GRIDS_DIR (read-only memmaps; the grids were checked identical).
set -u
sha=$(git -C /work/main rev-parse --short=7 "$1"); n=$2
ref=${3:-/work/main/docs/training/neighborhood-cpu-hour/metrics.jsonl}
grids=${4:-/tmp/wfcache-45e1acc/grids}
wt=/tmp/wt-$sha; cache=/tmp/wfcache-$sha; out=/tmp/i38/run-$sha
[ -d "$wt" ] || git -C /work/main worktree add -q --detach "$wt" "$sha"
if [ -n "${NEWVAL:-}" ]; then  # NEWVAL=1: the commit's own committed validation file
  git -C "$wt" checkout -q -- reference_maps/paths/neighborhood-val.npz; out=/tmp/i38/run-$sha-newval
else
  git -C /work/main show 45e1acc:reference_maps/paths/neighborhood-val.npz > "$wt/reference_maps/paths/neighborhood-val.npz"
fi
rm -rf "$out"
mkdir -p "$cache"; [ -d "$cache/grids" ] || cp -al "$grids" "$cache/grids"
cd "$wt"
export PYTHONPATH=$wt WAYFINDER_CACHE=$cache
python -c 'import wayfinder_jax; print(wayfinder_jax.__file__)'
python -m wayfinder_jax.cli train --map neighborhood --preset cpu --profile cpu-hour --seed 0 \
    --out "$out" --quiet > $out.log 2>&1 &
pid=$!
while kill -0 $pid 2>/dev/null; do
  sleep 3
  if [ -f "$out/metrics.jsonl" ] && [ "$(wc -l < "$out/metrics.jsonl")" -ge "$n" ]; then
    kill $pid; break
  fi
done
wait $pid 2>/dev/null
tail -3 $out.log | cut -c1-300
echo "commit $sha: $(python /work/main/docs/training/issue38/compare_metrics.py "$ref" "$out/metrics.jsonl" | head -1)"
