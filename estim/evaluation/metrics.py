"""Estimation metrics: RMSE, NEES and NIS with their chi-square intervals, efficiency, errors in a plane.

Each function takes plain arrays (errors, covariances) and returns a number or an
array, so the comparison harness, the catch, the sweep and the measured-flight
benchmark compute the same quantity the same way. Intervals and rates over runs
(Wilson, bootstrap, coverage) are `estim.evaluation.stats`.

The consistency checks follow Bar-Shalom, Li and Kirubarajan (2001, ch. 5.4):
for n independent runs of a consistent estimator of a d-dimensional quantity,
n times the average NEES is chi-square distributed with n d degrees of freedom,
so its two-sided interval is ``chi2.ppf([a/2, 1 - a/2], n d) / n``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.stats import chi2

from estim.errors import InvalidInputError
from estim.evaluation.stats import MAX_DOF
from estim.geometry.plane import Plane
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float, as_int, as_probability, to_float

if TYPE_CHECKING:
    from estim.ballistic.crossing import Crossing


def rmse(errors: ArrayLike) -> float:
    """Root-mean-square of the norms of error vectors (N, d) (or of scalars (N,))."""
    e = to_float(errors, "errors")
    if e.ndim not in (1, 2):
        raise InvalidInputError(f"rmse needs errors (N,) or (N, d), got shape {e.shape}")
    if e.ndim == 1:
        e = e[:, None]
    if e.size == 0 or not np.isfinite(e).all():
        raise InvalidInputError("rmse needs a non-empty array of finite errors")
    scale = float(np.max(np.abs(e)))
    if scale == 0.0:
        return 0.0
    if 1e-150 < scale < 1e150:                      # the squares cannot overflow nor underflow
        return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    return scale * float(np.sqrt(np.mean(np.sum((e / scale) ** 2, axis=1))))


def nees(errors: ArrayLike, covariances: ArrayLike) -> FloatArray:
    """Normalised estimation error squared e^T P^-1 e per run: errors (N, d), covariances (N, d, d)."""
    e = to_float(errors, "errors")
    P = to_float(covariances, "covariances")
    if e.ndim != 2 or P.shape != (e.shape[0], e.shape[1], e.shape[1]):
        raise InvalidInputError(f"nees needs errors (N, d) and covariances (N, d, d), got {e.shape} and {P.shape}")
    if np.isinf(e).any() or np.isinf(P).any():
        raise InvalidInputError("nees needs finite errors and covariances (NaN marks a run without one)")
    try:
        return np.einsum("ni,ni->n", e, np.linalg.solve(P, e[..., None])[..., 0])
    except np.linalg.LinAlgError:
        raise InvalidInputError("nees: a covariance is singular (not positive definite)") from None


def mahalanobis2(deviation: ArrayLike, covariance: ArrayLike) -> float:
    """Squared Mahalanobis distance d^T C^-1 d of one deviation d (d,) under a covariance C (d, d).

    The NEES of a single run; for a Gaussian of that covariance it is chi-square with d
    degrees of freedom, so ``mahalanobis2 <= chi2.ppf(p, d)`` tests whether the deviation
    lies inside the region that holds a fraction p (`estim.evaluation.stats.coverage`).
    """
    d = to_float(deviation, "deviation")
    C = to_float(covariance, "covariance")
    if d.ndim != 1 or C.shape != (d.size, d.size) or d.size == 0:
        raise InvalidInputError(f"mahalanobis2 needs a deviation (d,) and a covariance (d, d), got shapes {d.shape} "
                                f"and {C.shape}")
    if not (np.isfinite(d).all() and np.isfinite(C).all()):
        raise InvalidInputError("mahalanobis2 needs a finite deviation and covariance")
    try:
        return float(d @ np.linalg.solve(C, d))
    except np.linalg.LinAlgError:
        raise InvalidInputError("mahalanobis2: the covariance is singular (not positive definite)") from None


def nis(innovations: ArrayLike, covariances: ArrayLike) -> FloatArray:
    """Normalised innovation squared nu^T S^-1 nu (same algebra as `nees`)."""
    return nees(innovations, covariances)


@dataclass(frozen=True)
class ChiSquareCheck:
    """Average of n chi-square(d) statistics and its two-sided interval."""

    mean: float
    lower: float
    upper: float
    dof: int
    n: int
    probability: float

    @property
    def inside(self) -> bool:
        return self.lower <= self.mean <= self.upper

    def __str__(self) -> str:
        return (f"{self.mean:.3f} (d = {self.dof}, n = {self.n}; {100 * self.probability:.0f} % interval "
                f"[{self.lower:.3f}, {self.upper:.3f}] {'inside' if self.inside else 'OUTSIDE'})")


def chi2_mean_interval(dof: int, n: int, probability: float = 0.95) -> tuple[float, float]:
    """The two-sided `probability` interval of the average of n chi-square(dof) variables."""
    dof = as_int(dof, "dof", min=1, max=MAX_DOF)
    n = as_int(n, "n", min=1, max=MAX_DOF)
    probability = as_probability(probability, "probability")
    if dof * n > MAX_DOF:
        raise InvalidInputError(f"chi2_mean_interval: dof * n = {dof * n} is beyond {MAX_DOF}")
    a = 1.0 - probability
    lo, hi = chi2.ppf([a / 2.0, 1.0 - a / 2.0], dof * n) / n
    return float(lo), float(hi)


def consistency(values: ArrayLike, dof: int, probability: float = 0.95) -> ChiSquareCheck:
    """Check an array of NEES (or NIS) values of `dof` dimensions against chi-square."""
    v = to_float(values, "values")
    if v.ndim != 1 or v.size == 0 or not np.isfinite(v).all():
        raise InvalidInputError("consistency needs a non-empty 1-D array of finite values")
    lo, hi = chi2_mean_interval(dof, v.size, probability)
    return ChiSquareCheck(float(v.mean()), lo, hi, dof, int(v.size), probability)


def in_plane(plane: Plane, vectors_world: ArrayLike) -> FloatArray:
    """World vectors (N, 3) expressed in the plane's 2-D basis (N, 2) (`Plane.basis`)."""
    v = to_float(vectors_world, "vectors_world")
    if v.ndim not in (1, 2) or v.shape[-1] != 3:
        raise InvalidInputError(f"vectors_world must be (3,) or (N, 3), got shape {v.shape}")
    if np.isinf(v).any():
        raise InvalidInputError("vectors_world holds inf values")
    return v @ _plane(plane).basis()


