"""The closed-form least-squares baselines: the thesis's method, and one linear solve from pixels.

"thesis" (Lund 2002, chapter 8), exactly as the thesis does it:

1. triangulate every frame by the linear DLT solve (eq. 7.4);
2. regress ``[X, Y, Z + g t^2/2] = [1, t] theta`` (eq. 8.7), theta is 2x3, on at
   least six samples (section 8.2);
3. read the parameters (eq. 8.12-8.14) with (I, J, K) the velocity row of theta:
   ``v = sqrt(I^2 + J^2 + K^2)`` (the thesis prints I^2 + J^2 + K^2, a typo),
   ``theta = acos(sqrt((I^2 + J^2) / v^2))``, ``phi = acos(sqrt(J^2 / (I^2 + J^2)))``;
4. cross the plane x = X_p (eq. 8.15-8.18): ``t_p = (X_p - x0) / (-v cos(theta) sin(phi))``,
   ``Y_p = y0 - v cos(theta) cos(phi) t_p``, ``Z_p = z0 + v sin(theta) t_p - g t_p^2 / 2``.

The angle formulas drop the signs of I, J and K: they assume a throw towards -x
and -y that rises (I < 0, J < 0, K > 0), as in the thesis's set-up. We keep
them (so the baseline is the thesis's) and flag estimates where the signs differ
("thesis_sign_assumption_violated"); the state then follows the angles.

"lsq": one linear least-squares solve for (p0, v0) straight from all pixel
equations of the n cameras (or, for 3-D points, the weighted linear fit).
With P the 3x4 projection matrix and the ideal (undistorted) pixel
(u, v), each coordinate gives one equation linear in the state, because
``X(t) = p0 + v0 t - g t^2/2 e_z`` is linear in (p0, v0):
``(P_1 - u P_3) . [X(t), 1] = 0`` and ``(P_2 - v P_3) . [X(t), 1] = 0``.
The equation's error is the pixel error times the projective depth
``lambda = P_3 . [X, 1]``, so the rows are weighted by 1/lambda^2 using the
unweighted solution (one re-weighted solve; the result is then the
first-order maximum-likelihood estimate), and the covariance is
``sigma^2 (A^T W A)^-1``.

Both check their measurements as the batch smoother checks its solution: where the
weighted fit with gravity of those they keep leaves a chi-square far beyond its degrees of
freedom (outliers kept without ``robust``, a noise larger than stated), the estimate is
flagged "inconsistent" (`inconsistent_flag`). Where the measurements they start from are
such a fit, and besides a parabola of another acceleration than gravity (a nested-model
F-test of the fit with a free acceleration against the fit with gravity's), and no frames
of the track agree on a trajectory (the other estimators' consensus start, which refuses
such tracks), they are no ballistic flight in the units given (times in milliseconds: a
millionth of g) and the baseline refuses (`check_flight`).
"""

from __future__ import annotations

import math

import numpy as np

from estim.ballistic.estimate import BallisticEstimate
from estim.ballistic.gating import OutlierPolicy, chi2_inconsistent, gate_against_start, outlier_flags
from estim.ballistic.init import fit_state, initial_trajectory
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.sensors import PixelModel, PointModel, as_sensor
from estim.ballistic.sensors.base import chi2_gates
from estim.errors import GeometryError, InsufficientDataError, InvalidInputError
from estim.geometry.camera import Rig
from estim.geometry.triangulation import triangulate, triangulation_covariance
from estim.tracks import PixelTrack, PointTrack
from estim.typing import FloatArray

THESIS_MIN_SAMPLES = 6


def _fit_chi2(H: FloatArray, y: FloatArray) -> tuple[float, FloatArray]:
    """The least-squares fit of whitened rows: (its chi-square, the solution)."""
    x = np.linalg.lstsq(H, y, rcond=None)[0]
    return float(np.sum((H @ x - y) ** 2)), x


