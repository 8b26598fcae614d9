"""The 12-14 policy minus the issue-24 mean by where the goal lies (issue 38): inside the
north-west quadrant (x < 0, y >= 0 on neighborhood, centre (0, 0)) or outside it, and by
level bucket, on the pooled test-like replicas and on the fresh one-per-goal set.

    python docs/training/issue38/strata.py
"""
import csv
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
POL = ["1214s0", "i24s0", "i24s1", "i24s2"]


def load(tags):
    rows = []
    for t in tags:
        with open(HERE / "outcomes" / f"{t}.csv") as f:
            rows += list(csv.DictReader(f))
    x = np.array([[float(r[p]) for p in POL] for r in rows])
    gx, gy = np.array([[float(v) for v in r["path"].split("->")[1].split(",")] for r in rows]).T
    return x, (gx < 0) & (gy >= 0)


print("| set | goals in the NW quadrant | paths | 12-14 s0 | i24 mean | 12-14 - i24 mean |")
print("|---|---|---|---|---|---|")
for name, tags in {"test-like s40-s45 pooled": [f"tl{s}" for s in range(40, 46)],
                   "fresh one-per-goal s38": ["fresh-f150"],
                   "fresh one-per-goal s39": ["fresh-f150s39"]}.items():
    x, inside = load(tags)
    for label, m in (("inside", inside), ("outside", ~inside), ("all", np.ones_like(inside))):
        a, b = 100 * x[m, 0].mean(), 100 * x[m, 1:].mean()
        print(f"| {name} | {label} | {m.sum()} | {a:.2f}% | {b:.2f}% | {a - b:+.2f} |")
