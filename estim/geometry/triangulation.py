"""Triangulation for a rig of any number of cameras.

Three methods, all taking what the cameras measure (distorted pixels when a
camera has `dist`; the distortion is accounted for):

- ``"linear"``: the homogeneous linear DLT (Hartley & Zisserman 2003, sec. 12.2),
  any n >= 2 cameras, the method of ``cv2.triangulatePoints``;
- ``"optimal"``: the point minimising the squared reprojection error in every
  camera that saw it (Gauss-Newton from the linear point), any n >= 2;
- ``"dlt"``: the thesis's linear solve (eq. 7.3-7.4, Lund 2002), with the two
  projective depths as unknowns; two cameras only.

Pixel arrays have shape (N, n, 2): point, camera (the rig's order), (u, v). A
camera that did not see a point holds NaN there and is left out of that point's
solution; a point seen by fewer than two cameras cannot be triangulated.

Everything is computed element by element over the points (a few dozen vector
operations per camera and iteration, no per-point Python and no batched LAPACK
call), which is what makes the batch cheap.

One idea, so one module despite its length: batch triangulation (three methods, their degeneracies and their covariance).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from estim.errors import GeometryError, InvalidInputError
from estim.geometry import distortion
from estim.geometry.camera import Rig
from estim.linalg import apply3_sym_arrays, inv3_sym_arrays
from estim.typing import ArrayLike, BoolArray, FloatArray
from estim.validation import as_choice, as_float, as_float_array, to_float

Method = Literal["linear", "optimal", "dlt"]
METHODS = ("linear", "optimal", "dlt")
_OPTIMAL_MAX_ITER = 10
_OPTIMAL_STEP_TOL_M = 1e-9           # [m] Gauss-Newton stops when every step is below this
_LINEAR_REFINEMENTS = 2              # inverse-iteration steps from the inhomogeneous start
_BLOCK = 8192                        # points per block (see `triangulate`)
_SIGMA_MIN_PX, _SIGMA_MAX_PX = 1e-100, 1e100   # sigma^2 and the covariance stay representable


# ---------------------------------------------------------------------- input
def _check_rig(rig: object) -> Rig:
    if not isinstance(rig, Rig):
        raise InvalidInputError(f"rig must be an estim.Rig (or StereoRig), got {type(rig).__name__}")
    return rig


def _as_pixels(rig: Rig, uv_px: ArrayLike, name: str = "uv_px") -> tuple[FloatArray, bool]:
    """(N, n, 2) pixels of the rig's n cameras (or one point (n, 2)); the batch and whether it was single."""
    arr = to_float(uv_px, name)
    n = rig.n_cameras
    single = arr.ndim == 2
    arr = as_float_array(arr[None] if single else arr, name, (None, n, 2), allow_nan=True)
    half_nan = np.isnan(arr[..., 0]) != np.isnan(arr[..., 1])
    if half_nan.any():
        row, cam = np.argwhere(half_nan)[0]
        raise InvalidInputError(f"{name}[{row}, {cam}] has one NaN coordinate: a detection is missing "
                                "as a whole or not at all")
    return arr, single


class _Views:
    """The undistorted normalised coordinates (x, y) = (X/Z, Y/Z) of every detection,
    shape (n, N) each (camera-major: one contiguous row per camera); NaN where a
    camera did not see the point or its pixel has no preimage in the unfolded lens
    region (`failed`)."""

    def __init__(self, rig: Rig, uv: FloatArray) -> None:
        n_pts, n_cams = uv.shape[:2]
        self.x = np.empty((n_cams, n_pts))
        self.y = np.empty((n_cams, n_pts))
        self.failed = np.zeros((n_cams, n_pts), dtype=bool)
        for i, cam in enumerate(rig.cameras):
            self.x[i], self.y[i], self.failed[i] = cam.normalised_undistorted(uv[:, i])
        self.seen = np.isfinite(self.x)                          # (n, N)
        self.count = self.seen.sum(axis=0)