def gravity_test_points(tau: FloatArray, p: FloatArray, C: FloatArray, g: float) -> tuple[float, float, FloatArray, int]:
    """The parabola through 3-D points p (n, 3) at times tau (n,) with covariances C (n, 3, 3), fitted
    twice by weighted least squares: with the acceleration gravity's and free.
    Returns (chi-square with gravity, chi-square free, the free acceleration (3,), its dof)."""
    L = np.linalg.cholesky(np.linalg.inv(C))                          # W = L L^T: whiten by L^T
    Lt = L.swapaxes(-1, -2)
    eye = np.broadcast_to(np.eye(3), C.shape)
    H = np.concatenate([eye, tau[:, None, None] * eye, 0.5 * tau[:, None, None] ** 2 * eye], axis=2)  # (n, 3, 9)
    Hw = (Lt @ H).reshape(-1, 9)
    y = p.copy()
    y_free = (Lt @ y[..., None]).reshape(-1)
    y[:, 2] += 0.5 * g * tau**2
    chi2_gravity, _ = _fit_chi2(Hw[:, :6], (Lt @ y[..., None]).reshape(-1))
    chi2_free, x = _fit_chi2(Hw, y_free)
    return chi2_gravity, chi2_free, x[6:], 3 * len(tau) - 9


def inconsistent_flag(gravity_test: tuple[float, float, FloatArray, int]) -> tuple[str, ...]:
    """("inconsistent",) when the weighted fit with gravity of a baseline's measurements has a
    chi-square far beyond its degrees of freedom (`chi2_inconsistent`), else ().
    `gravity_test` (`gravity_test_points`): the chi-squares of the weighted fits with gravity's
    acceleration and with a free one, the free acceleration, and the free fit's dof. (The
    weighted fit, not the thesis's unweighted regression: its residuals are not the noise's
    to explain, their chi-square runs to several times the dof on clean tracks.)"""
    return ("inconsistent",) if chi2_inconsistent(gravity_test[0], gravity_test[3] + 3) else ()


def check_flight(sensor: PixelModel | PointModel, track: PixelTrack | PointTrack, model: BallisticModel,
                 policy: OutlierPolicy, name: str, gravity_test: tuple[float, float, FloatArray, int]) -> None:
    """Refuse (`InsufficientDataError`) measurements that are no ballistic flight in the units
    given: their fit with gravity is inconsistent (`inconsistent_flag`), they contradict gravity
    itself (the nested-model F-test of the free acceleration, on 3 and dof degrees of freedom,
    fails at ``policy.gate_probability``), and no frames of the track agree on a trajectory
    (the consensus start of the other estimators, `init.initial_trajectory`, finds none).

    A noise larger than stated leaves the F-statistic near 1 (both fits suffer alike);
    outliers can bend the free acceleration, but the frames between them agree; times in
    milliseconds make the track a parabola of a millionth of g that no frames of it agree with.
    """
    chi2_gravity, chi2_free, a_free, dof_free = gravity_test
    if not inconsistent_flag(gravity_test) or dof_free <= 0 or policy.gate_probability >= 1.0:
        return
    from scipy.stats import f as f_dist

    f_stat = (chi2_gravity - chi2_free) / 3.0 / max(chi2_free / dof_free, 1e-300)
    if f_stat <= float(f_dist.ppf(policy.gate_probability, 3, dof_free)):
        return
    frames = [f for f in sensor.frames(track) if sensor.rows(f).any()]
    try:
        initial_trajectory(sensor, frames, model, ParamLayout(), None, policy, name=name)
    except InsufficientDataError as exc:
        a, g = float(np.linalg.norm(a_free)), model.g
        scale = f", it moves as if they were {math.sqrt(g / a):.3g} times too large" if a > 0.0 and g > 0.0 else ""
        raise InsufficientDataError(
            f"the '{name}' fit leaves a chi-square of {chi2_gravity:.3g} on {dof_free + 3} degree(s) of freedom, the "
            f"track's own acceleration ({a:.3g} m/s^2) contradicts gravity ({g:g} m/s^2), and {exc}: no ballistic "
            f"flight in these units (are the times in seconds{scale}?)") from None


# ---------------------------------------------------------------------- the thesis
def thesis_regression(t_s: FloatArray, p_world: FloatArray, g: float) -> FloatArray:
    """Eq. 8.7 (Lund 2002): theta (2, 3) with [X, Y, Z + g t^2/2] = [1, t] theta."""
    Y = p_world.copy()
    Y[:, 2] += 0.5 * g * t_s**2
    Phi = np.column_stack([np.ones_like(t_s), t_s])
    theta, *_ = np.linalg.lstsq(Phi, Y, rcond=None)
    return theta


