"""A fresh validation-like path set on neighborhood that no policy was selected on (issue 38).

    PYTHONPATH=/tmp/wt-head python docs/training/issue38/make_fresh_val.py OUT.npz [PER_LEVEL=150] [SEED=38]

Built like the committed validation set (`val_cross`: start and goal on opposite sides of
the north-west-quadrant border, one path per goal) but from seed 38 instead of 0, with
150 paths per level (2,250 goals; 200 per level finds too few level-2 paths), its goals kept away from the test goals and both
validation sets' goals (12-14's and 12-16's; REACH_RADIUS_M). Never a test split: the test goals are only avoided.
"""
import sys

import numpy as np

from wayfinder_jax.paths.generate import make_paths
from wayfinder_jax.paths.records import PathRecords

# the goals to stay away from: test (HEAD), validation (HEAD, 12-16 on) and the 12-14 one
# (git show 45e1acc:reference_maps/paths/neighborhood-val.npz); only their goals are read
sets = [PathRecords.load(f) for f in ("/work/main/reference_maps/paths/neighborhood-test.npz",
                                      "/work/main/reference_maps/paths/neighborhood-val.npz",
                                      "/tmp/i38/old-val.npz")]
avoid = np.concatenate([np.stack([r.goal_x, r.goal_y], 1) for r in sets])
per_level = int(sys.argv[2]) if len(sys.argv) > 2 else 150
seed = int(sys.argv[3]) if len(sys.argv) > 3 else 38
records = make_paths("neighborhood", "val_cross", per_level, seed=seed, per_goal_level=1,
                     max_per_goal=1, avoid_goals=avoid, show_progress=False)
records.save(sys.argv[1])
print(len(records.optimal), "paths,", records.meta.get("goals"), "goals ->", sys.argv[1])
