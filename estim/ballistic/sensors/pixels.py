"""`PixelModel`: the ball centre's pixels in the n cameras of a calibrated `estim.Rig`.

A frame's measurement is z = (u_0, v_0, ..., u_{n-1}, v_{n-1}) [px] with i.i.d.
N(0, sigma_px^2) noise per coordinate, R = sigma_px^2 I. A camera that missed the
ball leaves its two rows out (`rows`). h(x) = `Rig.project` of the position and
H = `Rig.project_jacobian` (distortion included); for a rig without lens
distortion both are computed straight from the 3x4 matrices P (the same values,
without the per-call argument checks: this is the filters' hot path).

One frame seen by two or more cameras is a 3-D point (`point`): a linear start
(the inhomogeneous DLT on undistorted pixels, Hartley & Zisserman 12.2) refined
by Gauss-Newton on the reprojection error, with R = sigma^2 (J^T J)^-1 and the
chi-square of the reprojection residual (2 n_seen - 3 dof).

The model knows nothing of any backend; the GTSAM factors of its pixels are built
by `estim.ballistic.backends.gtsam_sensors`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from estim.ballistic.sensors.base import Frame, TriangulatedPoint
from estim.linalg import inv3_sym_matrix, solve3_sym
from estim.errors import InvalidInputError
from estim.geometry import distortion
from estim.geometry.camera import Camera, Rig
from estim.tracks import PixelTrack
from estim.typing import BoolArray, FloatArray
from estim.validation import as_float_array, as_positive

MAX_SIGMA_PX = 1e4     # a detection noise larger than any image carries no information
GN_MAX_ITERATIONS = 8
GN_STEP_TOL_M = 1e-3   # quadratic convergence: a step of s metres leaves ~ s^2 / depth, here <= ~3e-7 m


class PixelModel:
    """Pixels of the ball centre in every camera of `rig`, noise `sigma_px` [px] per coordinate.

    Parameters
    ----------
    rig : Rig
        n >= 1 calibrated cameras (`StereoRig` is the n = 2 case).
    sigma_px : float
        Detection noise standard deviation per pixel coordinate [px].
    """

    def __init__(self, rig: Rig, sigma_px: float = 0.5) -> None:
        if not isinstance(rig, Rig):
            raise InvalidInputError(f"rig must be an estim.Rig or StereoRig, got {type(rig).__name__}")
        if isinstance(sigma_px, bool):
            raise InvalidInputError(f"sigma_px must be a number [px], got {sigma_px!r}")
        self.rig = rig
        self.sigma_px = as_positive(sigma_px, "sigma_px")
        if not 1e-9 <= self.sigma_px <= MAX_SIGMA_PX:
            raise InvalidInputError(f"sigma_px must be in [1e-9, {MAX_SIGMA_PX:g}] px (a pixel noise beyond the "
                                    f"image is no measurement), got {sigma_px!r}")
        self.n_cameras = rig.n_cameras
        self.noise_unit = "px"
        self.dim = 2 * self.n_cameras
        self.groups = tuple(np.array([2 * c, 2 * c + 1]) for c in range(self.n_cameras))
        self._pinhole = all(cam.dist is None for cam in rig.cameras)
        P = np.stack([cam.P for cam in rig.cameras])                  # (n, 3, 4), world -> pixels
        self._P, self._M, self._m = P, P[:, :, :3].copy(), P[:, :, 3].copy()
        self._M_flat_t = self._M.reshape(-1, 3).T.copy()       # (3, 3n): X @ it stacks every camera's M X
        self._P_floats = [tuple(cam_P.ravel().tolist()) for cam_P in P]  # the 12 entries of each P, row-major
        self._subsets: dict[tuple[int, ...], tuple[FloatArray, ...]] = {}

    def __repr__(self) -> str:
        return f"PixelModel({self.n_cameras} cameras {list(self.rig.names)}, sigma_px={self.sigma_px:g})"

    def noise_scale(self) -> float:
        return self.sigma_px

    def track_kind(self) -> str:
        return f"estim.PixelTrack of {self.n_cameras} cameras"

    # ------------------------------------------------------------------ frames
    def frames(self, track: Any) -> list[Frame]:
        """The frames of a `PixelTrack` (or `StereoTrack`) of this rig's n cameras."""
        if not isinstance(track, PixelTrack):
            raise InvalidInputError("track must be an estim.PixelTrack / StereoTrack for a PixelModel, "
                                    f"got {type(track).__name__}")
        if track.n_cameras != self.n_cameras:
            raise InvalidInputError(f"the track has {track.n_cameras} cameras, the rig {self.n_cameras}")
        return [Frame(float(t), uv) for t, uv in zip(track.t_s, track.uv_px)]

    def check_cov(self, cov: Any) -> None:
        if cov is not None:
            raise InvalidInputError("pixel measurements take no per-frame covariance (sigma_px is the model's)")

    def check_frame(self, z: Any, cov: Any = None) -> FloatArray:
        """One frame's pixels as (n, 2) float, checked (NaN rows = missed)."""
        self.check_cov(cov)
        if type(z) is np.ndarray and z.dtype == np.float64 and z.shape == (self.n_cameras, 2):
            uv = z.copy()                                              # fast path: already the right array
            if np.isfinite(uv).all():
                return uv                                              # every camera saw it
            nan = np.isnan(uv)
        else:
            uv = as_float_array(z, "uv_px", (self.n_cameras, 2), allow_nan=True)
            nan = np.isnan(uv)
        if np.isinf(uv).any():
            raise InvalidInputError("uv_px holds inf values")
        half = nan.any(axis=1) & ~nan.all(axis=1)
        if half.any():
            raise InvalidInputError(f"uv_px[{int(np.flatnonzero(half)[0])}] has one NaN coordinate: a detection "
                                    "is missing as a whole or not at all")
        return uv

    def rows(self, frame: Frame) -> BoolArray:
        """Which of the 2n rows the frame measured."""
        return np.isfinite(frame.z).reshape(self.dim)

    def flat(self, frame: Frame) -> FloatArray:
        return np.asarray(frame.z).reshape(self.dim)

    # ------------------------------------------------------------------ h and H
    def h(self, p_world: FloatArray) -> FloatArray:
        """Pixels (2n,) [px] of a position (3,); NaN for a camera it is behind."""
        if self._pinhole:
            hom = self._M @ p_world + self._m                          # (n, 3): lambda (u, v, 1)
            uv = hom[:, :2] / hom[:, 2:3]
            uv[hom[:, 2] <= 0] = np.nan
            return uv.reshape(self.dim)
        return self.rig.project(p_world).reshape(self.dim)

    def h_batch(self, p_world: FloatArray) -> FloatArray:
        """Pixels (N, 2n) for positions (N, 3)."""
        if self._pinhole:
            hom = np.einsum("cij,nj->nci", self._M, p_world) + self._m[None]
            uv = hom[..., :2] / hom[..., 2:3]
            uv[hom[..., 2] <= 0] = np.nan
            return uv.reshape(-1, self.dim)
        return self.rig.project(p_world).reshape(-1, self.dim)

    def jacobian(self, p_world: FloatArray) -> FloatArray:
        """dh/dp (2n, 3) [px/m] at a position (3,)."""
        if self._pinhole:
            hom = self._M @ p_world + self._m
            w = hom[:, 2:3]
            uv = hom[:, :2] / w
            # d(u, v)/dX = (P[:2, :3] - (u, v) P[2, :3]) / lambda
            return ((self._M[:, :2, :] - uv[:, :, None] * self._M[:, 2:3, :]) / w[:, :, None]).reshape(self.dim, 3)
        return self.rig.project_jacobian(p_world)

    def h_and_jacobian(self, p_world: FloatArray) -> tuple[FloatArray, FloatArray]:
        """`h` and `jacobian` at one position, sharing the projection (the gate's hot path)."""
        if not self._pinhole:
            return self.h(p_world), self.jacobian(p_world)
        hom = self._M @ p_world + self._m
        w = hom[:, 2:3]
        uv = hom[:, :2] / w
        H = ((self._M[:, :2, :] - uv[:, :, None] * self._M[:, 2:3, :]) / w[:, :, None]).reshape(self.dim, 3)
        uv[hom[:, 2] <= 0] = np.nan
        return uv.reshape(self.dim), H

    def h_and_jacobian_batch(self, p_world: FloatArray) -> tuple[FloatArray, FloatArray]:
        """`h_batch` (N, 2n) and the Jacobians (N, 2n, 3) of positions (N, 3), in one pass."""
        if not self._pinhole:
            return self.h_batch(p_world), self.rig.project_jacobian(p_world).reshape(-1, self.dim, 3)
        hom = (p_world @ self._M_flat_t).reshape(len(p_world), -1, 3) + self._m    # (N, n, 3)
        w = hom[..., 2:3]
        uv = hom[..., :2] / w
        H = (self._M[None, :, :2, :] - uv[..., None] * self._M[None, :, 2:3, :]) / w[..., None]
        uv[hom[..., 2] <= 0] = np.nan
        return uv.reshape(-1, self.dim), H.reshape(-1, self.dim, 3)

    def noise_cov(self, frame: Frame, rows: BoolArray) -> FloatArray:
        """R of the measured rows: sigma_px^2 I (a fresh array)."""
        return self.sigma_px**2 * np.eye(int(rows.sum()))

    def residual_chi2(self, frames: list[Frame], p_world: FloatArray) -> FloatArray:
        """Per frame and camera, |uv - h(p)|^2 / sigma^2 (n_frames, n) (NaN where missed)."""
        z = np.stack([f.z for f in frames])                              # (N, n, 2)
        h = self.h_batch(np.asarray(p_world)).reshape(z.shape)
        return ((z - h) ** 2).sum(axis=2) / self.sigma_px**2

    # ------------------------------------------------------------------ one frame as a point
    def point(self, frame: Frame, rows: BoolArray | None = None) -> TriangulatedPoint | None:
        """The frame triangulated from the cameras in `rows` (default: all that saw it).

        None when fewer than two cameras are used, the rays are parallel, the
        point lands behind a camera or Gauss-Newton does not converge.
        """
        rows = self.rows(frame) if rows is None else rows
        cams = [c for c in range(self.n_cameras) if rows[2 * c] and rows[2 * c + 1]]
        if len(cams) < 2:
            return None
        if self._pinhole:
            return self._point_pinhole(cams, np.asarray(frame.z).tolist())
        key = tuple(cams)
        if key not in self._subsets:
            c = list(key)
            P = self._P[c]
            self._subsets[key] = (P, P[:, :, :3].copy(), P[:, :, 3].copy(), P[:, :2, :3].copy(), P[:, 2:3, :3].copy())
        sub = self._subsets[key]
        uv = np.asarray(frame.z)[cams]
        X = self._linear_point(cams, uv, sub[0])
        if X is None:
            return None
        var = self.sigma_px**2
        converged = False
        for _ in range(GN_MAX_ITERATIONS):
            uv_hat, J, depth = self._project_cams(cams, X, sub)
            if not (depth.min() > 0):
                return None
            r = (uv - uv_hat).reshape(-1)
            JtJ_inv = inv3_sym_matrix(J.T @ J)
            if JtJ_inv is None:
                return None
            step = JtJ_inv @ (J.T @ r)                                   # Gauss-Newton on |uv - project(X)|^2
            X = X + step
            if np.abs(step).max() < GN_STEP_TOL_M:
                converged = True
                break
        if not (converged and np.isfinite(X).all()):
            return None
        r = r - J @ step                                                 # the residual after the step, to 2nd order
        R = var * JtJ_inv                                                # cov = sigma^2 (J^T J)^-1 (Gauss-Markov)
        return TriangulatedPoint(X, 0.5 * (R + R.T), float(r @ r) / var, 2 * len(cams) - 3)

    def _point_pinhole(self, cams: list[int], uv: list[list[float]]) -> TriangulatedPoint | None:
        """`point` for cameras without distortion, in scalar arithmetic.

        The same steps as the general path below (linear start, Gauss-Newton,
        R = sigma^2 (J^T J)^-1), written out for the 2-3 cameras of a frame:
        numpy's per-call cost (~1 us per operation on arrays of 3-12 numbers)
        made this 4x slower, and it runs on every frame of every point filter.
        """
        Ps = [self._P_floats[c] for c in cams]
        obs = [uv[c] for c in cams]
        # Linear start: rows a = u P_3 - P_1 and b = v P_3 - P_2 of the inhomogeneous
        # DLT (H&Z 12.2), solved by its normal equations (A^T A) X = -A^T a_4.
        n00 = n01 = n02 = n11 = n12 = n22 = g0 = g1 = g2 = 0.0
        for P, (u, v) in zip(Ps, obs):
            for w, o in ((u, 0), (v, 4)):
                a0, a1, a2, a3 = w * P[8] - P[o], w * P[9] - P[o + 1], w * P[10] - P[o + 2], w * P[11] - P[o + 3]
                n00 += a0 * a0; n01 += a0 * a1; n02 += a0 * a2; n11 += a1 * a1; n12 += a1 * a2; n22 += a2 * a2
                g0 -= a0 * a3; g1 -= a1 * a3; g2 -= a2 * a3
        solved = solve3_sym(n00, n01, n02, n11, n12, n22, g0, g1, g2)
        if solved is None:
            return None
        x, y, z = solved[1]
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return None
        var = self.sigma_px**2
        for _ in range(GN_MAX_ITERATIONS):
            # Gauss-Newton on |uv - project(X)|^2: J^T J and J^T r summed over the cameras.
            n00 = n01 = n02 = n11 = n12 = n22 = g0 = g1 = g2 = rr = 0.0
            for P, (u, v) in zip(Ps, obs):
                hu = P[0] * x + P[1] * y + P[2] * z + P[3]
                hv = P[4] * x + P[5] * y + P[6] * z + P[7]
                w = P[8] * x + P[9] * y + P[10] * z + P[11]
                if not w > 0.0:
                    return None                                          # behind this camera
                pu, pv = hu / w, hv / w
                ru, rv = u - pu, v - pv
                # d(u, v)/dX = (P[:2, :3] - (u, v) P[2, :3]) / lambda
                j0, j1, j2 = (P[0] - pu * P[8]) / w, (P[1] - pu * P[9]) / w, (P[2] - pu * P[10]) / w
                k0, k1, k2 = (P[4] - pv * P[8]) / w, (P[5] - pv * P[9]) / w, (P[6] - pv * P[10]) / w
                n00 += j0 * j0 + k0 * k0; n01 += j0 * j1 + k0 * k1; n02 += j0 * j2 + k0 * k2
                n11 += j1 * j1 + k1 * k1; n12 += j1 * j2 + k1 * k2; n22 += j2 * j2 + k2 * k2
                g0 += j0 * ru + k0 * rv; g1 += j1 * ru + k1 * rv; g2 += j2 * ru + k2 * rv
                rr += ru * ru + rv * rv
            solved = solve3_sym(n00, n01, n02, n11, n12, n22, g0, g1, g2)
            if solved is None:
                return None
            inv, (s0, s1, s2) = solved
            x, y, z = x + s0, y + s1, z + s2
            if max(abs(s0), abs(s1), abs(s2)) < GN_STEP_TOL_M:
                break
        else:
            return None                                                  # no convergence
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return None
        # The residual after the step, to 2nd order: |r - J s|^2 = r^T r - s^T J^T r.
        chi2 = max(rr - (s0 * g0 + s1 * g1 + s2 * g2), 0.0) / var
        i00, i01, i02, i11, i12, i22 = inv
        R = np.array([[i00, i01, i02], [i01, i11, i12], [i02, i12, i22]])
        R *= var                                                         # cov = sigma^2 (J^T J)^-1 (Gauss-Markov)
        return TriangulatedPoint(np.array([x, y, z]), R, chi2, 2 * len(cams) - 3)

    def _linear_point(self, cams: list[int], uv: FloatArray, P: FloatArray) -> FloatArray | None:
        """Inhomogeneous DLT on undistorted pixels: (u P_3 - P_1) X = 0, (v P_3 - P_2) X = 0."""
        if not self._pinhole:
            uv = np.stack([self.rig.cameras[c].undistort_px(uv[i]) for i, c in enumerate(cams)])
        A = (uv[:, :, None] * P[:, 2:3, :] - P[:, :2, :]).reshape(-1, 4)
        try:
            X = np.linalg.solve(A[:, :3].T @ A[:, :3], -A[:, :3].T @ A[:, 3])
        except np.linalg.LinAlgError:
            return None
        return X if np.isfinite(X).all() else None

    def _project_cams(self, cams: list[int], X: FloatArray,
                      sub: tuple[FloatArray, ...]) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Pixels (k, 2), Jacobian (2k, 3) and depth (k,) of X in the cameras `cams`."""
        _, M, m, M12, M3 = sub
        hom = M @ X + m
        depth = hom[:, 2]
        if self._pinhole:
            w = hom[:, 2:3]
            uv = hom[:, :2] / w
            J = ((M12 - uv[:, :, None] * M3) / w[:, :, None]).reshape(-1, 3)
            return uv, J, depth
        cameras = [self.rig.cameras[c] for c in cams]
        uv = np.stack([cam.project(X) for cam in cameras])
        J = np.concatenate([cam.project_jacobian(X) for cam in cameras], axis=0)
        return uv, J, depth


def undistorted_measurement(cam: Camera, uv_px: FloatArray, sigma_px: float) -> tuple[FloatArray, FloatArray]:
    """Undistorted pixel (2,) and its first-order covariance (2, 2) [px^2] (k3 != 0 fallback).

    uv_d = A d(x) + c with x the undistorted normalised point, so
    d uv_u / d uv_d = A D(x)^-1 A^-1 and Sigma_u = sigma^2 J J^T.
    """
    uv_u = cam.undistort_px(uv_px)
    Kc = cam.K
    y = (uv_u[1] - Kc[1, 2]) / Kc[1, 1]
    x = (uv_u[0] - Kc[0, 2] - Kc[0, 1] * y) / Kc[0, 0]
    D = distortion.distort_jacobian(np.array([[x, y]]), cam.dist)[0]
    A = Kc[:2, :2]
    J = A @ np.linalg.solve(D, np.linalg.inv(A))
    return uv_u, sigma_px**2 * (J @ J.T)