# ---------------------------------------------------------------------- linear
def _world_normalisation(rig: Rig) -> tuple[FloatArray, float]:
    """Centre and scale of the camera centres: the solve runs in coordinates
    p' = (p - centre) / scale, where the homogeneous system is well conditioned
    however far the world origin is (the data normalisation of H&Z sec. 4.4.4)."""
    centres = np.array([cam.c_world for cam in rig.cameras])
    centre = centres.mean(axis=0)
    spread = float(np.linalg.norm(centres - centre, axis=1).mean())
    return centre, spread if spread > 0 else 1.0


# entries (r, c) of the symmetric 4x4 M kept, in row-major order of the 4x4
_SYM4 = (0, 1, 2, 3, 5, 6, 7, 10, 11, 15)


def triangulate_linear(rig: Rig, views: _Views) -> FloatArray:
    """Homogeneous linear triangulation (Hartley & Zisserman 2003, sec. 12.2).

    Each camera i that saw the point gives two rows of A X = 0 for the homogeneous
    point X (H&Z eq. 12.1, in pixels as cv2.triangulatePoints writes them)::

        u p3^T - p1^T,   v p3^T - p2^T           (p_k^T the rows of P_i = K_i [R_i | t_i])

    with (u, v) the undistorted pixel; X is the unit vector minimising |A X|, the
    smallest eigenvector of M = A^T A (4x4). M is accumulated for all points at
    once as sum_i [(u^2 + v^2) C_i - u D_i - v E_i + F_i] with C = p3 p3^T,
    D = p3 p1^T + p1 p3^T, E = p3 p2^T + p2 p3^T, F = p1 p1^T + p2 p2^T (one
    matrix product). Its smallest eigenvector is found by inverse iteration from
    the inhomogeneous solution (X_4 = 1), by block elimination on the 3x3 block:
    M is nearly singular (its smallest eigenvalue is the squared algebraic
    residual), so each step gains the ratio of its two smallest eigenvalues and
    two steps reach rounding. World coordinates are centred on and scaled by the
    camera centres first (`_world_normalisation`), and all P_i share one scale,
    which leaves the pixel weighting of cv2's equations unchanged.

    Returns
    -------
    array, shape (N, 3)
        Points in world [m]; NaN where fewer than two cameras saw the point.
    """
    centre, scale = _world_normalisation(rig)
    T = np.eye(4)
    T[:3, :3] *= scale
    T[:3, 3] = centre
    n_pts = views.x.shape[1]
    f_ref = float(np.mean([cam.K[0, 0] for cam in rig.cameras]))
    M = [0.0] * 10                                                 # the entries _SYM4 of M, arrays (N,)
    for i, cam in enumerate(rig.cameras):
        K = cam.K
        P = K @ cam.T_cam_world[:3, :] @ T / f_ref            # P_i in normalised world, rows ~1
        p1, p2, p3 = P
        C, D, E, F = (m.reshape(16)[list(_SYM4)].tolist() for m in (
            np.outer(p3, p3), np.outer(p3, p1) + np.outer(p1, p3),
            np.outer(p3, p2) + np.outer(p2, p3), np.outer(p1, p1) + np.outer(p2, p2)))
        seen = views.seen[i]
        all_seen = bool(seen.all())
        x = views.x[i] if all_seen else np.where(seen, views.x[i], 0.0)
        y = views.y[i] if all_seen else np.where(seen, views.y[i], 0.0)
        w = 1.0 if all_seen else seen.astype(np.float64)
        u = (K[0, 0] * x + K[0, 1] * y + K[0, 2]) * w            # undistorted pixels, 0 where unseen
        v = (K[1, 1] * y + K[1, 2]) * w
        q = u * u + v * v
        for e in range(10):
            # element by element rather than one matrix product: BLAS on (10, 4n) x (4n, N)
            # is slower than this under load (thread contention) and no faster when idle
            M[e] = M[e] + (q * C[e] - u * D[e] - v * E[e] + w * F[e])
    a00, a01, a02, b0, a11, a12, b1, a22, b2, c = M
    inv = inv3_sym_arrays(a00, a01, a02, a11, a12, a22)
    # inhomogeneous start X = [x; 1]: x = -A^-1 b
    l0, l1, l2 = apply3_sym_arrays(inv, -b0, -b1, -b2)
    with np.errstate(divide="ignore", invalid="ignore"):
        schur = c + b0 * l0 + b1 * l1 + b2 * l2                  # c - b^T A^-1 b >= 0
        x0, x1, x2 = l0, l1, l2
        for _ in range(_LINEAR_REFINEMENTS):
            # one inverse-iteration step M [y; eta] = [x; 1], by block elimination:
            # z = A^-1 x, eta = (1 - b^T z) / schur, y = z + x_ls eta; the new point is y / eta
            z0, z1, z2 = apply3_sym_arrays(inv, x0, x1, x2)
            inv_eta = schur / (1.0 - (b0 * z0 + b1 * z1 + b2 * z2))
            x0, x1, x2 = l0 + z0 * inv_eta, l1 + z1 * inv_eta, l2 + z2 * inv_eta
    p = np.empty((n_pts, 3))
    p[:, 0] = x0 * scale + centre[0]
    p[:, 1] = x1 * scale + centre[1]
    p[:, 2] = x2 * scale + centre[2]
    p[views.count < 2] = np.nan
    return p


