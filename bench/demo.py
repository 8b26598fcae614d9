"""`wayfinder demo` wall time from an empty cache (the README's main job).

    PYTHONPATH=. python bench/demo.py [--quick]

value: seconds of `python -m wayfinder_jax.cli demo` in a fresh process with an empty
`WAYFINDER_CACHE` (crop cache build, paths, low level, WayFinder + planner, figures;
target <= 300 s on 2 cores). baseline: the same command again into a new run directory with
the caches built (depth, low-level outcomes, compiled programs: what a second run costs),
same run; ratio = value / baseline. `--quick` is the same run (it takes
under a minute). Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def timed_demo(cache: Path, out: Path) -> float:
    env = dict(os.environ, PYTHONPATH=str(REPO), WAYFINDER_CACHE=str(cache))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "wayfinder_jax.cli", "demo", "--out", str(out)],
                   env=env, check=True, capture_output=True, text=True)
    return time.perf_counter() - t0


def main() -> int:
    from wayfinder_jax.closedloop.eval_dir import read_summary

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the same run (already < 60 s)")
    ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cache, out = Path(tmp) / "cache", Path(tmp) / "demo"
        cold = timed_demo(cache, out)
        warm = timed_demo(cache, Path(tmp) / "again")  # a new run dir: nothing resumed
        summary = read_summary(out)
    low, wf = (next(r.summary for r in summary.rows if r.label == label)
               for label in ("none", "planner"))
    print(f"demo from an empty cache {cold:.1f} s, with the caches built {warm:.1f} s; low "
          f"level {low.success.value:.3f}, WayFinder + planner {wf.success.value:.3f} on "
          f"{wf.episodes} paths")
    print(json.dumps({"metric": "demo_wall_s", "value": round(cold, 3), "unit": "s",
                      "baseline": round(warm, 3), "ratio": round(cold / warm, 3),
                      "episodes": wf.episodes}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
