"""Rank statistics for the benchmark scripts (`val_test_rank.py`): average ranks with ties and
Spearman's rank correlation."""

from __future__ import annotations

import math

import numpy as np


def average_ranks(x) -> np.ndarray:
    """float64 `(n,)`: 1-based ranks of `x` `(n,)`, tied values sharing their mean rank."""
    x = np.asarray(x, np.float64).reshape(-1)
    order = np.argsort(x, kind="stable")
    xs = x[order]
    first = np.r_[True, xs[1:] != xs[:-1]]  # first element of each run of equal values
    starts = np.flatnonzero(first)
    ends = np.r_[starts[1:], len(x)]
    ranks = np.empty(len(x))
    ranks[order] = ((starts + ends + 1) / 2)[np.cumsum(first) - 1]
    return ranks


def spearman(a, b) -> float:
    """Spearman rank correlation of `(n,)` and `(n,)`, ties averaged (Pearson of the
    `average_ranks`); NaN when either is constant. ValueError on mismatched or n < 2."""
    a, b = np.asarray(a, np.float64).reshape(-1), np.asarray(b, np.float64).reshape(-1)
    if a.shape != b.shape or len(a) < 2:
        raise ValueError(f"spearman needs two sequences of the same length >= 2, got "
                         f"{len(a)} and {len(b)}")
    ra, rb = average_ranks(a) - (len(a) + 1) / 2, average_ranks(b) - (len(b) + 1) / 2
    denom = math.sqrt(float((ra * ra).sum() * (rb * rb).sum()))
    return float((ra * rb).sum() / denom) if denom > 0 else float("nan")
