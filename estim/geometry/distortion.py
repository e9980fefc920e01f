"""Brown-Conrady lens distortion in OpenCV's convention, on normalised coordinates.

Coefficients are ``dist = (k1, k2, p1, p2, k3)``, the order of OpenCV's
``distCoeffs``. For a normalised image point (x, y) = (X/Z, Y/Z) and
r^2 = x^2 + y^2::

    x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)
    y_d = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y

Written by hand rather than calling OpenCV: it is a dozen lines, the analytic
Jacobian is needed by every estimator, and OpenCV would be a heavy dependency
for it. Every function works on separate coordinate arrays, element by element,
so that a batch of points costs a few dozen vector operations.

The model is a one-to-one map only near the optical axis: far off-axis it folds
back (its Jacobian determinant reaches zero), and points beyond the fold would
land inside the image again. `max_radius_sq` gives the radius of the disc on
which the whole model (radial and tangential terms) is unfolded; the camera
treats points outside it as not visible, and undistortion refuses pixels whose
preimage lies outside it.
"""

from __future__ import annotations

import functools

import numpy as np

from estim.errors import ConvergenceError
from estim.typing import BoolArray, FloatArray

# Newton steps below this [normalised units] end the undistortion: with quadratic
# convergence the error left is of the order of its square, below rounding.
_UNDISTORT_STEP_TOL = 1e-9
_UNDISTORT_MAX_ITER = 30


def distort(xy: FloatArray, dist: FloatArray) -> FloatArray:
    """Apply distortion to normalised points.

    Parameters
    ----------
    xy : array, shape (N, 2)
        Undistorted normalised coordinates [-].
    dist : array, shape (5,)
        (k1, k2, p1, p2, k3).

    Returns
    -------
    array, shape (N, 2)
        Distorted normalised coordinates [-].
    """
    xd, yd = distort_xy(xy[:, 0], xy[:, 1], dist)
    return np.stack([xd, yd], axis=-1)


def distort_xy(x: FloatArray, y: FloatArray, dist: FloatArray) -> tuple[FloatArray, FloatArray]:
    """`distort` on separate coordinate arrays x, y of any (equal) shape."""
    k1, k2, p1, p2, k3 = (float(c) for c in dist)
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xy2 = 2.0 * x * y
    xd = x * radial + p1 * xy2 + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + p2 * xy2
    return xd, yd


def distort_jacobian_xy(x: FloatArray, y: FloatArray, dist: FloatArray) -> tuple[FloatArray, ...]:
    """The distorted point and d(x_d, y_d)/d(x, y), analytic, element by element.

    Returns
    -------
    xd, yd, j00, j01, j10, j11 : arrays shaped like x
        j01 = d x_d / d y and j10 = d y_d / d x; they are equal for this model
        (2 x y d(radial)/d(r^2) + 2 p1 x + 2 p2 y).
    """
    k1, k2, p1, p2, k3 = (float(c) for c in dist)
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial_dr2 = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    xy2 = 2.0 * x * y
    xd = x * radial + p1 * xy2 + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + p2 * xy2
    two_d = 2.0 * dradial_dr2
    cross = xy2 * dradial_dr2 + 2.0 * (p1 * x + p2 * y)
    j00 = radial + two_d * x * x + 2.0 * p1 * y + 6.0 * p2 * x
    j11 = radial + two_d * y * y + 6.0 * p1 * y + 2.0 * p2 * x
    return xd, yd, j00, cross, cross, j11


def distort_jacobian(xy: FloatArray, dist: FloatArray) -> FloatArray:
    """d(x_d, y_d)/d(x, y), shape (N, 2, 2), analytic."""
    _, _, j00, j01, j10, j11 = distort_jacobian_xy(xy[:, 0], xy[:, 1], dist)
    return np.stack([np.stack([j00, j01], axis=-1), np.stack([j10, j11], axis=-1)], axis=-2)


