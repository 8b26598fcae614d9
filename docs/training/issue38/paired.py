"""Paired comparison of policies flown on the same paths (issue 38).

    python docs/training/issue38/paired.py OUT.csv NAME=STORE.jsonl NAME=STORE.jsonl ...

Reads `wayfinder eval --store` outcome files, writes one CSV row per path (the path key and
each policy's success 0/1), prints each policy's rate with its 95% Wilson interval and every
pair's difference (first minus second) with a 95% normal interval on the per-path
differences, plus the discordant counts (McNemar's b, c).
"""
import csv
import json
import math
import sys


def wilson(k, n, z=1.96):
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return c - h, c + h


out, specs = sys.argv[1], sys.argv[2:]
names, outcome = [], {}
for spec in specs:
    name, path = spec.split("=", 1)
    names.append(name)
    for line in open(path):
        r = json.loads(line)
        outcome.setdefault(r["path"], {})[name] = int(bool(r["success"]))
keys = sorted(k for k, v in outcome.items() if len(v) == len(names))
with open(out, "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["path"] + names)
    for k in keys:
        w.writerow([k] + [outcome[k][n] for n in names])
n = len(keys)
print(f"{n} paths flown by all of {', '.join(names)}")
print("| policy | success | 95% Wilson |")
print("|---|---|---|")
for name in names:
    k = sum(outcome[p][name] for p in keys)
    lo, hi = wilson(k, n)
    print(f"| {name} | {100 * k / n:.2f}% ({k}/{n}) | [{100 * lo:.2f}, {100 * hi:.2f}] |")
print()
print("| pair (A - B) | difference | 95% paired interval | A only / B only |")
print("|---|---|---|---|")
for i, a in enumerate(names):
    for b in names[i + 1:]:
        d = [outcome[p][a] - outcome[p][b] for p in keys]
        m = sum(d) / n
        sd = math.sqrt(sum((x - m) ** 2 for x in d) / (n - 1))
        h = 1.96 * sd / math.sqrt(n)
        print(f"| {a} - {b} | {100 * m:+.2f} | [{100 * (m - h):+.2f}, {100 * (m + h):+.2f}] | "
              f"{d.count(1)} / {d.count(-1)} |")
