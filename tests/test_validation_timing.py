"""Confidence intervals of the median frame time, ties, and the knee of a front."""
import math

import numpy as np
import pytest

from validation import pareto, timing


def test_median_interval_coverage_is_stated_and_honest():
    assert timing.median_ci([3.0, 1.0, 2.0])[2] == pytest.approx(0.75)   # [min, max] of 3
    lo, hi, cov = timing.median_ci(list(range(1, 7)))
    assert (lo, hi) == (1, 6) and cov == pytest.approx(1 - 2 / 64)
    lo, hi, cov = timing.median_ci(list(range(1, 26)))
    assert cov >= 0.95 and 1 < lo < 13 < hi < 25
    # the interval holds the true median of a skewed distribution at least 95 % of the time
    rng = np.random.default_rng(3)
    true = math.log(2)                                      # median of Exp(1)
    hits = [timing.median_ci(rng.exponential(size=15)) for _ in range(2000)]
    rate = np.mean([lo <= true <= hi for lo, hi, _ in hits])
    assert rate >= 0.95 - 0.015, rate


def test_tie_is_overlap_of_intervals():
    a = timing.summary([10, 10.5, 11, 10.2, 10.8, 10.4])
    b = timing.summary([10.9, 11.3, 11.6, 11.1, 11.8, 11.5])
    c = timing.summary([20, 21, 20.5, 20.2, 20.8, 20.4])
    assert timing.tie(a, b) and not timing.tie(a, c)


def test_knee_cheapest_within_tolerance():
    ms = [1.0, 2.0, 3.0, 10.0]
    err = [0.5, 0.105, 0.2, 0.1]
    assert pareto.knee(ms, err, 0.1) == 1                  # 0.105 <= 1.1 x 0.1, at 2 ms
    assert pareto.knee(ms, err, 0.01) == 3
    # a tie in time with the knee goes to the lower error
    assert pareto.knee([2.0, 2.1, 9.0], [0.108, 0.101, 0.1], 0.1,
                       tie=lambda i, j: {i, j} <= {0, 1}) == 1
    assert pareto.knee([2.0, 2.1, 9.0], [0.108, 0.101, 0.1], 0.1) == 0
    # ... but not for a gain within the error tie (2 %): the faster median stays
    assert pareto.knee([2.0, 3.0, 9.0], [0.1015, 0.101, 0.1], 0.1,
                       tie=lambda i, j: {i, j} <= {0, 1}) == 0
    assert pareto.knee([2.0, 3.0, 9.0], [0.1015, 0.101, 0.1], 0.1, tie=lambda i, j: True,
                       err_tie=0.0) == 2
    assert pareto.knee([np.nan], [0.1]) is None
