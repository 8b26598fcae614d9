"""95% intervals for the rates we print: goal-clustered and Wilson over episodes, Student's t
over seeds, and paired differences.

    lo, hi = wilson(919, 1110)                  # one run: successes of n episodes
    lo, hi = clustered_wilson(success, goals)   # the same, paths that share a goal correlated
    d = paired_difference(a, b, goals)          # A - B on the same paths: {"mean", "lo", "hi", ...}
    seeds = over_seeds([0.828, 0.848, 0.835])   # several runs: {"mean", "lo", "hi", "method", "n"}
    text = format_rate(0.828, (lo, hi))         # '82.79% [80.46, 84.90]'

One run's rate is a binomial proportion, so its interval is Wilson's score interval (it stays
inside [0, 1] and is sound at 0 and n successes, where the normal interval collapses). Over
seeds the mean of the per-seed rates gets Student's t interval (n - 1 degrees of freedom),
which needs at least 3 seeds to say anything; with 1 or 2 the range is the min-max of the
seeds and `method` says so.

Paths that share a goal are not independent (a test split's 1,110 paths come from 224-292
goals, and a few goals hold many failures), so a run's rate also gets a goal-clustered
interval: Wilson's interval at the effective number of episodes n / deff, where the design
effect deff is the cluster-robust (sandwich) variance of the mean over the binomial one,
never below 1; at 0 or n successes (no variance to measure) the effective number is the
number of goals. A paired difference of two runs on the same paths gets the cluster-robust
standard error of the mean per-path difference and Student's t with goals - 1 degrees of
freedom. Pure Python and NumPy: `import wayfinder_jax.base.intervals` needs
no JAX.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

CONFIDENCE = 0.95
Z_95 = 1.959963984540054
"""The standard normal's 0.975 quantile."""
MIN_SEEDS_FOR_T = 3


def wilson(successes: int, n: int, z: float = Z_95) -> tuple[float, float] | None:
    """Wilson score interval `(lo, hi)` of `successes` in `n` trials (None when n = 0)."""
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"wilson needs 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return None
    lo, hi = _wilson_at(successes / n, n, z)
    # exact ends: no rounding residue at 0 and n successes
    return (0.0 if successes == 0 else lo), (1.0 if successes == n else hi)


def _wilson_at(p: float, n: float, z: float = Z_95) -> tuple[float, float]:
    """Wilson's score interval of a proportion `p` observed over `n` (> 0, any real) trials."""
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def _cluster_sums(values: np.ndarray, clusters: Sequence) -> np.ndarray:
    """Sum of `values` (n,) within each cluster label of `clusters` (n,): (G,)."""
    _, index = np.unique(np.asarray(clusters), return_inverse=True, axis=0)
    return np.bincount(index.reshape(-1), weights=values)


def _robust_variance(values: np.ndarray, clusters: Sequence) -> tuple[float, int]:
    """The cluster-robust variance of the mean of `values` (n,) and the number of clusters G:
    G / (G - 1) x sum over clusters of (sum of residuals)^2 / n^2 (0 when G = 1)."""
    n = values.size
    sums = _cluster_sums(values - values.mean(), clusters)
    g = sums.size
    return (0.0 if g < 2 else g / (g - 1) * float(np.sum(sums * sums)) / (n * n)), g


def _checked(values, clusters, what: str) -> np.ndarray:
    v = np.asarray(values, float).reshape(-1)
    if len(clusters) != v.size:
        raise ValueError(f"{what}: {v.size} values but {len(clusters)} cluster labels")
    if not np.isfinite(v).all():
        raise ValueError(f"{what} needs finite values")
    return v


def clustered_wilson(successes: Sequence, clusters: Sequence) -> tuple[float, float] | None:
    """Goal-clustered 95% interval `(lo, hi)` of a success rate: `successes` (n,) 0/1 per
    episode, `clusters` (n,) or (n, k) the label of each episode's goal (None when n = 0).
    Wilson's interval at n / deff (module docstring); with one episode per goal, Wilson's at
    n (G - 1) / G, the small-sample factor of the robust variance."""
    y = _checked(successes, clusters, "clustered_wilson")
    if y.size == 0:
        return None
    if ((y != 0) & (y != 1)).any():
        raise ValueError("clustered_wilson needs 0/1 successes")
    p, n = float(y.mean()), y.size
    variance, goals = _robust_variance(y, clusters)
    binomial = p * (1 - p) / n
    n_eff = goals if binomial == 0 else n / max(1.0, variance / binomial)
    lo, hi = _wilson_at(p, n_eff)
    return (0.0 if p == 0 else lo), (1.0 if p == 1 else hi)


