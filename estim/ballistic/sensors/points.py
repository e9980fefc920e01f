"""`PointModel`: 3-D measurements of the ball centre (motion capture, a stereo front end, ...).

z = p_world + noise, noise ~ N(0, R) with R the frame's own covariance when the
`PointTrack` carries one, else sigma_m^2 I. h(x) = p, H = [I 0]. The model knows
nothing of any backend (GTSAM factors: `estim.ballistic.backends.gtsam_sensors`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from estim.ballistic.sensors.base import Frame, TriangulatedPoint
from estim.errors import InvalidInputError
from estim.tracks import PointTrack
from estim.typing import BoolArray, FloatArray
from estim.validation import as_float_array, as_positive

_I3 = np.eye(3)


class PointModel:
    """3-D point measurements with isotropic noise `sigma_m` [m] per axis (used when a
    `PointTrack` holds no covariances)."""

    dim = 3
    noise_unit = "m"
    groups = (np.array([0, 1, 2]),)

    def __init__(self, sigma_m: float = 0.003) -> None:
        self.sigma_m = as_positive(sigma_m, "sigma_m")
        if not 1e-12 <= self.sigma_m <= 1e3:
            raise InvalidInputError(f"sigma_m must be in [1e-12, 1e3] m, got {sigma_m!r}")
        self._R = self.sigma_m**2 * _I3

    def __repr__(self) -> str:
        return f"PointModel(sigma_m={self.sigma_m:g})"

    def noise_scale(self) -> float:
        return self.sigma_m

    def track_kind(self) -> str:
        return "estim.PointTrack"

    def frames(self, track: Any) -> list[Frame]:
        if not isinstance(track, PointTrack):
            raise InvalidInputError(f"track must be an estim.PointTrack for a PointModel, got {type(track).__name__}")
        covs = track.cov_world if track.cov_world is not None else [None] * len(track)
        return [Frame(float(t), p, c) for t, p, c in zip(track.t_s, track.p_world, covs)]

    def check_frame(self, z: Any, cov: Any = None) -> FloatArray:
        if type(z) is np.ndarray and z.dtype == np.float64 and z.shape == (3,) and math.isfinite(sum(z.tolist())):
            return z              # fast path: a finite float64 point, what the full check returns as it is
        p = as_float_array(z, "p_world", (3,), allow_nan=True)
        if np.isnan(p).any() and not np.isnan(p).all():
            raise InvalidInputError("p_world is partly NaN: a point is missing as a whole or not at all")
        return p

    def check_cov(self, cov: Any) -> FloatArray | None:
        if cov is None:
            return None
        if type(cov) is np.ndarray and cov.dtype == np.float64 and cov.shape == (3, 3) and _clearly_spd(cov):
            return cov            # fast path: what the full check below accepts and returns as it is
        c = as_float_array(cov, "cov_world", (3, 3))
        if not np.allclose(c, c.T, rtol=1e-9, atol=1e-15) or np.linalg.eigvalsh(c)[0] <= 0:
            raise InvalidInputError("cov_world must be symmetric positive definite")
        return c

    def rows(self, frame: Frame) -> BoolArray:
        return np.isfinite(frame.z)

    def flat(self, frame: Frame) -> FloatArray:
        return np.asarray(frame.z)

    def h(self, p_world: FloatArray) -> FloatArray:
        return np.array(p_world[:3], dtype=np.float64)

    def h_batch(self, p_world: FloatArray) -> FloatArray:
        return np.array(p_world[:, :3], dtype=np.float64)

    def jacobian(self, p_world: FloatArray) -> FloatArray:
        return _I3.copy()

    def h_and_jacobian(self, p_world: FloatArray) -> tuple[FloatArray, FloatArray]:
        return self.h(p_world), self.jacobian(p_world)

    def h_and_jacobian_batch(self, p_world: FloatArray) -> tuple[FloatArray, FloatArray]:
        return self.h_batch(p_world), np.broadcast_to(_I3, (len(p_world), 3, 3))

    def noise_cov(self, frame: Frame, rows: BoolArray) -> FloatArray:
        R = self._R if frame.cov is None else np.asarray(frame.cov)
        if R.shape == (3, 3) and type(rows) is np.ndarray and rows.dtype == np.bool_ and all(rows.tolist()):
            return R.copy()       # every row: the same values as the index copy, without np.ix_
        return R[np.ix_(rows, rows)]

    def residual_chi2(self, frames: list[Frame], p_world: FloatArray) -> FloatArray:
        """Per frame, (z - p)^T R^-1 (z - p) (n_frames, 1) (NaN where missed)."""
        y = np.stack([f.z for f in frames]) - np.asarray(p_world)
        R = np.stack([self._R if f.cov is None else np.asarray(f.cov) for f in frames])
        return np.einsum("ni,ni->n", y, np.linalg.solve(R, np.nan_to_num(y)[:, :, None])[:, :, 0])[:, None] \
            + np.where(np.isnan(y).any(axis=1), np.nan, 0.0)[:, None]

    def point(self, frame: Frame, rows: BoolArray | None = None) -> TriangulatedPoint | None:
        rows = self.rows(frame) if rows is None else rows
        if not all(rows.tolist()):
            return None
        return TriangulatedPoint(np.array(frame.z, dtype=np.float64), self.noise_cov(frame, rows), 0.0, 0)


# `_clearly_spd` accepts a symmetric matrix whose determinant exceeds this times N^3, N the sum
# of its entries' magnitudes (N >= its largest eigenvalue), and N within these bounds (no
# underflow nor overflow in N^3).
_SPD_MARGIN = 1e-12
_SPD_N_RANGE = (1e-60, 1e90)


def _clearly_spd(c: FloatArray) -> bool:
    """Whether the (3, 3) float64 `c` passes `PointModel.check_cov` for certain: finite, exactly
    symmetric and positive definite with a margin that no rounding of numpy's check can undo.

    With N the sum of the entries' magnitudes (>= every entry and the largest eigenvalue), the
    minors computed here are off by at most ~15 eps N^3 (det) and ~3 eps N^2 (a d - b^2), so
    computed minors a > 0, a d - b^2 > margin N^2 and det > margin N^3 make the matrix positive
    definite (Sylvester) with a smallest eigenvalue >= det / e2 >= det / (3 N^2) > margin N / 3
    (e2, the sum of the principal 2x2 minors, is >= the product of the two largest
    eigenvalues): ~100 times the ~3e-15 N error of numpy's `eigvalsh`. A matrix this does not
    vouch for (NaN, inf, asymmetric, indefinite, nearly singular, very elongated or of an
    extreme scale) goes through the full check, which decides and words the error.
    """
    (a, b, c0), (b1, d, e), (c1, e1, f) = c.tolist()
    if not (b == b1 and c0 == c1 and e == e1):
        return False
    n = abs(a) + abs(d) + abs(f) + 2.0 * (abs(b) + abs(c0) + abs(e))
    if not (_SPD_N_RANGE[0] < n < _SPD_N_RANGE[1] and a > 0.0):     # (False for NaN)
        return False
    n2 = n * n
    m2 = a * d - b * b
    det = a * (d * f - e * e) + b * (c0 * e - b * f) + c0 * (b * e - c0 * d)
    return m2 > _SPD_MARGIN * n2 and det > _SPD_MARGIN * n2 * n
