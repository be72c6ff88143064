"""Binomial intervals of success rates against the Wilson formula written out, and spreads that
are None (not zero) where they are undefined."""

from __future__ import annotations

import math

import pytest

from mopa_rl.eval.intervals import macro_interval, spread, wilson_interval

Z95 = 1.959963984540054  # the 97.5% normal quantile


def _wilson_by_hand(k: int, n: int) -> tuple[float, float]:
    """Wilson (1927): (p + z^2/2n +- z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n), in percent."""
    p, z2 = k / n, Z95**2
    centre = p + z2 / (2 * n)
    half = Z95 * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return 100 * (centre - half) / (1 + z2 / n), 100 * (centre + half) / (1 + z2 / n)


@pytest.mark.parametrize(("k", "n"), [(0, 10), (4, 10), (10, 10), (1, 1), (37, 50), (150, 300)])
def test_wilson_matches_the_formula(k: int, n: int) -> None:
    lo, hi = wilson_interval(k, n)
    want = _wilson_by_hand(k, n)
    assert lo == pytest.approx(want[0], abs=1e-9) and hi == pytest.approx(want[1], abs=1e-9)
    assert 0.0 <= lo <= 100 * k / n <= hi <= 100.0


def test_ten_episodes_leave_an_interval_about_fifty_points_wide() -> None:
    lo, hi = wilson_interval(4, 10)
    assert 50 < hi - lo < 55  # why a 10-episode table cannot rank recipes


def test_bad_counts_are_refused() -> None:
    for k, n in ((1, 0), (-1, 5), (6, 5)):
        with pytest.raises(ValueError, match=f"successes={k}, n={n}"):
            wilson_interval(k, n)
    with pytest.raises(ValueError, match="at least one"):
        macro_interval([])


def test_macro_interval_pools_equal_sizes_and_stratifies_unequal_ones() -> None:
    # Equal n per skill: the macro rate is the pooled rate, so its Wilson interval is the pooled one.
    assert macro_interval([(3, 10), (9, 10)]) == wilson_interval(12, 20)
    # Unequal n: normal interval of the stratified mean, var = sum p(1-p)/n / K^2.
    counts = [(3, 10), (40, 50)]
    mean = (0.3 + 0.8) / 2
    se = math.sqrt(0.3 * 0.7 / 10 + 0.8 * 0.2 / 50) / 2
    lo, hi = macro_interval(counts)
    assert lo == pytest.approx(100 * (mean - Z95 * se)) and hi == pytest.approx(
        100 * (mean + Z95 * se)
    )
    assert macro_interval([(0, 3), (0, 7)]) == (0.0, 0.0)  # clipped, no spread at p = 0


def test_spread_is_none_for_one_value_and_the_std_otherwise() -> None:
    assert spread([40.0]) is None and spread([]) is None
    assert spread([40.0, 60.0]) == pytest.approx(10.0)  # population std (runs)
    assert spread([40.0, 60.0], ddof=1) == pytest.approx(math.sqrt(200.0))  # sample std (seeds)