# ---------------------------------------------------------------------- optimal
class _CameraConstants:
    """A camera's numbers as Python floats, for the element-by-element kernels."""

    def __init__(self, cam) -> None:
        self.R = [[float(v) for v in row] for row in cam.R_cam_world]
        self.c = [float(v) for v in cam.c_world]
        K = cam.K
        self.fx, self.s, self.cx, self.fy, self.cy = (float(K[0, 0]), float(K[0, 1]), float(K[0, 2]),
                                                      float(K[1, 1]), float(K[1, 2]))
        self.dist = None if cam.dist is None else tuple(float(v) for v in cam.dist)


def _gn_terms(k: _CameraConstants, X0, X1, X2, mu, mv, w):
    """One camera's contribution to J^T J (6 entries) and J^T r (3) at world points
    (X0, X1, X2); residuals r = project(X) - (mu, mv), weighted by w (0 = unseen)."""
    R = k.R
    d0, d1, d2 = X0 - k.c[0], X1 - k.c[1], X2 - k.c[2]
    pz = R[2][0] * d0 + R[2][1] * d1 + R[2][2] * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        iz = w / pz                                  # weight folded into 1/Z: unseen rows vanish
    x = (R[0][0] * d0 + R[0][1] * d1 + R[0][2] * d2) / pz
    y = (R[1][0] * d0 + R[1][1] * d1 + R[1][2] * d2) / pz
    if k.dist is None:
        xd, yd = x, y
        a00, a01, a10, a11 = k.fx * iz, k.s * iz, None, k.fy * iz
    else:
        xd, yd, g00, g01, g10, g11 = distortion.distort_jacobian_xy(x, y, k.dist)
        a00 = (k.fx * g00 + k.s * g10) * iz           # d(u, v)/d(x, y) = K22 J_dist, times 1/Z
        a01 = (k.fx * g01 + k.s * g11) * iz
        a10 = k.fy * g10 * iz
        a11 = k.fy * g11 * iz
    ru = w * (k.fx * xd + k.s * yd + k.cx - mu)
    rv = w * (k.fy * yd + k.cy - mv)
    # d(x, y)/d(p_cam) = [[1, 0, -x], [0, 1, -y]] / Z, then d(p_cam)/d(X) = R
    bu = -(a00 * x + a01 * y)
    ju0 = a00 * R[0][0] + a01 * R[1][0] + bu * R[2][0]
    ju1 = a00 * R[0][1] + a01 * R[1][1] + bu * R[2][1]
    ju2 = a00 * R[0][2] + a01 * R[1][2] + bu * R[2][2]
    if a10 is None:
        bv = -a11 * y
        jv0 = a11 * R[1][0] + bv * R[2][0]
        jv1 = a11 * R[1][1] + bv * R[2][1]
        jv2 = a11 * R[1][2] + bv * R[2][2]
    else:
        bv = -(a10 * x + a11 * y)
        jv0 = a10 * R[0][0] + a11 * R[1][0] + bv * R[2][0]
        jv1 = a10 * R[0][1] + a11 * R[1][1] + bv * R[2][1]
        jv2 = a10 * R[0][2] + a11 * R[1][2] + bv * R[2][2]
    return (ju0 * ju0 + jv0 * jv0, ju0 * ju1 + jv0 * jv1, ju0 * ju2 + jv0 * jv2,
            ju1 * ju1 + jv1 * jv1, ju1 * ju2 + jv1 * jv2, ju2 * ju2 + jv2 * jv2,
            ju0 * ru + jv0 * rv, ju1 * ru + jv1 * rv, ju2 * ru + jv2 * rv)


