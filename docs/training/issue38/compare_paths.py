"""Compare two path-set .npz files (issue 38): identical columns, or where they part.

    python docs/training/issue38/compare_paths.py A.npz B.npz
"""
import sys

import numpy as np

a, b = np.load(sys.argv[1]), np.load(sys.argv[2])
cols = ["start_x", "start_y", "start_heading", "goal_x", "goal_y", "optimal"]
print(len(a["optimal"]), "vs", len(b["optimal"]), "paths")
same = all(np.array_equal(a[c], b[c]) for c in cols)
if same:
    print("identical in every column")
else:
    n = min(len(a["optimal"]), len(b["optimal"]))
    ka = np.stack([a[c][:n] for c in cols], 1)
    kb = np.stack([b[c][:n] for c in cols], 1)
    diff = np.flatnonzero((ka != kb).any(1))
    print(f"{len(diff)} of {n} rows differ; first at row {diff[0]} (level {a['optimal'][diff[0]]})")
    sa = {tuple(r) for r in ka.tolist()}
    sb = {tuple(r) for r in kb.tolist()}
    print(f"as sets: {len(sa & sb)} shared, {len(sa - sb)} only in A, {len(sb - sa)} only in B")
