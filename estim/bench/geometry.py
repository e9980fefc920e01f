"""`estim bench geometry`: our camera model and triangulation against OpenCV, on the same inputs.

Measured here, never asserted in tests (timings depend on the machine). The
inputs are those of the issue's comparison: the lund2002 rig (the thesis's
cameras), 1e5 points spread over the throw volume and seen by both cameras,
pixel noise sigma = 0.5 px. Each timing is the best of a few repetitions (the
least disturbed by other load), per point (per camera-point for projection and
undistortion). Rows:

- projection with distortion: `Camera.project` vs ``cv2.projectPoints``;
- undistortion: `Camera.undistort_px` (Newton to ~1e-13 px) vs
  ``cv2.undistortPoints`` (its default: 5 fixed-point iterations), with the
  largest error against the exact ideal pixels;
- triangulation of the noisy pixel pairs: ours "linear", "optimal", "dlt" vs
  ``cv2.triangulatePoints`` (homogeneous DLT) and ``cv2.correctMatches`` +
  ``cv2.triangulatePoints`` (Hartley-Sturm optimal), time and RMSE [mm];
- triangulation with 3 cameras (a third camera added above the throw), ours only.

Without OpenCV (``pip install opencv-python-headless``, in the ``test`` extra)
the cv2 rows are skipped and the report says so.
"""

from __future__ import annotations

import platform

import numpy as np

import estim
from estim.bench.report import BenchReport, BenchRow, machine_info
from estim.bench.rig import lund2002_rig
from estim.bench.timing import best_of
from estim.linalg import skew

# the distortion added to the lund2002 cameras for the distortion rows (the test suite's `distorted_rig`)
DIST_A = (-0.25, 0.08, 0.001, -0.0005, -0.01)
DIST_B = (-0.2, 0.05, -0.001, 0.0008, 0.0)
SIGMA_PX = 0.5


def _points(rig: estim.Rig, n: int, rng: np.random.Generator) -> np.ndarray:
    """n points in the throw volume seen inside every image of `rig` [m], shape (n, 3)."""
    out = []
    while sum(len(o) for o in out) < n:
        p = np.array([-1.5, -0.4, 1.4]) + rng.normal(scale=[0.8, 0.2, 0.15], size=(n, 3))
        uv = rig.project(p)
        seen = np.ones(n, dtype=bool)
        for i, cam in enumerate(rig.cameras):
            seen &= cam.in_image(uv[:, i])
        out.append(p[seen])
    return np.concatenate(out)[:n]


def _rvec_tvec(cam: estim.Camera):
    import cv2

    T = cam.T_cam_world
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    return rvec, T[:3, 3].copy()


def _fundamental(cam_a: estim.Camera, cam_b: estim.Camera) -> np.ndarray:
    """F with x_b^T F x_a = 0 for pixels of the ideal pinholes: F = [e_b]_x P_b P_a^+ (H&Z eq. 9.1)."""
    Pa, Pb = cam_a.P, cam_b.P
    e_b = Pb @ np.append(cam_a.c_world, 1.0)
    return skew(e_b) @ Pb @ np.linalg.pinv(Pa)