def triangulate_optimal(rig: Rig, uv: FloatArray, views: _Views, start: FloatArray) -> FloatArray:
    """The point minimising sum_i |project_i(X) - uv_i|^2 over the cameras that saw it.

    Gauss-Newton from the linear point: each step solves the 3x3 normal equations
    (J^T J) dX = -J^T r with the analytic projection Jacobian (through the
    distortion), for all points at once, element by element. The linear start
    is within a fraction of the noise of the optimum and the cost is nearly
    quadratic there: each step shrinks the error by ~1e-3 with noise (exactly
    quadratically without), so it stops when every step is below 1e-9 m (the
    error left is ~1e-12 m), after 3 steps for sigma = 0.5 px; at most 10.
    """
    p = start.copy()
    ok = np.isfinite(p).all(axis=1)
    if not ok.any():
        return p
    X0, X1, X2 = p[ok, 0].copy(), p[ok, 1].copy(), p[ok, 2].copy()
    consts = [_CameraConstants(cam) for cam in rig.cameras]
    meas = []
    for i in range(rig.n_cameras):
        seen = views.seen[i, ok]
        meas.append((np.where(seen, uv[ok, i, 0], 0.0), np.where(seen, uv[ok, i, 1], 0.0), seen.astype(np.float64)))
    with np.errstate(invalid="ignore", divide="ignore"):
        for _ in range(_OPTIMAL_MAX_ITER):
            acc = None
            for k, (mu, mv, w) in zip(consts, meas):
                terms = _gn_terms(k, X0, X1, X2, mu, mv, w)
                acc = terms if acc is None else tuple(a + t for a, t in zip(acc, terms))
            h00, h01, h02, h11, h12, h22, g0, g1, g2 = acc
            s0, s1, s2 = apply3_sym_arrays(inv3_sym_arrays(h00, h01, h02, h11, h12, h22), g0, g1, g2)
            X0 -= s0
            X1 -= s1
            X2 -= s2
            done = (np.abs(s0) <= _OPTIMAL_STEP_TOL_M) & (np.abs(s1) <= _OPTIMAL_STEP_TOL_M) \
                & (np.abs(s2) <= _OPTIMAL_STEP_TOL_M)
            if done.all():
                break
    p[ok, 0], p[ok, 1], p[ok, 2] = X0, X1, X2
    return p


# ---------------------------------------------------------------------- dlt
def triangulate_dlt(rig: Rig, views: _Views) -> FloatArray:
    """The thesis's linear triangulation (eq. 7.3-7.4, Lund 2002); two cameras.

    With H = P the 3x4 projection matrix of a camera, each view gives
    lambda [u, v, 1]^T = H [X, Y, Z, 1]^T: three equations linear in the five
    unknowns (X, Y, Z, lambda_A, lambda_B). The six equations of both views are
    solved in the least-squares sense with the pseudoinverse (eq. 7.4).
    Pixels are undistorted first, as H describes the ideal pinhole.
    """
    n = views.x.shape[1]
    valid = views.count == 2
    out = np.full((n, 3), np.nan)
    if not valid.any():
        return out
    m = int(valid.sum())
    A = np.zeros((m, 6, 5))
    b = np.zeros((m, 6))
    for view, cam in enumerate(rig.cameras):
        H = cam.P
        K = cam.K
        x, y = views.x[view, valid], views.y[view, valid]
        uv_ideal = np.column_stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]])
        rows = slice(3 * view, 3 * view + 3)
        # eq. 7.3: H[:, :3] X - lambda [u, v, 1] = -H[:, 3]
        A[:, rows, :3] = H[:, :3]
        A[:, rows, 3 + view] = -np.column_stack([uv_ideal, np.ones(m)])
        b[:, rows] = -H[:, 3]
    # eq. 7.4: [X, Y, Z, lambda_A, lambda_B]^T = A^+ b. For a full-rank A the
    # pseudoinverse solution is the least-squares one, computed here by batched
    # QR (2x faster than a batched SVD, same digits); rank-deficient rows
    # (degenerate rays) fall back to the SVD pseudoinverse itself.
    Q, R = np.linalg.qr(A)
    diag = np.abs(np.diagonal(R, axis1=1, axis2=2))
    full_rank = diag.min(axis=1) > 1e-12 * diag.max(axis=1)
    solution = np.empty((m, 5))
    if full_rank.any():
        Qtb = np.einsum("nki,nk->ni", Q[full_rank], b[full_rank])
        solution[full_rank] = np.linalg.solve(R[full_rank], Qtb[..., None])[..., 0]
    if not full_rank.all():
        solution[~full_rank] = (np.linalg.pinv(A[~full_rank]) @ b[~full_rank][..., None])[..., 0]
    out[valid] = solution[:, :3]
    return out


