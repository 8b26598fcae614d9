"""95% intervals: Wilson over episodes and Student's t over seeds, against hand-derived values."""

import math

import pytest

from wayfinder_jax.intervals import (
    ci95,
    format_over_seeds,
    format_rate,
    over_seeds,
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