def run_geometry_bench(quick: bool = False) -> BenchReport:
    """Run every row on the lund2002 rig; see the module docstring."""
    try:
        import cv2
    except ImportError:
        cv2 = None
    repeats = 2 if quick else 5
    n = 10_000 if quick else 100_000
    rig = lund2002_rig()
    drig = estim.StereoRig(rig.cam_a.with_dist(DIST_A), rig.cam_b.with_dist(DIST_B))
    rng = np.random.default_rng(0)
    rows: list[BenchRow] = []

    # 1. projection with distortion, per camera-point
    p = _points(drig, n, rng)
    cam = drig.cam_a
    t_ours = best_of(lambda: cam.project(p), repeats)
    rows.append(BenchRow("project with distortion: estim", 1e6 * t_ours / n, "us/point"))
    if cv2 is not None:
        rvec, tvec = _rvec_tvec(cam)
        K, dist = np.array(cam.K), np.array(cam.dist)
        t_cv = best_of(lambda: cv2.projectPoints(p, rvec, tvec, K, dist), repeats)
        uv_cv = cv2.projectPoints(p, rvec, tvec, K, dist)[0][:, 0]
        diff = float(np.abs(uv_cv - cam.project(p)).max())
        rows.append(BenchRow("project with distortion: cv2.projectPoints", 1e6 * t_cv / n, "us/point",
                             f"{t_cv / t_ours:.2f}x ours; max |difference| {diff:.1e} px"))

    # 2. undistortion of the distorted pixels of the same points
    uv_d = cam.project(p)
    uv_ideal = rig.cam_a.project(p)                                  # the same camera without distortion
    t_ours = best_of(lambda: cam.undistort_px(uv_d), repeats)
    err = float(np.abs(cam.undistort_px(uv_d) - uv_ideal).max())
    rows.append(BenchRow("undistort: estim (Newton)", 1e6 * t_ours / n, "us/point", f"max error {err:.1e} px"))
    if cv2 is not None:
        K, dist = np.array(cam.K), np.array(cam.dist)
        src = uv_d.reshape(-1, 1, 2)
        t_cv = best_of(lambda: cv2.undistortPoints(src, K, dist, P=K), repeats)
        err_cv = float(np.abs(cv2.undistortPoints(src, K, dist, P=K)[:, 0] - uv_ideal).max())
        rows.append(BenchRow("undistort: cv2.undistortPoints (default)", 1e6 * t_cv / n, "us/point",
                             f"max error {err_cv:.1e} px"))
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        t_cv2 = best_of(lambda: cv2.undistortPoints(src, K, dist, P=K, criteria=crit), repeats)
        err_cv2 = float(np.abs(cv2.undistortPoints(src, K, dist, P=K, criteria=crit)[:, 0] - uv_ideal).max())
        rows.append(BenchRow("undistort: cv2.undistortPoints (eps 1e-12, 50 it.)", 1e6 * t_cv2 / n, "us/point",
                             f"max error {err_cv2:.1e} px"))

    # 3. triangulation of noisy pixel pairs (the undistorted lund2002 rig, as cv2 needs)
    p = _points(rig, n, rng)
    uv = rig.project(p) + rng.normal(scale=SIGMA_PX, size=(n, 2, 2))

    def rmse_mm(X: np.ndarray) -> float:
        return float(1e3 * np.sqrt(np.nanmean(np.sum((X - p) ** 2, axis=1))))

    for method in ("linear", "optimal", "dlt"):
        t = best_of(lambda m=method: estim.triangulate(rig, uv, m, on_degenerate="nan"), repeats)
        X = estim.triangulate(rig, uv, method, on_degenerate="nan")
        rows.append(BenchRow(f"triangulate {method!r}: estim", 1e6 * t / n, "us/point", f"RMSE {rmse_mm(X):.2f} mm"))
        rows.append(BenchRow(f"triangulate {method!r}: estim RMSE", rmse_mm(X), "mm"))
    if cv2 is not None:
        Pa, Pb = rig.cam_a.P, rig.cam_b.P
        a, b = np.ascontiguousarray(uv[:, 0].T), np.ascontiguousarray(uv[:, 1].T)

        def cv_linear() -> np.ndarray:
            Xh = cv2.triangulatePoints(Pa, Pb, a, b)
            return (Xh[:3] / Xh[3]).T

        t = best_of(cv_linear, repeats)
        X = cv_linear()
        rows.append(BenchRow("triangulate linear: cv2.triangulatePoints", 1e6 * t / n, "us/point",
                             f"RMSE {rmse_mm(X):.2f} mm"))
        rows.append(BenchRow("triangulate linear: cv2.triangulatePoints RMSE", rmse_mm(X), "mm"))
        F = _fundamental(rig.cam_a, rig.cam_b)
        m = n if quick else 20_000                                   # Hartley-Sturm is slow: a subset
        a1, b1 = uv[None, :m, 0].copy(), uv[None, :m, 1].copy()

        def cv_optimal() -> np.ndarray:
            ca, cb = cv2.correctMatches(F, a1, b1)
            Xh = cv2.triangulatePoints(Pa, Pb, ca[0].T.copy(), cb[0].T.copy())
            return (Xh[:3] / Xh[3]).T

        t = best_of(cv_optimal, max(1, repeats // 2))
        X = cv_optimal()
        err = float(1e3 * np.sqrt(np.mean(np.sum((X - p[:m]) ** 2, axis=1))))
        rows.append(BenchRow("triangulate optimal: cv2.correctMatches + triangulatePoints", 1e6 * t / m,
                             "us/point", f"RMSE {err:.2f} mm ({m} points)"))
        rows.append(BenchRow("triangulate optimal: cv2.correctMatches RMSE", err, "mm"))
    else:
        rows.append(BenchRow("cv2 rows skipped", 0.0, "-",
                             "OpenCV is not installed (pip install opencv-python-headless)"))

    # 4. three cameras: ours only (cv2.triangulatePoints takes two views)
    cam_c = estim.Camera.look_at(rig.cam_a.K, (-2.0, 3.5, 3.0), (-2.2, -0.5, 1.3), rig.cam_a.size_px, name="cam4")
    rig3 = estim.Rig([rig.cam_a, rig.cam_b, cam_c])
    p3 = _points(rig3, n, rng)
    uv3 = rig3.project(p3) + rng.normal(scale=SIGMA_PX, size=(n, 3, 2))
    for method in ("linear", "optimal"):
        t = best_of(lambda m=method: estim.triangulate(rig3, uv3, m, on_degenerate="nan"), repeats)
        X = estim.triangulate(rig3, uv3, method, on_degenerate="nan")
        err = float(1e3 * np.sqrt(np.nanmean(np.sum((X - p3) ** 2, axis=1))))
        rows.append(BenchRow(f"triangulate {method!r}, 3 cameras: estim", 1e6 * t / n, "us/point",
                             f"RMSE {err:.2f} mm"))

    machine = {**machine_info(), "python": platform.python_version(), "estim": estim.__version__,
               "numpy": np.__version__, "opencv": "not installed" if cv2 is None else cv2.__version__}
    return BenchReport(tuple(rows), machine, title=f"estim bench geometry (lund2002 rig, sigma {SIGMA_PX} px, "
                                                   f"{n} points)")