# ---------------------------------------------------------------------- checks
def _degenerate_rows(rig: Rig, views: _Views, X: FloatArray, min_angle_rad: float) -> dict[int, str]:
    """Rows that cannot be triangulated, with the reason: fewer than two cameras,
    a pixel outside the invertible lens region, rays all (near) parallel, or a
    point behind a camera that saw it."""
    reason: dict[int, str] = {}
    if views.failed.any():
        for j, i in np.argwhere(views.failed):
            reason.setdefault(int(i), f"the pixel of camera {j} ({rig.cameras[j].name}) lies outside the region "
                                      "where its lens model is invertible")
    enough = views.count >= 2
    if not enough.all():
        for i in np.flatnonzero(~enough):
            reason.setdefault(int(i), f"it was seen by {int(views.count[i])} camera(s); at least two are needed")
    if not enough.any():
        return reason
    # the widest angle between any two of the rays that saw the point: parallel
    # when even that one has sin^2 < sin^2(min_angle_rad)
    rays = []
    for i, cam in enumerate(rig.cameras):
        Rt = cam.R_cam_world                     # d_world = R^T [x, y, 1]
        x, y = views.x[i], views.y[i]
        rays.append(tuple(Rt[0, c] * x + Rt[1, c] * y + Rt[2, c] for c in range(3)))
    sin2_max = np.zeros(views.x.shape[1])
    with np.errstate(invalid="ignore"):
        for a in range(rig.n_cameras):
            for b in range(a + 1, rig.n_cameras):
                (a0, a1, a2), (b0, b1, b2) = rays[a], rays[b]
                c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
                sin2 = (c0 * c0 + c1 * c1 + c2 * c2) / ((a0 * a0 + a1 * a1 + a2 * a2) * (b0 * b0 + b1 * b1 + b2 * b2))
                sin2_max = np.fmax(sin2_max, np.where(views.seen[a] & views.seen[b], sin2, 0.0))
        parallel = enough & (sin2_max < np.sin(min_angle_rad) ** 2)
        behind = enough & ~np.isfinite(X).all(axis=1)
        for k, cam in enumerate(rig.cameras):
            r, c = cam.R_cam_world[2], cam.c_world
            depth = r[0] * (X[:, 0] - c[0]) + r[1] * (X[:, 1] - c[1]) + r[2] * (X[:, 2] - c[2])
            behind |= views.seen[k] & ~(depth > 0)
    for i in np.flatnonzero(parallel):
        reason.setdefault(int(i), "the viewing rays are parallel (angle below "
                                  f"{min_angle_rad:g} rad): the depth is unobservable")
    for i in np.flatnonzero(behind & enough):
        reason.setdefault(int(i), "the triangulated point lies behind a camera (the rays diverge)")
    return reason


