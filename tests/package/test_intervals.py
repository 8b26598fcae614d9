"""95% intervals: Wilson over episodes and Student's t over seeds, against hand-derived values."""

import math

import numpy as np
import pytest

from wayfinder_jax.base.intervals import (
    ci95,
    clustered_ci95,
    clustered_wilson,
    format_over_seeds,
    format_rate,
    over_seeds,
    paired_difference,
    t_quantile,
    wilson,
)


def test_wilson_by_hand():
    # 919 of 1,110 (82.79%): z^2/n = 0.0034608, centre = (0.827928 + 0.0017304) / 1.0034608
    # = 0.826797, half = 1.959964 / 1.0034608 * sqrt(0.827928 * 0.172072 / 1110
    # + 3.841459 / (4 * 1110^2)) = 0.022195
    lo, hi = wilson(919, 1110)
    assert lo == pytest.approx(0.826797 - 0.022195, abs=2e-6)
    assert hi == pytest.approx(0.826797 + 0.022195, abs=2e-6)
    # 1 of 2: the centre stays 0.5, half = 1.959964 / 2.920729 * sqrt(0.125 + 0.240091)
    assert wilson(1, 2) == pytest.approx((0.5 - 0.405469, 0.5 + 0.405469), abs=1e-6)
    # 0 and n successes: exact ends, the other end z^2 / (n + z^2)
    assert wilson(0, 10) == (0.0, pytest.approx(3.841459 / 13.841459, abs=1e-6))
    assert wilson(10, 10) == (pytest.approx(10 / 13.841459, abs=1e-6), 1.0)
    assert wilson(0, 0) is None and ci95(0, 0) is None
    assert ci95(919, 1110) == [lo, hi]


