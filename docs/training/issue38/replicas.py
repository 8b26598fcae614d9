"""The 12-14 policy against the issue-24 seeds on test-like replicas and the fresh set
(issue 38): per set, each policy's rate, the paired difference 12-14 seed 0 minus the mean of
the three issue-24 seeds with a goal-clustered bootstrap interval (paths that share a goal
are resampled together: a test-like set has up to 5 paths per goal), and over the replicas
the mean and sd of that difference.

    python docs/training/issue38/replicas.py
"""
import csv
from pathlib import Path

import numpy as np

POLICIES = ["1214s0", "i24s0", "i24s1", "i24s2"]
SETS = ({f"test-like s{s}": f"tl{s}" for s in range(40, 46)}
        | {"fresh one-per-goal s38": "fresh-f150", "fresh one-per-goal s39": "fresh-f150s39",
           "neighborhood-s104 val (other layout)": "s104-val"})
HERE = Path(__file__).parent


def load(tag):
    """outcomes/TAG.csv (paired.py's per-path successes): (paths x policies), goal keys."""
    with open(HERE / "outcomes" / f"{tag}.csv") as f:
        rows = list(csv.DictReader(f))
    x = np.array([[float(r[p]) for p in POLICIES] for r in rows])
    goals = np.array([r["path"].split("->")[1] for r in rows])
    return x, goals


rng = np.random.default_rng(38)
print("| set | paths / goals | 12-14 s0 | i24 s0 | i24 s1 | i24 s2 | i24 mean | "
      "12-14 - i24 mean | 95% goal-bootstrap |")
print("|---|---|---|---|---|---|---|---|---|")
diffs, all_nh = [], []
for name, tag in SETS.items():
    x, goals = load(tag)
    d = x[:, 0] - x[:, 1:].mean(1)
    ug, inv = np.unique(goals, return_inverse=True)
    sums = np.bincount(inv, d)
    counts = np.bincount(inv)
    boot = []
    for _ in range(4000):
        pick = rng.integers(0, len(ug), len(ug))
        boot.append(sums[pick].sum() / counts[pick].sum())
    lo, hi = np.percentile(boot, [2.5, 97.5])
    rates = 100 * x.mean(0)
    if name.startswith("test-like"):
        diffs.append(100 * d.mean())
    if not name.startswith("neighborhood-s104"):
        all_nh.append(100 * d.mean())
    print(f"| {name} | {len(x)} / {len(ug)} | " + " | ".join(f"{r:.2f}%" for r in rates)
          + f" | {rates[1:].mean():.2f}% | {100 * d.mean():+.2f} | [{100 * lo:+.2f}, {100 * hi:+.2f}] |")
diffs = np.array(diffs)
print(f"\nover the {len(diffs)} test-like replicas: 12-14 s0 - i24 mean = {diffs.mean():+.2f} "
      f"(sd {diffs.std(ddof=1):.2f}, 95% t [{diffs.mean() - 2.571 * diffs.std(ddof=1) / np.sqrt(len(diffs)):+.2f}, "
      f"{diffs.mean() + 2.571 * diffs.std(ddof=1) / np.sqrt(len(diffs)):+.2f}]); "
      f"the committed test split (docs): 82.79 - 78.62 = +4.17")
all_nh = np.array(all_nh)
print(f"over all {len(all_nh)} neighborhood sets (6 test-like, 2 one-per-goal): "
      f"{all_nh.mean():+.2f} (sd {all_nh.std(ddof=1):.2f}, min {all_nh.min():+.2f}, "
      f"max {all_nh.max():+.2f})")

# each policy over the replicas, beside its one committed test figure (docs; not flown here)
TEST = {"1214s0": 82.79, "i24s0": 79.28, "i24s1": 77.93, "i24s2": 78.65}
per = np.array([100 * load(f"tl{s}")[0].mean(0) for s in range(40, 46)])
print("\n| policy | test-like replicas: mean | sd over 6 sets | Wilson sd at n=1110 | "
      "committed test split | test - replica mean |")
print("|---|---|---|---|---|---|")
for i, p in enumerate(POLICIES):
    m, sd = per[:, i].mean(), per[:, i].std(ddof=1)
    wsd = 100 * np.sqrt(m / 100 * (1 - m / 100) / 1110)
    print(f"| {p} | {m:.2f}% | {sd:.2f} | {wsd:.2f} | {TEST[p]:.2f}% | {TEST[p] - m:+.2f} |")
