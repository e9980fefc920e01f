"""One frame's 3-D point from the cameras that saw it, with its covariance: the per-frame fast path.

`triangulation.triangulate` solves many frames at once (element-wise over arrays);
a causal tracker has one frame at a time, where numpy's per-call cost would dominate.
`FrameTriangulator.point` is the same estimate for one frame: a linear start (the
inhomogeneous DLT on undistorted pixels, Hartley & Zisserman 2003, sec. 12.2) refined
by Gauss-Newton on the squared reprojection error in every camera used, the
Gauss-Markov covariance R = sigma^2 (J^T J)^-1 and the chi-square of the residual
(2 n - 3 dof). For cameras without distortion every step is written in scalar
arithmetic on the 12 entries of each projection matrix: on the 2-3 cameras of a
frame that is several times faster than the same steps on small numpy arrays.
"""

from __future__ import annotations

import math

import numpy as np

from estim.geometry.camera import Rig
from estim.linalg import inv3_sym_matrix, solve3_sym
from estim.typing import FloatArray

GN_MAX_ITERATIONS = 8
GN_STEP_TOL_M = 1e-3   # quadratic convergence: a step of s metres leaves ~ s^2 / depth, here <= ~3e-7 m


class FrameTriangulator:
    """The one-frame triangulation of a rig (module docstring).

    Parameters
    ----------
    rig : Rig
    """

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        self.pinhole = all(cam.dist is None for cam in rig.cameras)
        P = np.stack([cam.P for cam in rig.cameras])                  # (n, 3, 4), world -> pixels
        self._P = P
        self._P_floats = [tuple(cam_P.ravel().tolist()) for cam_P in P]  # the 12 entries of each P, row-major
        self._subsets: dict[tuple[int, ...], tuple[FloatArray, ...]] = {}

    def point(self, cams: list[int], uv_px: FloatArray, sigma_px: float) -> tuple[FloatArray, FloatArray, float] | None:
        """The point seen by the cameras `cams` (>= 2 indices into the rig) at `uv_px` (n, 2).

        Returns
        -------
        (X (3,) [m], R (3, 3) [m^2], chi2) or None
            None when the rays are parallel, the point lands behind a camera or
            Gauss-Newton does not converge.
        """
        if self.pinhole:
            return self._point_pinhole(cams, np.asarray(uv_px).tolist(), sigma_px)
        key = tuple(cams)
        if key not in self._subsets:
            c = list(key)
            P = self._P[c]
            self._subsets[key] = (P, P[:, :, :3].copy(), P[:, :, 3].copy(), P[:, :2, :3].copy(), P[:, 2:3, :3].copy())
        sub = self._subsets[key]
        uv = np.asarray(uv_px)[cams]
        X = self._linear_point(cams, uv, sub[0])
        if X is None:
            return None
        var = sigma_px**2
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
        return X, 0.5 * (R + R.T), float(r @ r) / var

    def _point_pinhole(self, cams: list[int], uv: list[list[float]],
                       sigma_px: float) -> tuple[FloatArray, FloatArray, float] | None:
        """`point` for cameras without distortion, in scalar arithmetic (the same steps)."""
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
        var = sigma_px**2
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
        return np.array([x, y, z]), R, chi2

    def _linear_point(self, cams: list[int], uv: FloatArray, P: FloatArray) -> FloatArray | None:
        """Inhomogeneous DLT on undistorted pixels: (u P_3 - P_1) X = 0, (v P_3 - P_2) X = 0."""
        if not self.pinhole:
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
        if self.pinhole:
            w = hom[:, 2:3]
            uv = hom[:, :2] / w
            J = ((M12 - uv[:, :, None] * M3) / w[:, :, None]).reshape(-1, 3)
            return uv, J, depth
        cameras = [self.rig.cameras[c] for c in cams]
        uv = np.stack([cam.project(X) for cam in cameras])
        J = np.concatenate([cam.project_jacobian(X) for cam in cameras], axis=0)
        return uv, J, depth