def clustered_ci95(successes: Sequence, clusters: Sequence) -> list[float] | None:
    """`clustered_wilson` as a JSON-ready `[lo, hi]` list (None when there are no episodes)."""
    interval = clustered_wilson(successes, clusters)
    return None if interval is None else [float(interval[0]), float(interval[1])]


def paired_difference(a: Sequence, b: Sequence, clusters: Sequence) -> dict:
    """Mean of a - b over the same episodes (`a`, `b`, `clusters` (n,)) with its goal-clustered
    95% interval: keys mean, lo, hi, n, goals. The interval is the mean +- t(goals - 1) x the
    cluster-robust standard error; with one goal it is the mean alone."""
    x = _checked(a, clusters, "paired_difference a")
    d = x - _checked(b, clusters, "paired_difference b")
    if d.size == 0:
        raise ValueError("paired_difference needs at least one episode")
    mean = float(d.mean())
    variance, goals = _robust_variance(d, clusters)
    half = 0.0 if goals < 2 else t_quantile(0.5 + CONFIDENCE / 2, goals - 1) * math.sqrt(variance)
    return {"mean": mean, "lo": mean - half, "hi": mean + half, "n": int(d.size),
            "goals": int(goals)}


def _t_cdf_from_zero(x: float, df: int) -> float:
    """P(0 <= T <= x) for Student's t with `df` degrees of freedom (Simpson's rule)."""
    log_c = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)
    t = np.linspace(0.0, x, 4001)
    pdf = np.exp(log_c - (df + 1) / 2 * np.log1p(t * t / df))
    h = x / 4000
    return float(h / 3 * (pdf[0] + pdf[-1] + 4 * pdf[1:-1:2].sum() + 2 * pdf[2:-1:2].sum()))


def t_quantile(p: float, df: int) -> float:
    """Student's t quantile at `p` in (0.5, 1) for `df` >= 1 degrees of freedom (bisection on
    the CDF; accurate to about 1e-6, enough for an interval printed to 0.01 points)."""
    if not 0.5 < p < 1 or df < 1:
        raise ValueError(f"t_quantile needs 0.5 < p < 1 and df >= 1, got p={p}, df={df}")
    lo, hi = 0.0, 1.0
    while _t_cdf_from_zero(hi, df) < p - 0.5:
        hi *= 2
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if _t_cdf_from_zero(mid, df) < p - 0.5 else (lo, mid)
    return (lo + hi) / 2


def over_seeds(values: Sequence[float]) -> dict:
    """The mean of per-seed rates and its range: Student's t 95% interval with >= 3 seeds
    (`method` "t"), else the seeds' min-max (`method` "min-max"). Keys: mean, lo, hi,
    method, n."""
    v = np.asarray([float(x) for x in values], float)
    if v.size == 0 or not np.isfinite(v).all():
        raise ValueError(f"over_seeds needs finite rates, got {list(values)}")
    mean = float(v.mean())
    if v.size < MIN_SEEDS_FOR_T:
        return {"mean": mean, "lo": float(v.min()), "hi": float(v.max()),
                "method": "min-max", "n": int(v.size)}
    half = float(t_quantile(0.5 + CONFIDENCE / 2, v.size - 1) * v.std(ddof=1)
                 / math.sqrt(v.size))
    return {"mean": mean, "lo": mean - half, "hi": mean + half, "method": "t",
            "n": int(v.size)}


def ci95(successes: int, n: int) -> list[float] | None:
    """`[lo, hi]` Wilson interval as a JSON-ready list (None when n = 0): the value of every
    `<rate>_ci95` key beside a rate in our summaries."""
    interval = wilson(int(successes), int(n))
    return None if interval is None else [float(interval[0]), float(interval[1])]


def format_rate(rate: float | None, ci: Sequence[float] | None, sign: str = "") -> str:
    """'82.79% [80.46, 84.90]' (percent, the interval in points); '-' for no rate."""
    if rate is None:
        return "-"
    text = f"{sign}{100 * rate:.2f}%"
    return text if ci is None else f"{text} [{100 * ci[0]:.2f}, {100 * ci[1]:.2f}]"


def format_over_seeds(summary: dict) -> str:
    """'83.10% [80.92, 85.28] (t, 3 seeds)' from `over_seeds`."""
    return (f"{format_rate(summary['mean'], (summary['lo'], summary['hi']))} "
            f"({summary['method']}, {summary['n']} seeds)")
