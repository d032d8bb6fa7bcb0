"""The verdict statistics cover at their nominal rate and follow rliable's definitions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from metapg_gp.scoring import stats


def _coverage(n: int, reps: int = 2000, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    mu, sigma = 0.6, 0.1
    hits = 0
    for _ in range(reps):
        iv = stats.mean_interval(rng.normal(mu, sigma, n))
        hits += iv.low <= mu <= iv.high
    return hits / reps


@pytest.mark.parametrize("n", [3, 10])
def test_mean_interval_covers_at_the_nominal_rate_for_normal_seeds(n: int) -> None:
    assert abs(_coverage(n) - 0.95) < 0.03


def test_paired_difference_covers_the_true_difference() -> None:
    rng = np.random.default_rng(1)
    hits, reps, n = 0, 2000, 10
    for _ in range(reps):
        seed_effect = rng.normal(0.0, 0.2, n)          # what a seed does to both rows
        x = 0.70 + seed_effect + rng.normal(0, 0.05, n)
        y = 0.65 + seed_effect + rng.normal(0, 0.05, n)
        iv = stats.paired_difference(x, y)
        hits += iv.low <= 0.05 <= iv.high
    assert abs(hits / reps - 0.95) < 0.03


def test_pairing_removes_the_shared_seed_effect() -> None:
    rng = np.random.default_rng(2)
    seed_effect = rng.normal(0, 0.3, 10)
    x, y = 0.1 + seed_effect, seed_effect
    assert stats.verdict(stats.paired_difference(x, y)) == "holds"
    assert stats.verdict(stats.paired_difference(y, x)) == "reversed"


def test_verdict_is_unresolved_when_the_interval_holds_zero() -> None:
    iv = stats.paired_difference([0.1, -0.1, 0.05], [0.0, 0.0, 0.0])
    assert stats.verdict(iv) == "unresolved at n = 3"


def test_one_seed_has_no_interval() -> None:
    iv = stats.mean_interval([0.5])
    assert iv.value == 0.5 and math.isnan(iv.low) and math.isnan(iv.high)
    assert stats.verdict(iv) == "unresolved at n = 1"


def test_paired_needs_equal_lengths() -> None:
    with pytest.raises(ValueError, match="one value per seed"):
        stats.paired_difference([1.0, 2.0], [1.0])


def test_std_is_the_population_std_of_the_fitness() -> None:
    from metapg_gp.scoring.fitness import stability_adjusted

    x = [0.2, 0.5, 0.9]
    assert stats.std(x) == pytest.approx(np.std(x))
    assert stability_adjusted(x) == pytest.approx(np.mean(x) - stats.std(x))


def test_rliable_definitions() -> None:
    assert stats.iqm([0, 1, 2, 3, 4, 5, 6, 100]) == pytest.approx(np.mean([2, 3, 4, 5]))
    assert stats.probability_of_improvement([2, 3], [1, 1]) == 1.0
    assert stats.probability_of_improvement([1, 1], [1, 1]) == 0.5
    assert stats.probability_of_improvement([0, 2], [1, 1]) == 0.5


def test_negated_interval_reads_the_difference_the_other_way() -> None:
    iv = stats.paired_difference([0.3, 0.4, 0.5], [0.1, 0.1, 0.2])
    assert stats.verdict(iv) == "holds" and stats.verdict(iv.negated()) == "reversed"
    assert (iv.negated().low, iv.negated().high) == (-iv.high, -iv.low)


def test_aggregates_equal_rliables() -> None:
    from rliable import metrics  # a dev requirement (setup.cfg)
    rng = np.random.default_rng(3)
    for n, m in ((3, 3), (4, 10), (10, 7)):
        x, y = rng.normal(0.6, 0.1, n), rng.normal(0.55, 0.1, m)
        assert stats.iqm(x) == pytest.approx(metrics.aggregate_iqm(x[:, None]))
        assert stats.probability_of_improvement(x, y) == pytest.approx(
            metrics.probability_of_improvement(x[:, None], y[:, None]))


def test_the_interval_ends_of_a_hand_computed_example() -> None:
    """x = (1, 2, 3, 6): mean 3, sample std sqrt(14/3) (ddof 1), t_3 = 3.182446...; half
    width t * s / sqrt(4)."""
    import math

    iv = stats.mean_interval([1.0, 2.0, 3.0, 6.0])
    half = 3.182446305284263 * math.sqrt(14 / 3) / 2
    assert iv.value == 3.0 and iv.n == 4
    assert iv.low == pytest.approx(3.0 - half, abs=1e-12)
    assert iv.high == pytest.approx(3.0 + half, abs=1e-12)
    d = stats.paired_difference([2.0, 3.0, 5.0], [1.0, 1.0, 1.0])  # differences 1, 2, 4
    half = 4.302652729911275 * math.sqrt(7 / 3) / math.sqrt(3)
    assert (d.value, d.low, d.high) == pytest.approx((7 / 3, 7 / 3 - half, 7 / 3 + half))


def test_a_zero_difference_is_unresolved_never_held() -> None:
    same = stats.paired_difference([0.5, 0.6, 0.7], [0.5, 0.6, 0.7])
    assert (same.low, same.high) == (0.0, 0.0)
    assert stats.verdict(same) == "unresolved at n = 3"
    touching = stats.Interval(0.1, 0.0, 0.2, 3)  # an interval that only touches 0
    assert stats.verdict(touching) == "unresolved at n = 3"
    assert stats.verdict(stats.Interval(-0.1, -0.2, 0.0, 3)) == "unresolved at n = 3"
    assert stats.verdict(stats.Interval(0.1, 1e-9, 0.2, 3)) == "holds"
    assert stats.verdict(stats.Interval(-0.1, -0.2, -1e-9, 3)) == "reversed"