def thesis_parameters(theta: FloatArray) -> dict[str, float]:
    """Eq. 8.12-8.14 (Lund 2002), speed formula corrected: x0, y0, z0, v, theta, phi."""
    x0, y0, z0 = theta[0]
    I, J, K = theta[1]
    v = math.sqrt(I * I + J * J + K * K)                      # eq. 8.12 (corrected: sqrt)
    elevation = math.acos(math.sqrt((I * I + J * J) / (v * v)))  # eq. 8.13
    azimuth = math.acos(math.sqrt(J * J / (I * I + J * J)))       # eq. 8.14
    return {"x0": x0, "y0": y0, "z0": z0, "v": v, "theta": elevation, "phi": azimuth}


def thesis_crossing(params: dict[str, float], x_plane_m: float, g: float) -> tuple[float, FloatArray]:
    """Eq. 8.15-8.18 (Lund 2002): (t_p, (X_p, Y_p, Z_p)) where the ball crosses x = X_p."""
    v, th, ph = params["v"], params["theta"], params["phi"]
    vx = -v * math.cos(th) * math.sin(ph)
    if abs(vx) < 1e-12:
        raise GeometryError("the thesis's crossing needs a velocity along -x (v cos(theta) sin(phi) > 0)")
    t_p = (x_plane_m - params["x0"]) / vx                                   # eq. 8.15
    y_p = params["y0"] - v * math.cos(th) * math.cos(ph) * t_p              # eq. 8.16
    z_p = params["z0"] + v * math.sin(th) * t_p - 0.5 * g * t_p**2     # eq. 8.17
    return t_p, np.array([x_plane_m, y_p, z_p])


def _consensus_mask(sensor: PixelModel, track: PixelTrack, model: BallisticModel,
                    policy: OutlierPolicy) -> tuple[np.ndarray, int] | None:
    """With a robust fit: which camera detections (N, n_cams) agree with the consensus start
    (`gating.gate_against_start`), and how many were refused; None when no consensus forms."""
    frames = sensor.frames(track)
    rows = [sensor.rows(f) for f in frames]
    try:
        start, _ = initial_trajectory(sensor, [f for f, r in zip(frames, rows) if r.any()], model, ParamLayout(),
                                      None, policy, name="the robust fit")
    except InsufficientDataError:
        return None
    gated, n_refused = gate_against_start(sensor, frames, rows, model, ParamLayout(), start, policy.gate_probability)
    keep = np.array([[bool(g[2 * c] and g[2 * c + 1]) for c in range(sensor.n_cameras)] for g in gated])
    return keep, n_refused


