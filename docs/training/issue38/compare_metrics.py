"""Compare two metrics.jsonl files line by line, ignoring wall_s (issue 38).

    python docs/training/issue38/compare_metrics.py REFERENCE.jsonl RUN.jsonl

Prints the number of identical chunks, the first chunk where any value differs (and which
keys), and the count of validation lines among the identical ones.
"""
import json
import sys

IGNORE = {"wall_s"}


def lines(path):
    out = []
    for line in open(path):
        line = line.strip()
        if line:
            try:
                out.append(json.loads(line))
            except ValueError:
                pass
    return out


def main(ref_path, run_path):
    ref, run = lines(ref_path), lines(run_path)
    n_val = 0
    for i, (a, b) in enumerate(zip(ref, run)):
        a2 = {k: v for k, v in a.items() if k not in IGNORE}
        b2 = {k: v for k, v in b.items() if k not in IGNORE}
        if a2 != b2:
            keys = sorted(k for k in set(a2) | set(b2) if a2.get(k) != b2.get(k))
            print(f"identical chunks: {i} of {min(len(ref), len(run))} compared "
                  f"({n_val} with validation); first difference at chunk {a.get('chunk')}: "
                  f"keys {keys}")
            for k in keys[:6]:
                print(f"  {k}: ref {str(a.get(k))[:120]}  run {str(b.get(k))[:120]}")
            return 1
        n_val += "val_accuracy" in a
    print(f"identical chunks: {min(len(ref), len(run))} of {min(len(ref), len(run))} compared "
          f"({n_val} with validation); no difference (ref {len(ref)} lines, run {len(run)})")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
