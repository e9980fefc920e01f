"""`PixelModel`: the ball centre's pixels in the n cameras of a calibrated `estim.Rig`.

A frame's measurement is z = (u_0, v_0, ..., u_{n-1}, v_{n-1}) [px] with i.i.d.
N(0, sigma_px^2) noise per coordinate, R = sigma_px^2 I. A camera that missed the
ball leaves its two rows out (`rows`). h(x) = `Rig.project` of the position and
H = `Rig.project_jacobian` (distortion included); for a rig without lens
distortion both are computed straight from the 3x4 matrices P (the same values,
without the per-call argument checks: this is the filters' hot path).

One frame seen by two or more cameras is a 3-D point (`point`), triangulated by
`estim.geometry.frame_triangulation` (a linear start refined by Gauss-Newton on the
reprojection error, R = sigma^2 (J^T J)^-1, and the chi-square of the reprojection
residual with 2 n_seen - 3 dof).

The model knows nothing of any backend; the GTSAM factors of its pixels are built
by `estim.ballistic.backends.gtsam_sensors`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from estim.ballistic.sensors.base import Frame, TriangulatedPoint
from estim.errors import InvalidInputError
from estim.geometry import distortion
from estim.geometry.camera import Camera, Rig
from estim.geometry.frame_triangulation import FrameTriangulator
from estim.tracks import PixelTrack
from estim.typing import BoolArray, FloatArray
from estim.validation import as_float_array, as_positive

MAX_SIGMA_PX = 1e4     # a detection noise larger than any image carries no information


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
        self._triangulator = FrameTriangulator(rig)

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
            # every camera saw it: a float sum is finite when every term is (a sum that overflows,
            # or one non-finite entry, is left to the checks below)
            if math.isfinite(sum(uv.ravel().tolist())):
                return uv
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
        """The frame triangulated from the cameras in `rows` (default: all that saw it), by the
        library's one-frame triangulation (`estim.geometry.frame_triangulation`).

        None when fewer than two cameras are used, the rays are parallel, the
        point lands behind a camera or Gauss-Newton does not converge.
        """
        rows = self.rows(frame) if rows is None else rows
        seen = rows.tolist() if type(rows) is np.ndarray else rows
        cams = [c for c in range(self.n_cameras) if seen[2 * c] and seen[2 * c + 1]]
        if len(cams) < 2:
            return None
        solved = self._triangulator.point(cams, frame.z, self.sigma_px)
        if solved is None:
            return None
        X, R, chi2 = solved
        return TriangulatedPoint(X, R, chi2, 2 * len(cams) - 3)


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
