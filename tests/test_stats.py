"""The report's statistics over seeds are SciPy's (issue 31, item 8): BCa bootstrap intervals of the
mean (scipy.stats.bootstrap) and permutation tests of the difference of means
(scipy.stats.permutation_test), with the edge cases a study's report meets (one seed, equal values)."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import stats as scipy_stats

from fleet_ray.report.stats import bootstrap_ci, claim_verdict, permutation_test


def test_the_interval_is_scipys_bca_interval():
    x = np.random.default_rng(3).lognormal(0.0, 1.0, 15)  # skewed: BCa and the percentile interval differ
    mean, lo, hi = bootstrap_ci(x, 0.9, n_boot=4000, seed=7)
    ref = scipy_stats.bootstrap((x,), np.mean, n_resamples=4000, confidence_level=0.9, method="BCa",
                                rng=np.random.default_rng(7)).confidence_interval
    assert mean == pytest.approx(x.mean()) and (lo, hi) == pytest.approx((ref.low, ref.high), rel=1e-12)
    pct = scipy_stats.bootstrap((x,), np.mean, n_resamples=4000, confidence_level=0.9, method="percentile",
                                rng=np.random.default_rng(7)).confidence_interval
    assert abs(lo - pct.low) + abs(hi - pct.high) > 1e-3  # not the percentile interval it used to be


def test_the_95_interval_covers_a_normal_mean_in_90_to_99_percent_of_200_draws():
    rng = np.random.default_rng(2024)
    covered = sum(lo <= 3.0 <= hi for lo, hi in
                  (bootstrap_ci(rng.normal(3.0, 2.0, 20), 0.95, n_boot=2000, seed=k)[1:] for k in range(200)))
    assert 0.90 <= covered / 200 <= 0.99, covered / 200


def test_degenerate_samples_give_a_point_or_nan_without_warnings(recwarn):
    assert bootstrap_ci([]) == pytest.approx((math.nan,) * 3, nan_ok=True)
    assert bootstrap_ci([2.5]) == (2.5, 2.5, 2.5)
    assert bootstrap_ci([4.0, 4.0, 4.0]) == (4.0, 4.0, 4.0)  # BCa is 0 / 0 here
    mean, lo, hi = bootstrap_ci([1.0, float("nan"), 2.0])
    assert math.isnan(mean) and math.isnan(lo) and math.isnan(hi)
    assert not [w for w in recwarn.list if issubclass(w.category, RuntimeWarning)]


def test_a_planted_difference_is_rejected_and_equal_samples_are_not():
    rng = np.random.default_rng(11)
    a, b = rng.normal(0.0, 1.0, 10), rng.normal(1.5, 1.0, 10)  # 1.5 std apart, C(20, 10) splits: Monte Carlo
    assert permutation_test(a, b, "less") < 0.01 and permutation_test(a, b) < 0.02
    assert permutation_test(a, b, "greater") > 0.98
    assert permutation_test(a, a.copy()) == 1.0 and permutation_test(a, a.copy(), "greater") > 0.4
    same = [permutation_test(rng.normal(size=10), rng.normal(size=10), n_resamples=1000, seed=k) for k in range(100)]
    assert np.mean(np.asarray(same) <= 0.05) <= 0.12  # equal distributions: rejected at about the level only


def _exact_p(a, b, alternative):
    pooled, n = np.r_[a, b], len(a)
    obs = np.mean(a) - np.mean(b)
    diffs = [np.mean(pooled[list(i)]) - np.mean(np.delete(pooled, list(i)))
             for i in itertools.combinations(range(len(pooled)), n)]
    hit = {"greater": lambda d: d >= obs - 1e-12, "less": lambda d: d <= obs + 1e-12,
           "two-sided": lambda d: abs(d) >= abs(obs) - 1e-12}[alternative]
    return sum(map(hit, diffs)) / len(diffs)


@pytest.mark.parametrize("a, b", [([1.0, 2.0, 3.0], [5.0, 6.0, 7.0]), ([0.3], [0.1]), ([5.0], [1.0, 2.0, 3.0, 4.0]),
                                  ([1.0, 4.0], [2.0]), ([0.2, 0.5, 0.1, 0.9], [0.4, 0.3, 0.8])])
def test_small_samples_are_exact_over_every_split_one_seed_included(a, b):
    """A study stopped after its first seed compares one run with one: SciPy's independent test wants
    two values a sample, so those go through the orderings of the pooled values (same splits)."""
    for alternative in ("two-sided", "greater", "less"):
        assert permutation_test(a, b, alternative) == pytest.approx(_exact_p(a, b, alternative)), alternative
    assert claim_verdict([0.3], [0.1], "greater") == ("inconclusive", pytest.approx(0.5))