def estimate_thesis(sensor: PixelModel | Rig, track: PixelTrack, *, sigma_px: float | None = None,
                    model: BallisticModel | None = None,
                    min_samples: int = THESIS_MIN_SAMPLES, robust: str | None = None,
                    policy: OutlierPolicy = OutlierPolicy()) -> BallisticEstimate:
    """The thesis's baseline: DLT per frame, eq. 8.7 regression, eq. 8.12-8.14 parameters.

    The regression's time origin is the first frame used (the thesis's clock
    starts at release, where the two agree; a camera clock far from zero would
    otherwise make [1, t] ill-conditioned). Its covariance propagates the
    first-order triangulation covariance of each frame (for `sigma_px`) through
    the regression; the thesis itself gives none. Points whose residual from the
    fitted parabola fails the chi-square gate (3 dof, Mahalanobis in their own
    covariance) are flagged "outliers", or, with `robust`, removed and the
    regression repeated. ``info`` holds the thesis's parameters (v, theta, phi,
    x0, y0, z0).
    """
    model = model or BallisticModel()
    if not model.is_linear:
        raise InvalidInputError("the thesis's baseline has no drag or spin model")
    sensor = as_sensor(sensor, sigma_px)
    rig = sensor.rig
    both = track.both_detected
    n = int(both.sum())
    if n < min_samples:
        raise InsufficientDataError(f"track has {n} frame(s) seen by both cameras; the thesis's regression needs at "
                                    f"least {min_samples} (section 8.2)")
    t_all = track.t_s[both]
    t0 = float(t_all[0])
    X_all = triangulate(rig, track.uv_px[both], method="dlt", on_degenerate="nan")   # eq. 7.4
    keep = np.isfinite(X_all).all(axis=1)
    consensus = _consensus_mask(sensor, track, model, policy) if robust is not None else None
    if consensus is not None and int(consensus[0][both].all(axis=1).sum()) >= min_samples:
        keep &= consensus[0][both].all(axis=1)           # refused: counted with the inconsistent points below
    C_all = np.full((n, 3, 3), np.nan)
    if keep.any():
        C_all[keep] = triangulation_covariance(rig, X_all[keep], sensor.sigma_px, method="dlt",
                                               uv_px=track.uv_px[both][keep])          # (n, 3, 3)
    keep &= np.isfinite(C_all).all(axis=(1, 2))
    gate3 = chi2_gates(policy.gate_probability, (3,))[3]
    n_flagged = int((~keep).sum())
    if int(keep.sum()) >= min_samples:         # the measurements the fit starts from: a flight?
        check_flight(sensor, track, model, policy, "thesis",
                     gravity_test_points(t_all[keep] - t0, X_all[keep], C_all[keep], model.g))
    for _ in range(n):
        if int(keep.sum()) < min_samples:
            raise InsufficientDataError(f"{int(keep.sum())} consistent frame(s) left; the thesis's regression "
                                        f"needs at least {min_samples}")
        tau, X, C = t_all[keep] - t0, X_all[keep], C_all[keep]
        theta = thesis_regression(tau, X, model.g)                                # eq. 8.7
        fit = np.column_stack([np.ones_like(tau), tau]) @ theta
        fit[:, 2] -= 0.5 * model.g * tau**2
        r = X - fit
        d2 = np.einsum("ni,ni->n", r, np.linalg.solve(C, r[:, :, None])[:, :, 0])
        bad = d2 > gate3
        if not bad.any() or robust is None:
            n_flagged += int(bad.sum())
            break
        worst = np.flatnonzero(keep)[int(np.argmax(np.where(bad, d2, -1.0)))]
        keep[worst] = False                                   # remove the worst, fit again
        n_flagged += 1
    flags = list(inconsistent_flag(gravity_test_points(tau, X, C, model.g)))
    params = thesis_parameters(theta)                                                  # eq. 8.12-8.14
    v, th, ph = params["v"], params["theta"], params["phi"]
    v0 = np.array([-v * math.cos(th) * math.sin(ph), -v * math.cos(th) * math.cos(ph), v * math.sin(th)])
    if not np.allclose(v0, theta[1], atol=1e-9 * max(v, 1.0)):
        flags.append("thesis_sign_assumption_violated")
    if n_flagged and robust is None:
        flags.append("outliers")
    many, share = outlier_flags(n_flagged, n)
    flags.extend(many)
    # Covariance: theta = (Phi^T Phi)^-1 Phi^T Y is linear in the triangulated points.
    Phi = np.column_stack([np.ones_like(tau), tau])
    Wt = np.linalg.solve(Phi.T @ Phi, Phi.T)                        # (2, n)
    cov = np.zeros((6, 6))
    for k in range(tau.shape[0]):
        A = np.vstack([Wt[0, k] * np.eye(3), Wt[1, k] * np.eye(3)])
        cov += A @ C[k] @ A.T
    mean = np.concatenate([theta[0], v0])
    info = params | {"n_frames_both": n, "outliers_rejected": n_flagged, "n_rejected": n_flagged, "reinitialised": 0,
                     "outlier_share": share}
    return BallisticEstimate("thesis", t0, mean, cov, model, t_first_s=t0, n_frames=int(keep.sum()),
                             info=info, flags=tuple(flags))


