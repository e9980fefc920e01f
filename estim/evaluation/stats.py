"""Statistics over runs: Wilson intervals of rates, bootstrap intervals, the coverage of a Gaussian region.

A rate k / n (throws caught) gets the Wilson score interval (Wilson 1927; Brown, Cai
and DasGupta 2001 recommend it over the normal interval for rates near 0 or 1). A
statistic of n runs (an RMSE, a median) gets a percentile-bootstrap interval
(Efron and Tibshirani 1993, ch. 13): the runs are resampled with replacement, the
statistic is computed on each resample, and the interval is the quantiles of those.
Two estimators scored on the same runs are compared by resampling the runs in pairs
(`paired_bootstrap`), which keeps what the runs share out of the interval.

Every random draw comes from the `rng` passed in, so an interval is reproducible from
its seed. Per-run metrics (RMSE, NEES, Mahalanobis distances) are
`estim.evaluation.metrics`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.stats import chi2

from estim.errors import InvalidInputError
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float, as_int, as_probability, to_float

Z_95 = 1.959963984540054  # the standard normal's 97.5 % quantile
N_BOOTSTRAP = 2000  # resamples of `bootstrap_interval` and `bootstrap_rmse_interval`
N_BOOTSTRAP_PAIRED = 10_000  # resamples of `paired_bootstrap`
MAX_BOOTSTRAP = 10_000_000  # more resamples than this is a typo (and an (n_boot, N) index array beyond memory)
MAX_DOF = 1_000_000_000  # the largest chi-square degrees of freedom (dimension x runs) the intervals take


def wilson_interval(k: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """The Wilson score interval of a rate k / n (Wilson 1927, eq. for the score test inverted).

    ``(p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)`` with p = k / n.
    """
    k = as_int(k, "k", min=0)
    n = as_int(n, "n", min=1)
    z = as_float(z, "z", positive=True)
    if k > n:
        raise InvalidInputError(f"wilson_interval needs 0 <= k <= n and n >= 1, got k={k}, n={n}")
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def bootstrap_distribution(values: ArrayLike, statistic: Callable[[FloatArray], FloatArray],
                           rng: np.random.Generator, n_boot: int = N_BOOTSTRAP) -> FloatArray:
    """The statistic of `n_boot` resamples (with replacement) of the runs `values` (N, ...).

    Parameters
    ----------
    values : array, shape (N, ...)
        One entry per run; resampling picks whole entries.
    statistic : callable
        Maps resamples (n_boot, N, ...) to one value each (n_boot,), along axis 1
        (e.g. ``lambda x: np.median(x, axis=1)``).
    rng : numpy.random.Generator
        The source of the resampling indices, drawn as one (n_boot, N) array.
    n_boot : int
        Number of resamples.

    Returns
    -------
    array, shape (n_boot,)
    """
    v = to_float(values, "values")
    if v.ndim < 1 or v.shape[0] == 0:
        raise InvalidInputError(f"a bootstrap needs at least one run, got shape {v.shape}")
    if not np.isfinite(v).all():
        raise InvalidInputError("a bootstrap needs finite values (leave the runs without one out)")
    n_boot = as_int(n_boot, "n_boot", min=1, max=MAX_BOOTSTRAP)
    if not isinstance(rng, np.random.Generator):
        raise InvalidInputError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if not callable(statistic):
        raise InvalidInputError(f"statistic must be a function of the resamples, got {type(statistic).__name__}")
    idx = rng.integers(0, v.shape[0], size=(n_boot, v.shape[0]))
    return np.asarray(statistic(v[idx]), dtype=np.float64)


def bootstrap_interval(values: ArrayLike, statistic: Callable[[FloatArray], FloatArray],
                       rng: np.random.Generator, n_boot: int = N_BOOTSTRAP,
                       level: float = 0.95) -> tuple[float, float]:
    """Percentile-bootstrap interval of `statistic` over the runs `values` (`bootstrap_distribution`):
    the (1 -+ level)/2 quantiles of the resampled statistic."""
    level = as_probability(level, "level")
    stats = bootstrap_distribution(values, statistic, rng, n_boot)
    lo, hi = np.quantile(stats, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def rms_of_resamples(resamples: FloatArray) -> FloatArray:
    """The RMS of each resample (n_boot, N) of scalar errors: ``sqrt(mean(e^2))`` along axis 1."""
    return np.sqrt(np.mean(resamples**2, axis=1))


def median_of_resamples(resamples: FloatArray) -> FloatArray:
    """The median of each resample (n_boot, N) along axis 1."""
    return np.median(resamples, axis=1)


def bootstrap_rmse_interval(errors_m: FloatArray, rng: np.random.Generator, n_boot: int = N_BOOTSTRAP,
                            level: float = 0.95) -> tuple[float, float]:
    """Percentile-bootstrap interval of the RMSE of `errors_m` (N,) [m]: resample the
    throws with replacement `n_boot` times and take the RMSE's (1 -+ level)/2 quantiles."""
    e = to_float(errors_m, "errors_m")
    if e.ndim != 1 or e.size == 0 or not np.isfinite(e).all():
        raise InvalidInputError("errors_m must be a non-empty (N,) array of finite errors")
    return bootstrap_interval(e, rms_of_resamples, rng, n_boot, level)