# ---------------------------------------------------------------------- public
def triangulate(
    rig: Rig,
    uv_px: ArrayLike,
    method: Method = "dlt",
    *,
    min_angle_rad: float = 1e-6,
    on_degenerate: Literal["raise", "nan"] = "raise",
) -> FloatArray:
    """Triangulate the detections of a rig.

    Parameters
    ----------
    rig : Rig
        n >= 2 cameras (a `StereoRig` for "dlt").
    uv_px : array, shape (N, n, 2) or (n, 2)
        Measured pixels [px]: point, camera, (u, v). NaN = the camera did not
        see the point; it is left out of that point's solution.
    method : {"dlt", "linear", "optimal"}
        "linear": homogeneous linear DLT (Hartley & Zisserman sec. 12.2), any n;
        "optimal": minimum reprojection error (Gauss-Newton from "linear"), any n;
        "dlt": the thesis's pseudoinverse solve (eq. 7.4), two cameras only.
    min_angle_rad : float
        Rays closer to parallel than this, in [0, pi/2], are degenerate.
    on_degenerate : {"raise", "nan"}
        What to do with rows that cannot be triangulated (seen by fewer than two
        cameras, rays parallel or meeting behind a camera, a pixel outside the
        invertible lens region): raise `GeometryError` naming the first such row,
        or return NaN there.

    Returns
    -------
    array, shape (N, 3) or (3,)
        Points in world [m].
    """
    rig = _check_rig(rig)
    if rig.n_cameras < 2:
        raise InvalidInputError(f"triangulation needs a rig of at least two cameras, got {rig.n_cameras}")
    method = as_choice(method, "method", METHODS)
    on_degenerate = as_choice(on_degenerate, "on_degenerate", ("raise", "nan"))
    min_angle_rad = as_float(min_angle_rad, "min_angle_rad", min=0.0, max=np.pi / 2)
    if method == "dlt" and rig.n_cameras != 2:
        raise InvalidInputError(f"method='dlt' (the thesis's eq. 7.4) is for two cameras; this rig has "
                                f"{rig.n_cameras}: use 'linear' or 'optimal'")
    uv, single = _as_pixels(rig, uv_px)
    X = np.empty((uv.shape[0], 3))
    bad: dict[int, str] = {}
    for start in range(0, uv.shape[0], _BLOCK):
        # blocks of points stay in the CPU's cache between the vector operations
        block = uv[start:start + _BLOCK]
        views = _Views(rig, block)
        X[start:start + _BLOCK] = Xb = _solve(rig, block, views, method)
        for row, text in _degenerate_rows(rig, views, Xb, min_angle_rad).items():
            bad[start + row] = text
    if bad:
        if on_degenerate == "raise":
            row = min(bad)
            raise GeometryError(f"cannot triangulate row {row} of uv_px: {bad[row]} ({len(bad)} such row(s) in all)")
        X[list(bad)] = np.nan
    return X[0] if single else X


def _solve(rig: Rig, uv: FloatArray, views: _Views, method: str) -> FloatArray:
    if method == "dlt":
        return triangulate_dlt(rig, views)
    X = triangulate_linear(rig, views)
    if method == "optimal":
        X = triangulate_optimal(rig, uv, views, X)
    return X


def _visible_mask(rig: Rig, visible: ArrayLike | None, uv: FloatArray) -> BoolArray:
    if visible is None:
        return np.isfinite(uv).all(axis=2)
    raw = np.asarray(visible)
    if raw.dtype != np.bool_:
        raise InvalidInputError(f"visible must be a boolean array, got dtype {raw.dtype}")
    if raw.ndim == 1 and uv.shape[0] == 1:
        raw = raw[None]
    if raw.shape != uv.shape[:2]:
        raise InvalidInputError(f"visible must have shape (N, n) = {uv.shape[:2]}, got {raw.shape}")
    return raw & np.isfinite(uv).all(axis=2)


