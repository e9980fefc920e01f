"""estim.evaluation.stats: bootstrap intervals, the paired bootstrap, coverage and summaries."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from estim.errors import InvalidInputError
from estim.evaluation.metrics import mahalanobis2
from estim.evaluation.stats import (
    bootstrap_distribution,
    bootstrap_interval,
    bootstrap_rmse_interval,
    coverage,
    median_of_resamples,
    paired_bootstrap,
    region_radius2,
    rms_of_resamples,
    summary_stats,
    wilson_interval,
)


def test_bootstrap_interval_of_the_mean_is_near_the_normal_one():
    rng = np.random.default_rng(3)
    x = rng.normal(10.0, 2.0, size=400)
    lo, hi = bootstrap_interval(x, lambda r: np.mean(r, axis=1), np.random.default_rng(4), n_boot=4000)
    half = 1.96 * x.std(ddof=1) / math.sqrt(x.size)
    assert lo < x.mean() < hi
    assert (hi - lo) / 2 == pytest.approx(half, rel=0.1)


def test_bootstrap_resamples_whole_runs_and_is_reproducible():
    x = np.arange(12.0).reshape(6, 2)  # a resample of rows keeps each row's two entries together
    d = bootstrap_distribution(x, lambda r: r[:, :, 1] - r[:, :, 0], np.random.default_rng(0), n_boot=5)
    assert d.shape == (5, 6) and (d == 1.0).all()
    a = bootstrap_distribution(x[:, 0], median_of_resamples, np.random.default_rng(9))
    assert np.array_equal(a, bootstrap_distribution(x[:, 0], median_of_resamples, np.random.default_rng(9)))
    with pytest.raises(InvalidInputError, match="at least one run"):
        bootstrap_distribution(np.array([]), median_of_resamples, np.random.default_rng(0))
    with pytest.raises(InvalidInputError, match="level"):
        bootstrap_interval(x[:, 0], median_of_resamples, np.random.default_rng(0), level=1.5)


def test_bootstrap_rmse_interval_is_the_rms_statistic():
    e = np.random.default_rng(1).normal(size=50)
    lo, hi = bootstrap_rmse_interval(e, np.random.default_rng(2))
    assert (lo, hi) == bootstrap_interval(e, rms_of_resamples, np.random.default_rng(2))
    assert lo < math.sqrt(np.mean(e**2)) < hi


def test_paired_bootstrap_sees_a_shift_and_no_shift():
    rng = np.random.default_rng(5)
    base = rng.gamma(2.0, 10.0, size=300)  # what both share: a wide spread between runs
    med, lo, hi = paired_bootstrap(base + 1.0 + rng.normal(0, 0.1, 300), base, np.random.default_rng(6))
    assert lo < med < hi and lo > 0.9 and hi < 1.1  # the pairing keeps the spread out of the interval
    assert paired_bootstrap(base, base, np.random.default_rng(6)) == (0.0, 0.0, 0.0)
    with pytest.raises(InvalidInputError, match="paired_bootstrap"):
        paired_bootstrap(np.array([]), np.array([]), np.random.default_rng(0))


def test_coverage_of_a_calibrated_gaussian_is_its_probability():
    rng = np.random.default_rng(8)
    cov = np.array([[4.0, 1.0], [1.0, 2.0]])
    d = rng.multivariate_normal(np.zeros(2), cov, size=4000)
    d2 = np.array([mahalanobis2(x, cov) for x in d])
    d2[::10] = np.nan  # runs without a prediction are left out
    assert coverage(d2, 2) == pytest.approx(0.95, abs=0.01)
    assert coverage(d2, 2, 0.5) == pytest.approx(0.5, abs=0.03)
    assert coverage(4 * d2, 2) < 0.8  # too small a covariance covers less
    assert coverage(np.full(3, np.nan), 2) is None
    assert region_radius2(2) == float(chi2.ppf(0.95, 2)) == pytest.approx(-2 * math.log(0.05))
    with pytest.raises(InvalidInputError, match="dof"):
        region_radius2(0)
    with pytest.raises(InvalidInputError, match="probability"):
        coverage(d2, 2, 1.0)


def test_summary_stats_leave_out_non_finite_values():
    s = summary_stats([1.0, np.nan, 3.0, 2.0, np.inf])
    assert s == {"n": 3, "median": 2.0, "mean": 2.0, "p90": pytest.approx(2.8)}
    assert summary_stats([np.nan]) == {"n": 0, "median": None, "mean": None, "p90": None}


def test_wilson_interval_is_symmetric_in_successes_and_failures():
    lo, hi = wilson_interval(3, 17)
    lo2, hi2 = wilson_interval(14, 17)
    assert (lo, hi) == pytest.approx((1 - hi2, 1 - lo2))