def _jacobian_det(x: FloatArray, y: FloatArray, dist: FloatArray) -> FloatArray:
    _, _, j00, j01, j10, j11 = distort_jacobian_xy(x, y, dist)
    return j00 * j11 - j01 * j10


def max_radius_sq(dist: FloatArray) -> float:
    """The largest r^2 of the disc around the optical axis on which the lens model is unfolded.

    Radial terms only: the first root of d(r_d)/dr = 1 + 3 k1 r^2 + 5 k2 r^4 + 7 k3 r^6
    (inf when it never folds). With tangential terms (p1, p2) the map is not
    rotationally symmetric and can fold much closer to the axis on one side (a
    strong p1 folds it at y ~ -1 / (6 p1)): the radius is then the smallest, over
    360 directions, of the first radius where the Jacobian determinant of the whole
    model reaches zero, found on a geometric grid of radii and refined by
    bisection, less 0.3 % for the directions between grid lines. Radii beyond
    1e4 (89.994 deg off-axis) count as folded.
    """
    return _max_radius_sq(tuple(float(c) for c in dist))


@functools.lru_cache(maxsize=256)
def _max_radius_sq(dist: tuple[float, ...]) -> float:
    k1, k2, p1, p2, k3 = dist
    roots = np.roots([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0]) if (k1 or k2 or k3) else np.array([])
    real = roots[np.isclose(roots.imag, 0.0)].real if roots.size else roots
    positive = real[real > 0.0]
    r2_radial = float(positive.min()) if positive.size else float("inf")
    if p1 == 0.0 and p2 == 0.0:
        return r2_radial
    d = np.array(dist)
    theta = np.linspace(0.0, 2.0 * np.pi, 360, endpoint=False)
    r_grid = np.concatenate([[0.0], np.geomspace(1e-3, 1e4, 240)])
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    det = _jacobian_det(c * r_grid, s * r_grid, d)            # (360, 241); det = 1 at r = 0
    folded = det <= 0.0
    has_fold = folded.any(axis=1)
    if not has_fold.any():
        return 1e8
    first = np.argmax(folded[has_fold], axis=1)               # first grid radius at or past the fold
    lo, hi = r_grid[first - 1], r_grid[first]
    cs, ss = c[has_fold, 0], s[has_fold, 0]
    for _ in range(40):                                        # bisection on the bracket
        mid = 0.5 * (lo + hi)
        bad = _jacobian_det(cs * mid, ss * mid, d) <= 0.0
        hi = np.where(bad, mid, hi)
        lo = np.where(bad, lo, mid)
    r = 0.997 * float(lo.min())
    return min(r * r, 1e8)


