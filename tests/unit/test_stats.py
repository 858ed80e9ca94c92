"""swarm/analysis/stats.py against the printed tables."""

from __future__ import annotations

import pytest

from swarm.analysis.stats import mean_interval, t_quantile, wilson_interval

# Student's t, two-sided 95 % (upper 2.5 %), from any statistics table.
T_975 = {
    1: 12.706,
    2: 4.303,
    3: 3.182,
    4: 2.776,
    5: 2.571,
    9: 2.262,
    19: 2.093,
    29: 2.045,
    120: 1.980,
}


@pytest.mark.parametrize(("df", "t"), sorted(T_975.items()))
def test_t_quantiles_are_the_table(df: int, t: float) -> None:
    assert t_quantile(0.025, df) == pytest.approx(t, abs=5e-4)


def test_mean_interval_by_hand() -> None:
    """1, 2, 3: mean 2, sd 1, half-width 4.30265 / sqrt 3 = 2.48414."""
    mean, low, high = mean_interval([1.0, 2.0, 3.0])
    assert mean == 2.0
    assert (low, high) == pytest.approx((2 - 2.48414, 2 + 2.48414), abs=1e-4)
    assert mean_interval([5.0]) == (5.0, None, None)
    assert mean_interval([]) == (None, None, None)
    assert mean_interval([4.0, 4.0]) == (4.0, 4.0, 4.0)


def test_wilson_by_hand() -> None:
    """3 of 3: (n / (n + z^2), 1) = (0.43850, 1); 0 of 10: (0, 0.27753)."""
    assert wilson_interval(3, 3) == pytest.approx((0.43850, 1.0), abs=1e-5)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.27753), abs=1e-5)
