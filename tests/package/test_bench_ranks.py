"""`bench/ranks.py`: average ranks with ties and Spearman's rank correlation, by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.ranks import average_ranks, spearman


def test_average_ranks_and_spearman():
    np.testing.assert_array_equal(average_ranks([10, 20, 20, 5]), [2, 3.5, 3.5, 1])
    np.testing.assert_array_equal(average_ranks([7, 7, 7]), [2, 2, 2])
    # no ties: 1 - 6 * sum(d^2) / (n (n^2 - 1)) = 1 - 6 * 4 / 120
    assert spearman([1, 2, 3, 4, 5], [2, 1, 4, 3, 5]) == pytest.approx(0.8)
    # ties in b: ranks [1, 2, 3.5, 5, 3.5]; covariance 8, variances 10 and 9.5
    assert spearman([1, 2, 3, 4, 5], [5, 6, 7, 8, 7]) == pytest.approx(8 / math.sqrt(95))
    assert spearman([0.1, 0.5, 0.3], [3, 1, 2]) == pytest.approx(-1.0)
    # ranks [1, 4, 2, 3] and [1, 3, 2, 4]: 1 - 6 * 2 / (4 * 15)
    assert spearman([0.2, 0.9, 0.4, 0.8], [10, 30, 20, 40]) == pytest.approx(0.8)
    assert math.isnan(spearman([1, 1, 1], [1, 2, 3]))
    with pytest.raises(ValueError, match="same length >= 2"):
        spearman([1, 2, 3], [1, 2])