def test_wilson_is_narrower_with_more_episodes_and_holds_the_rate():
    previous = 1.0
    for n in (10, 100, 1000, 10000):
        lo, hi = wilson(n // 4, n)
        assert lo < 0.25 < hi and hi - lo < previous
        previous = hi - lo


@pytest.mark.parametrize("bad", [(-1, 5), (6, 5), (1, -1)])
def test_wilson_rejects_impossible_counts(bad):
    with pytest.raises(ValueError, match="0 <= successes <= n"):
        wilson(*bad)


def test_t_quantile_closed_forms():
    # df = 1 is Cauchy: tan(pi (p - 1/2)); df = 2: (2p - 1) sqrt(2 / (4 p (1 - p)))
    assert t_quantile(0.975, 1) == pytest.approx(math.tan(math.pi * 0.475), rel=1e-6)
    assert t_quantile(0.975, 2) == pytest.approx(0.95 * math.sqrt(2 / (4 * 0.975 * 0.025)),
                                                 rel=1e-6)
    # many degrees of freedom approach the normal quantile from above
    assert 1.959964 < t_quantile(0.975, 1000) < 1.9624
    with pytest.raises(ValueError):
        t_quantile(0.4, 3)


def test_over_seeds_t_interval_by_hand():
    # mean 0.837, sd = sqrt(((-0.009)^2 + 0.011^2 + (-0.002)^2) / 2) = 0.0101489,
    # t(0.975, 2) = 4.302653: half = 4.302653 * 0.0101489 / sqrt(3) = 0.0252112
    s = over_seeds([0.828, 0.848, 0.835])
    assert s["method"] == "t" and s["n"] == 3
    assert s["mean"] == pytest.approx(0.837)
    assert (s["lo"], s["hi"]) == pytest.approx((0.837 - 0.0252112, 0.837 + 0.0252112), abs=1e-6)
    assert format_over_seeds(s) == "83.70% [81.18, 86.22] (t, 3 seeds)"


def test_over_seeds_fewer_than_three_is_the_min_max():
    s = over_seeds([0.80, 0.86])
    assert s == {"mean": pytest.approx(0.83), "lo": 0.80, "hi": 0.86, "method": "min-max",
                 "n": 2}
    assert over_seeds([0.5])["method"] == "min-max"
    with pytest.raises(ValueError, match="finite rates"):
        over_seeds([])
    with pytest.raises(ValueError, match="finite rates"):
        over_seeds([0.5, float("nan")])


def test_format_rate():
    assert format_rate(0.827928, [0.804602, 0.848992]) == "82.79% [80.46, 84.90]"
    assert format_rate(0.0118, [0.009863, 0.014112], "-") == "-1.18% [0.99, 1.41]"
    assert format_rate(None, None) == "-"
    assert format_rate(0.5, None) == "50.00%"


def test_clustered_wilson_by_hand():
    # goals A: [1, 1], B: [0, 0], C: [1, 0]: p = 0.5, n = 6; residual sums per goal 1, -1, 0,
    # robust variance 3/2 x 2 / 36 = 1/12, binomial 0.25 / 6 = 1/24: deff 2, n_eff 3.
    # Wilson at p = 0.5, n = 3: centre 0.5, half = 1.959964 / (1 + 3.841459 / 3)
    # x sqrt(0.25 / 3 + 3.841459 / 36) = 0.859450 x 0.435936 = 0.374666
    success = [1, 1, 0, 0, 1, 0]
    goals = ["A", "A", "B", "B", "C", "C"]
    lo, hi = clustered_wilson(success, goals)
    assert lo == pytest.approx(0.5 - 0.374666, abs=2e-6)
    assert hi == pytest.approx(0.5 + 0.374666, abs=2e-6)
    assert clustered_ci95(success, goals) == [lo, hi]
    # one episode per goal: only the small-sample factor G / (G - 1) = 6/5 remains, n_eff 5;
    # half = 1.959964 / (1 + 3.841459 / 5) x sqrt(0.05 + 3.841459 / 100) = 0.329577
    independent = [f"g{i}" for i in range(6)]
    assert clustered_wilson(success, independent) == pytest.approx((0.5 - 0.329577,
                                                                    0.5 + 0.329577), abs=2e-6)
    # goals as (x, y) pairs, as episodes' goals are
    pairs = [(0, 1), (0, 1), (2, 3), (2, 3), (4, 5), (4, 5)]
    assert clustered_wilson(success, pairs) == pytest.approx((lo, hi))
    # all successes: the effective number is the number of goals (3): z^2 / (3 + z^2) below 1
    assert clustered_wilson([1] * 6, goals) == (pytest.approx(3 / (3 + 3.841459), abs=1e-6), 1.0)
    assert clustered_wilson([], []) is None


def test_clustered_wilson_widens_with_clustering_and_refuses_bad_input():
    rng = np.random.default_rng(0)
    goal_rate = rng.uniform(0, 1, 200)              # each goal its own success rate
    goals = np.repeat(np.arange(200), 5)
    success = (rng.uniform(size=1000) < goal_rate[goals]).astype(int)
    lo, hi = clustered_wilson(success, goals)
    wlo, whi = wilson(int(success.sum()), 1000)
    assert lo < wlo and hi > whi and lo < success.mean() < hi
    with pytest.raises(ValueError, match="0/1"):
        clustered_wilson([0, 2], ["a", "b"])
    with pytest.raises(ValueError, match="cluster labels"):
        clustered_wilson([0, 1], ["a"])


def test_paired_difference_by_hand():
    # a - b per path: [1, 0, 0, 1, -1, 1], goals A A B B C C: mean 1/3; residuals per goal
    # (1 - 1/3 + 0 - 1/3) = 1/3, (0 - 1/3 + 1 - 1/3) = 1/3, (-1 - 1/3 + 1 - 1/3) = -2/3;
    # variance 3/2 x (1/9 + 1/9 + 4/9) / 36 = 1/36, se 1/6; t(0.975, 2) = 4.302653
    a = [1, 0, 0, 1, 0, 1]
    b = [0, 0, 0, 0, 1, 0]
    goals = ["A", "A", "B", "B", "C", "C"]
    d = paired_difference(a, b, goals)
    assert d["mean"] == pytest.approx(1 / 3)
    assert d["lo"] == pytest.approx(1 / 3 - 4.302653 / 6, abs=1e-5)
    assert d["hi"] == pytest.approx(1 / 3 + 4.302653 / 6, abs=1e-5)
    assert (d["n"], d["goals"]) == (6, 3)
    same = paired_difference(a, a, goals)
    assert (same["mean"], same["lo"], same["hi"]) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="at least one"):
        paired_difference([], [], [])
