"""How much does "best of k checkpoints on 450 validation paths" flatter a run? (issue 38)

    python docs/training/issue38/selection.py

For each issue-24 seed (and the 12-14 run, validated on its own 450 in-quadrant paths): the
validation accuracies after the curriculum reached its last level, their mean, spread and
max, the binomial sd of one 450-path measurement, and a Monte Carlo of the max of k
checkpoints whose true accuracy is the plateau mean (independent binomial draws: an upper
bound, the checkpoints share paths and are correlated), beside the measured optimism
val_best - fresh (fresh: the mean over the two 2,250-path one-per-goal sets none of them was selected
on; outcomes/fresh-f150*-paired.md), and the same with the validation set's extra difficulty
for a policy not chosen on it (the 12-14 policy: 80.00% on it, 81.11% on the fresh sets)
removed.
"""
import json

import numpy as np

# each policy on the two fresh one-per-goal sets (seeds 38 and 39, 2,250 paths each), mean
FRESH = {"i24 seed 0": (0.8080 + 0.7978) / 2, "i24 seed 1": (0.8009 + 0.7991) / 2,
         "i24 seed 2": (0.8267 + 0.8307) / 2, "12-14 seed 0": (0.8000 + 0.8222) / 2}
# the 12-14 policy, selected on neither, on the committed 450 validation paths (val450) and on
# the fresh sets: how much harder the validation set is than the fresh ones for a policy
# that was not chosen on it (one policy: +-2 points of noise)
HARDER = FRESH["12-14 seed 0"] - 0.8000
RUNS = {"i24 seed 0": "docs/training/issue24/seed0/metrics.jsonl",
        "i24 seed 1": "docs/training/issue24/seed1/metrics.jsonl",
        "i24 seed 2": "docs/training/issue24/seed2/metrics.jsonl",
        "12-14 seed 0": "docs/training/neighborhood-cpu-hour/metrics.jsonl"}
rng = np.random.default_rng(38)
print("| run | validations (all / at the last level) | plateau mean | plateau sd | binomial sd | "
      "max (reported) | max - plateau mean | MC E[max of k] - p | fresh (2 sets) | "
      "val max - fresh | the same, set difficulty removed |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
for name, path in RUNS.items():
    m = [json.loads(line) for line in open(path) if line.strip()]
    vals = [(d["env_steps"], d["level"], d["val_accuracy"]) for d in m if "val_accuracy" in d]
    top = max(lv for _, lv, _ in vals)
    late = np.array([a for _, lv, a in vals if lv == top])
    all_max = max(a for _, _, a in vals)
    p, k, n = late.mean(), len(late), 450
    sd_b = np.sqrt(p * (1 - p) / n)
    mc = rng.binomial(n, p, size=(20000, k)).max(1).mean() / n - p
    fresh = FRESH[name]
    other = name.startswith("12-14")  # validated on the 12-14 in-quadrant set
    note = " (its own in-quadrant val set)" if other else ""
    gap = "n/a" if other else f"{100 * (all_max - fresh):+.2f}"
    gap2 = "n/a" if other else f"{100 * (all_max - fresh + HARDER):+.2f}"
    print(f"| {name} | {len(vals)} / {k} | {100 * p:.2f}% | {100 * late.std(ddof=1):.2f} | "
          f"{100 * sd_b:.2f} | {100 * all_max:.2f}%{note} | {100 * (all_max - p):+.2f} | "
          f"{100 * mc:+.2f} | {100 * fresh:.2f}% | {gap} | {gap2} |")