def paired_bootstrap(a: ArrayLike, b: ArrayLike, rng: np.random.Generator,
                     n_boot: int = N_BOOTSTRAP_PAIRED) -> tuple[float, float, float]:
    """Median of a - b and its 95 % percentile-bootstrap interval, resampling the runs in pairs.

    Parameters
    ----------
    a, b : array, shape (N,)
        Two scores of the same N runs (e.g. the errors of two predictors on the same shots).

    Returns
    -------
    (median, lo, hi) : float
        The median of the differences and the 2.5 % and 97.5 % percentiles of the
        resampled medians.
    """
    fa, fb = to_float(a, "a"), to_float(b, "b")
    if fa.ndim != 1 or fa.shape != fb.shape or fa.size == 0:
        raise InvalidInputError(f"paired_bootstrap needs two (N,) arrays of one length N >= 1, got shapes "
                                f"{fa.shape} and {fb.shape}")
    diff = fa - fb
    meds = bootstrap_distribution(diff, median_of_resamples, rng, n_boot)
    lo, hi = np.percentile(meds, [2.5, 97.5])
    return float(np.median(diff)), float(lo), float(hi)


def summary_stats(values: ArrayLike) -> dict[str, Any]:
    """Count, median, mean and 90th percentile of the finite `values` (NaN entries are left out).

    Returns ``{"n": int, "median", "mean", "p90"}``; with no finite value the three
    statistics are None (the form of a JSON report).
    """
    if values is None:
        raise InvalidInputError("summary_stats needs an array of values, got None")
    x = np.ravel(to_float(values, "values"))
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"n": 0, "median": None, "mean": None, "p90": None}
    return {"n": int(x.size), "median": float(np.median(x)), "mean": float(np.mean(x)),
            "p90": float(np.percentile(x, 90))}


def region_radius2(dof: int, probability: float = 0.95) -> float:
    """The squared Mahalanobis radius of the Gaussian region of `dof` dimensions that holds `probability`."""
    dof = as_int(dof, "dof", min=1, max=MAX_DOF)
    probability = as_probability(probability, "probability")
    return float(chi2.ppf(probability, dof))


def coverage(d2: ArrayLike, dof: int, probability: float = 0.95) -> float | None:
    """Fraction of runs whose truth lies inside the predicted Gaussian region holding `probability`.

    Parameters
    ----------
    d2 : array, shape (N,)
        Squared Mahalanobis distances of the truths under the predictions
        (`estim.evaluation.metrics.mahalanobis2`); NaN entries (no prediction) are left out.
    dof : int
        Dimension of the region.

    Returns
    -------
    float or None
        Near `probability` for a calibrated predictor; None when no entry is finite.
    """
    if d2 is None:
        raise InvalidInputError("coverage needs the squared distances d2 (N,), got None")
    d = np.ravel(to_float(d2, "d2"))
    if (d < 0).any():
        raise InvalidInputError("d2 are squared distances: they cannot be negative")
    r2 = region_radius2(dof, probability)
    ok = np.isfinite(d)
    if not ok.any():
        return None
    return float(np.mean(d[ok] <= r2))