# ---------------------------------------------------------------------- one linear solve
def _pixel_equations(rig: Rig, track: PixelTrack, use: FloatArray, t_ref: float,
                     g: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Rows A (m, 6), right-hand sides b (m,), the frame time of each row, P_3 per row, and the
    (frame, camera) of each row, from the detections in `use` (N, n)."""
    rows, rhs, times, p3s, who = [], [], [], [], []
    a_half = np.array([0.0, 0.0, -0.5 * g])
    for cam_idx, cam in enumerate(rig.cameras):
        seen = use[:, cam_idx]
        if not seen.any():
            continue
        P = cam.P
        uv = cam.undistort_px(track.uv_px[seen, cam_idx])
        dt = track.t_s[seen] - t_ref
        frames = np.flatnonzero(seen)
        for coord in (0, 1):
            c = P[coord][None, :] - uv[:, coord][:, None] * P[2][None, :]     # (m, 4): P_i - u P_3
            rows.append(np.column_stack([c[:, :3], c[:, :3] * dt[:, None]]))
            # c . [p0 + v0 dt + a/2 dt^2, 1] = 0  ->  c[:3] . (p0 + v0 dt) = -c[:3] . a/2 dt^2 - c[3]
            rhs.append(-(c[:, :3] @ a_half) * dt**2 - c[:, 3])
            times.append(dt)
            p3s.append(np.repeat(P[2][None, :], len(dt), axis=0))
            who.append(np.column_stack([frames, np.full(len(frames), cam_idx)]))
    return np.vstack(rows), np.concatenate(rhs), np.concatenate(times), np.vstack(p3s), np.vstack(who)


def _solve_pixel_lsq(A: FloatArray, b: FloatArray, dt: FloatArray, p3: FloatArray, g: float,
                     reweight: bool) -> tuple[FloatArray, FloatArray]:
    """The (re-weighted) solution and each row's projective depth lambda."""
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    if not reweight:
        return x, np.ones(len(b))
    a = np.array([0, 0, -0.5 * g])
    X = x[None, :3] + x[None, 3:] * dt[:, None] + a * dt[:, None] ** 2
    lam = np.einsum("ij,ij->i", p3[:, :3], X) + p3[:, 3]   # projective depth P_3 . [X, 1]
    if (lam <= 0).any():
        raise GeometryError("the 'lsq' solution puts the ball behind a camera; the track is inconsistent")
    w = 1.0 / lam
    x = np.linalg.lstsq(A * w[:, None], b * w, rcond=None)[0]
    X = x[None, :3] + x[None, 3:] * dt[:, None] + a * dt[:, None] ** 2
    return x, np.einsum("ij,ij->i", p3[:, :3], X) + p3[:, 3]


def _gravity_test_pixels(A: FloatArray, b: FloatArray, dt: FloatArray, lam: FloatArray, sigma_px: float,
                         g: float) -> tuple[float, float, FloatArray, int]:
    """`gravity_test_points` for the pixel equations (`_pixel_equations`), weighted by 1/lambda:
    the free acceleration adds the columns c[:3] dt^2 / 2 (c[:3] = A[:, :3]) and takes gravity's
    term out of b."""
    w = 1.0 / (lam * sigma_px)
    A_free = np.column_stack([A, 0.5 * A[:, :3] * dt[:, None] ** 2]) * w[:, None]
    chi2_gravity, _ = _fit_chi2(A * w[:, None], b * w)
    chi2_free, x = _fit_chi2(A_free, (b - 0.5 * g * A[:, 2] * dt**2) * w)
    return chi2_gravity, chi2_free, x[6:], len(b) - 9


def estimate_lsq(sensor: PixelModel | PointModel | Rig, track: PixelTrack | PointTrack, *,
                 sigma_px: float | None = None, model: BallisticModel | None = None, reweight: bool = True,
                 robust: str | None = None,
                 policy: OutlierPolicy = OutlierPolicy()) -> BallisticEstimate:
    """One linear least-squares solve for (p0, v0) (module docstring), from pixels or points.

    The state is at the first frame with a detection. Pixels need at least 6
    independent equations (3 camera detections, one frame seen by two cameras).
    Observations (a camera's pixel pair, or a point) whose residual fails the
    chi-square gate are flagged "outliers", or, with `robust`, removed and the
    solve repeated.
    """
    model = model or BallisticModel()
    if not model.is_linear:
        raise InvalidInputError("the 'lsq' baseline is linear only without drag or spin")
    sensor = as_sensor(sensor, sigma_px)
    if isinstance(sensor, PointModel):
        return _estimate_lsq_points(sensor, track, model, robust, policy)
    rig, sigma_px = sensor.rig, sensor.sigma_px
    use = track.detected.copy()
    seen = use.any(axis=1)
    if 2 * int(use.sum()) < 6 or (use.sum(axis=1) >= 2).sum() < 1:
        raise InsufficientDataError(f"track has {int(use.sum())} camera detection(s); 'lsq' needs at least 3 "
                                    "(6 pixel equations), one frame seen by two cameras")
    t_ref = float(track.t_s[seen][0])
    gate2 = chi2_gates(policy.gate_probability, (2,))[2]
    n_observations = int(use.sum())
    n_flagged = 0
    consensus = _consensus_mask(sensor, track, model, policy) if robust is not None else None
    if consensus is not None and 2 * int((use & consensus[0]).sum()) >= 6 \
            and ((use & consensus[0]).sum(axis=1) >= 2).any():
        n_flagged = int((use & ~consensus[0]).sum())
        use &= consensus[0]
    first = True
    while True:
        A, b, dt, p3, who = _pixel_equations(rig, track, use, t_ref, model.g)
        x, lam = _solve_pixel_lsq(A, b, dt, p3, model.g, reweight)
        gravity_test = _gravity_test_pixels(A, b, dt, lam, sigma_px, model.g)
        if first:                              # the measurements the fit starts from: a flight?
            check_flight(sensor, track, model, policy, "lsq", gravity_test)
            first = False
        residual_px = (A @ x - b) / lam
        d2 = np.zeros(use.shape)
        np.add.at(d2, (who[:, 0], who[:, 1]), (residual_px / sigma_px) ** 2)
        bad = use & (d2 > gate2)
        if not bad.any() or robust is None:
            n_flagged += int(bad.sum())
            break
        worst = np.unravel_index(int(np.argmax(np.where(bad, d2, -1.0))), d2.shape)
        use[worst] = False
        n_flagged += 1
        if 2 * int(use.sum()) < 6:
            raise InsufficientDataError("too few consistent detections left for 'lsq' after removing outliers")
    Aw = A / lam[:, None]
    info_matrix = Aw.T @ Aw
    if np.linalg.cond(info_matrix) > 1e14:
        raise InsufficientDataError(f"the {len(b)} pixel equations do not determine the 6 state parameters "
                                    "(too few frames, or a degenerate geometry)")
    cov = sigma_px**2 * np.linalg.inv(info_matrix)
    inconsistent = inconsistent_flag(gravity_test)
    many, share = outlier_flags(n_flagged, n_observations)
    flags = (("few_frames",) if seen.sum() < THESIS_MIN_SAMPLES else ()) + \
        (("outliers",) if n_flagged and robust is None else ()) + inconsistent + many
    return BallisticEstimate("lsq", t_ref, x, 0.5 * (cov + cov.T), model, t_first_s=t_ref,
                             n_frames=int(use.any(axis=1).sum()),
                             info={"rms_residual_px": float(np.sqrt(np.mean(residual_px**2))), "n_equations": len(b),
                                   "outliers_rejected": n_flagged, "n_rejected": n_flagged, "reinitialised": 0,
                                   "outlier_share": share},
                             flags=flags)


def _estimate_lsq_points(sensor: PointModel, track: PointTrack, model: BallisticModel, robust: str | None,
                         policy: OutlierPolicy) -> BallisticEstimate:
    """The linear weighted least-squares fit of the parabola to 3-D points (eq. 4.7-4.9)."""
    frames = [f for f in sensor.frames(track) if sensor.rows(f).all()]
    if len(frames) < 2:
        raise InsufficientDataError(f"track has {len(frames)} measured point(s); 'lsq' needs at least 2")
    t = np.array([f.t_s for f in frames])
    p = np.array([f.z for f in frames])
    R = np.array([sensor.noise_cov(f, np.ones(3, bool)) for f in frames])
    keep = np.ones(len(frames), bool)
    gate3 = chi2_gates(policy.gate_probability, (3,))[3]
    t_ref = float(t[0])
    n_flagged = 0
    while True:
        gravity_test = gravity_test_points(t[keep] - t_ref, p[keep], R[keep], model.g)
        if keep.all():                         # the measurements the fit starts from: a flight?
            check_flight(sensor, track, model, policy, "lsq", gravity_test)
        W = np.linalg.inv(R[keep])
        x, P, _ = fit_state(model, ParamLayout(), None, t[keep] - t_ref, p[keep], W)
        tau = (t - t_ref)[:, None]
        pred = x[None, :3] + tau * x[None, 3:6]                  # the parabola at every point (gravity only)
        pred[:, 2] -= 0.5 * model.g * tau[:, 0] ** 2
        r = p - pred
        d2 = np.einsum("ni,ni->n", r, np.linalg.solve(R, r[:, :, None])[:, :, 0])
        bad = keep & (d2 > gate3)
        if not bad.any() or robust is None:
            n_flagged += int(bad.sum())
            break
        keep[int(np.argmax(np.where(bad, d2, -1.0)))] = False
        n_flagged += 1
        if keep.sum() < 2:
            raise InsufficientDataError("too few consistent points left for 'lsq' after removing outliers")
    inconsistent = inconsistent_flag(gravity_test)
    flags = (("few_frames",) if keep.sum() < THESIS_MIN_SAMPLES else ()) + \
        (("outliers",) if n_flagged and robust is None else ()) + inconsistent
    return BallisticEstimate("lsq", t_ref, x, P, model, t_first_s=t_ref, n_frames=int(keep.sum()),
                             info={"outliers_rejected": n_flagged, "n_rejected": n_flagged, "reinitialised": 0},
                             flags=flags)
