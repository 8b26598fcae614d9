"""Test-like replicas on neighborhood (issue 38): built exactly like the committed test set
(`COMMITTED_SETS[("neighborhood", "test")]`: split `test`, 74 paths per level, one start per
goal and level, at most 5 paths per goal) but from another seed, its goals kept away from
the test goals and both validation sets' goals. They measure how far two policies'
difference can swing from one test-like draw of 1,110 paths to the next. Never the test set.

    PYTHONPATH=/tmp/wt-head python docs/training/issue38/make_testlike.py SEED OUT.npz
"""
import sys

import numpy as np

from wayfinder_jax.paths.generate import make_paths
from wayfinder_jax.paths.records import PathRecords

# /tmp/i38/old-val.npz: git show 45e1acc:reference_maps/paths/neighborhood-val.npz
sets = [PathRecords.load(f) for f in ("/work/main/reference_maps/paths/neighborhood-test.npz",
                                      "/work/main/reference_maps/paths/neighborhood-val.npz",
                                      "/tmp/i38/old-val.npz")]
avoid = np.concatenate([np.stack([r.goal_x, r.goal_y], 1) for r in sets])
seed, out = int(sys.argv[1]), sys.argv[2]
records = make_paths("neighborhood", "test", 74, seed=seed, per_goal_level=1, max_per_goal=5,
                     avoid_goals=avoid, show_progress=False)
records.save(out)
print(len(records.optimal), "paths,", records.meta.get("goals"), "goals ->", out)