def in_plane_covariance(plane: Plane, cov_world: ArrayLike) -> FloatArray:
    """Crossing covariances (N, 3, 3) in the plane's basis (N, 2, 2) (full rank there)."""
    B = _plane(plane).basis()
    C = to_float(cov_world, "cov_world")
    if C.shape[-2:] != (3, 3) or C.ndim not in (2, 3):
        raise InvalidInputError(f"cov_world must be (3, 3) or (N, 3, 3), got shape {C.shape}")
    if not np.isfinite(C).all():
        raise InvalidInputError("cov_world holds NaN or inf")
    out = np.einsum("ia,nij,jb->nab", B, C if C.ndim == 3 else C[None], B)
    return out if C.ndim == 3 else out[0]


def _plane(plane: object) -> Plane:
    if not isinstance(plane, Plane):
        raise InvalidInputError(f"plane must be an estim.Plane, got {type(plane).__name__}")
    return plane


def crossing_error_m(predicted: Crossing | None, truth: Crossing | None) -> float:
    """Distance [m] between a predicted crossing point and the true one (both `Crossing`, world frame).

    NaN when either is None: no estimate yet, a predicted path that misses the plane
    (`estim.evaluation.causal.predict` gives None then), or a true flight that never reaches it.
    """
    for name, c in (("predicted", predicted), ("truth", truth)):
        if c is not None and not hasattr(c, "p_world"):
            raise InvalidInputError(f"{name} must be an estim.Crossing or None, got {type(c).__name__}")
    if predicted is None or truth is None:
        return float("nan")
    return float(np.linalg.norm(np.asarray(predicted.p_world, float) - np.asarray(truth.p_world, float)))


def efficiency(rmse_value: float, bound_rms: float) -> float:
    """RMSE divided by the Cramér-Rao bound's RMS (1 = efficient; the targets allow 1.1-1.2)."""
    bound = as_float(bound_rms, "bound_rms")
    if not bound > 0:
        raise InvalidInputError(f"bound_rms must be finite and > 0, got {bound_rms!r}")
    return float(as_float(rmse_value, "rmse_value", min=0.0) / bound)