def undistort_xy(
    xd: FloatArray, yd: FloatArray, dist: FloatArray, r2_max: float | None = None
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Invert the distortion by Newton's method with the analytic Jacobian, element by element.

    Parameters
    ----------
    xd, yd : arrays, shape (N,)
        Distorted normalised coordinates [-]; NaN = missing.
    dist : array, shape (5,)
    r2_max : float, optional
        The unfolded disc (`max_radius_sq`), computed when not given.

    Returns
    -------
    x, y : arrays, shape (N,)
        Undistorted normalised coordinates; NaN where missing or failed.
    failed : bool array, shape (N,)
        True for finite inputs without a preimage inside the unfolded disc (the
        pixel lies outside the region where the lens model is invertible, or
        Newton's method did not converge there).

    Notes
    -----
    Starts from the first-order inverse x = x_d / radial(x_d) and iterates
    x <- x - J^-1 (distort(x) - x_d). Newton converges quadratically: once every
    step is below 1e-9 the remaining error is of the order of the step squared
    (1e-18, below rounding), so that is where it stops; 3-4 steps for usual
    lenses. The points are taken in blocks of 16384, which stay in the CPU's
    cache between the vector operations (twice as fast as one pass over 1e5).
    """
    if r2_max is None:
        r2_max = max_radius_sq(dist)
    xd = np.ascontiguousarray(xd, dtype=np.float64)
    yd = np.ascontiguousarray(yd, dtype=np.float64)
    x = np.empty_like(xd)
    y = np.empty_like(yd)
    failed = np.zeros(xd.shape, dtype=bool)
    coeffs = tuple(float(c) for c in dist)
    for start in range(0, xd.size, _BLOCK):
        block = slice(start, start + _BLOCK)
        x[block], y[block], failed[block] = _undistort_block(xd[block], yd[block], coeffs, r2_max)
    return x, y, failed


_BLOCK = 16384


def _undistort_block(
    ud: FloatArray, vd: FloatArray, dist: tuple[float, ...], r2_max: float
) -> tuple[FloatArray, FloatArray, BoolArray]:
    k1, k2, p1, p2, k3 = dist
    p1_2, p2_2, p1_6, p2_6 = 2.0 * p1, 2.0 * p2, 6.0 * p1, 6.0 * p2
    k2_2, k3_3 = 2.0 * k2, 3.0 * k3
    finite = np.isfinite(ud) & np.isfinite(vd)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        r2 = ud * ud + vd * vd
        inv_radial = 1.0 / (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3)))
        x, y = ud * inv_radial, vd * inv_radial
        x[~finite] = 0.0                      # missing: iterate harmlessly, NaN again at the end
        y[~finite] = 0.0
        guess_bad = ~np.isfinite(x) | ~np.isfinite(y)
        if guess_bad.any():
            x[guess_bad], y[guess_bad] = ud[guess_bad], vd[guess_bad]
        u0 = np.where(finite, ud, 0.0)
        v0 = np.where(finite, vd, 0.0)
        for _ in range(_UNDISTORT_MAX_ITER):
            xx, yy, xy = x * x, y * y, x * y
            r2 = xx + yy
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dr = 2.0 * (k1 + r2 * (k2_2 + k3_3 * r2))          # 2 d(radial)/d(r^2)
            fx = x * radial + p1_2 * xy + p2 * (r2 + 2.0 * xx) - u0
            fy = y * radial + p1 * (r2 + 2.0 * yy) + p2_2 * xy - v0
            j00 = radial + dr * xx + p1_2 * y + p2_6 * x
            j11 = radial + dr * yy + p1_6 * y + p2_2 * x
            j01 = dr * xy + p1_2 * x + p2_2 * y
            inv_det = 1.0 / (j00 * j11 - j01 * j01)
            sx = (j11 * fx - j01 * fy) * inv_det
            sy = (j00 * fy - j01 * fx) * inv_det
            x -= sx
            y -= sy
            done = np.maximum(np.abs(sx), np.abs(sy)) <= _UNDISTORT_STEP_TOL   # False for NaN steps
            if done.all():
                break
        failed = finite & ~(done & (x * x + y * y < r2_max))
    bad = failed | ~finite
    if bad.any():
        x[bad] = np.nan
        y[bad] = np.nan
    return x, y, failed


def undistort(xy_d: FloatArray, dist: FloatArray, *, r2_max: float | None = None) -> FloatArray:
    """Invert `distort` (see `undistort_xy`), shape (N, 2) -> (N, 2).

    NaN rows stay NaN. Raises `ConvergenceError` naming the first point that has
    no preimage inside the unfolded disc (it lies outside the region where the
    lens model is invertible).
    """
    x, y, failed = undistort_xy(xy_d[:, 0], xy_d[:, 1], dist, r2_max)
    if failed.any():
        bad = int(np.flatnonzero(failed)[0])
        raise ConvergenceError(
            f"undistortion did not converge for point {bad} (normalised {xy_d[bad].tolist()}): "
            "it lies outside the region where the distortion model is invertible"
        )
    return np.stack([x, y], axis=-1)