def triangulation_covariance(
    rig: Rig, p_world: ArrayLike, sigma_px: float, *, method: Method = "optimal",
    uv_px: ArrayLike | None = None, visible: ArrayLike | None = None,
) -> FloatArray:
    """First-order covariance of triangulated points for isotropic pixel noise.

    "optimal": with J the (2k, 3) Jacobian of the k projections that saw the
    point and independent pixel noise of standard deviation `sigma_px`, the
    reprojection-optimal estimate has cov = sigma^2 (J^T J)^-1 (Gauss-Markov).

    "linear" and "dlt": the linear solves are not the optimal estimator and
    their error is larger (their equations weight the pixels by the unknown
    depths); their covariance is sigma^2 G G^T with G = dX/d(uv) (3, 2k) of the
    solution, taken by central differences at the measured pixels `uv_px` (or at
    the projections of `p_world` when not given).

    Parameters
    ----------
    rig : Rig
    p_world : array, shape (N, 3) or (3,)
        The points [m]; NaN rows give NaN.
    sigma_px : float
        Pixel noise standard deviation [px], > 0.
    method : {"optimal", "linear", "dlt"}
    uv_px : array, shape (N, n, 2) or (n, 2), optional
        The measured pixels ("linear", "dlt"); NaN for cameras that did not see a point.
    visible : bool array, shape (N, n) or (n,), optional
        Which cameras saw each point; default: those where the point projects to
        a finite pixel (in front of the camera and inside its lens region) and,
        with `uv_px`, whose pixel is not NaN.

    Returns
    -------
    array, shape (N, 3, 3) or (3, 3)
        [m^2]; NaN for NaN points (missing).

    Raises
    ------
    GeometryError
        Naming the first (finite) point seen by fewer than two cameras: its
        depth is unobservable.
    InvalidInputError
        For bad arguments; `sigma_px` must lie in [1e-100, 1e100] px, where its
        square (and the covariance) neither underflows to 0 nor overflows.
    """
    rig = _check_rig(rig)
    sigma = as_float(sigma_px, "sigma_px", min=_SIGMA_MIN_PX, max=_SIGMA_MAX_PX)
    method = as_choice(method, "method", METHODS)
    if method == "dlt" and rig.n_cameras != 2:
        raise InvalidInputError(f"method='dlt' is for two cameras; this rig has {rig.n_cameras}")
    pts = to_float(p_world, "p_world")
    single = pts.ndim == 1
    pts = as_float_array(pts[None] if single else pts, "p_world", (None, 3), allow_nan=True)
    n_pts, n_cams = pts.shape[0], rig.n_cameras
    if uv_px is None:
        uv = rig.project(pts).reshape(n_pts, n_cams, 2)
    else:
        uv, _ = _as_pixels(rig, uv_px)
        if uv.shape[0] != n_pts:
            raise InvalidInputError(f"uv_px has {uv.shape[0]} rows but p_world has {n_pts}")
    seen = _visible_mask(rig, visible, uv)
    cov = np.full((n_pts, 3, 3), np.nan)
    finite = np.isfinite(pts).all(axis=1)
    few = finite & (seen.sum(axis=1) < 2)
    if few.any():
        row = int(np.flatnonzero(few)[0])
        raise GeometryError(f"p_world[{row}] is seen by {int(seen[row].sum())} camera(s) (in front of the camera "
                            "and, with `visible` or `uv_px`, detected); at least two are needed for a covariance")
    ok = finite
    if not ok.any():
        return cov[0] if single else cov
    if method == "optimal":
        J = rig.project_jacobian(pts[ok]).reshape(-1, n_cams, 2, 3)
        J = np.where(seen[ok][:, :, None, None], J, 0.0).reshape(-1, 2 * n_cams, 3)
        JtJ = np.einsum("nki,nkj->nij", J, J)
        cov[ok] = sigma**2 * np.linalg.inv(JtJ)
    else:
        base = np.where(seen[ok][..., None], uv[ok], np.nan)
        h = 1e-4  # [px]; the linear solutions are smooth in the pixels
        G = np.zeros((base.shape[0], 3, n_cams, 2))
        for cam in range(n_cams):
            for coord in range(2):
                d = np.zeros((n_cams, 2))
                d[cam, coord] = h
                plus, minus = base + d, base - d
                Xp = _solve(rig, plus, _Views(rig, plus), method)
                Xm = _solve(rig, minus, _Views(rig, minus), method)
                G[:, :, cam, coord] = np.where(seen[ok][:, cam, None], (Xp - Xm) / (2 * h), 0.0)
        G = G.reshape(-1, 3, 2 * n_cams)
        cov[ok] = sigma**2 * np.einsum("nij,nkj->nik", G, G)
    return cov[0] if single else cov
