"""GTSAM smoothing: native factors against estim's models, exactness, independent dense solves,
NEES, robustness, dropouts, drag, ISAM2 = batch, causality, bad input."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import K, P, V, W, X
from scipy.stats import chi2

import estim
from estim.ballistic.backends import factor_graph, online_factors, online_smoother, smoother, warm_start
from estim.ballistic.backends.factor_graph import Q_FLOOR_M2PS3, gravity_dynamics_factors
from estim.ballistic.backends.gtsam_sensors import gtsam_camera
from estim.ballistic.gating import OutlierPolicy
from estim.ballistic.models import BallisticModel, ParamLayout, process_noise
from estim.ballistic.parts import Motion
from estim.ballistic.sensors import PixelModel
from estim.ballistic.sensors.pixels import undistorted_measurement as _undistorted_measurement
from estim.ballistic.tracker import Tracker
from estim.errors import InvalidInputError
from tests.conftest import thesis_throw

G = 9.82
PLANE = estim.Plane.x_equals(-3.0)
T20 = np.arange(20) * 0.03
V0 = np.array([-7.5 * np.cos(np.pi / 6) * np.sin(np.arctan(4.0)),
               -7.5 * np.cos(np.pi / 6) * np.cos(np.arctan(4.0)), 7.5 * np.sin(np.pi / 6)])
X0 = np.concatenate([[0.0, 0.0, 1.0], V0])
GRAVITY = BallisticModel(G)


def estimate_gtsam(rig, track, *, sigma_px=0.5, model=GRAVITY, process_noise_q=0.0, robust=None,
                   estimate_drag=False):
    """The batch backend with the old test-facing arguments."""
    return smoother.estimate_gtsam(PixelModel(rig, sigma_px), track, model=model,
                                   layout=ParamLayout(drag=estimate_drag), process_noise_q=process_noise_q,
                                   robust=robust)


def SmootherTracker(rig, method="isam2", *, sigma_px=0.5, model=GRAVITY, estimate_drag=False, lag_s=0.3,  # noqa: N802
                    robust=None):
    sensor = PixelModel(rig, sigma_px)
    motion = Motion(model, ParamLayout(drag=estimate_drag))
    return Tracker(sensor, motion, online_smoother.SmootherBackend(method, sensor, motion, lag_s=lag_s, robust=robust))


def drag_dynamics_factor(k0, k1, dt_s, model, q, estimate_drag):
    return factor_graph.dynamics_factors(k0, k1, dt_s, model, ParamLayout(drag=estimate_drag), q)[0]


def _states(x0: np.ndarray, t_s: np.ndarray, model: BallisticModel = GRAVITY) -> np.ndarray:
    """True states (N, 6) at the frame times, from x0 at t = 0."""
    return np.array([model.propagate(x0, float(t)) for t in t_s])


def _track(rig, x0, t_s=T20, sigma_px=0.0, rng=None, model=GRAVITY):
    uv = rig.project(_states(x0, t_s, model)[:, :3])
    if sigma_px:
        uv = uv + rng.normal(0.0, sigma_px, uv.shape)
    return estim.StereoTrack(t_s, uv)


def _random_throw(rng, rig) -> np.ndarray:
    """A throw near the thesis's that stays inside both images for all 20 frames."""
    for _ in range(1000):
        speed = 7.5 + rng.uniform(-0.3, 0.3)
        th, ph = np.deg2rad(30 + rng.uniform(-3, 3)), np.arctan(4.0) + np.deg2rad(rng.uniform(-3, 3))
        v0 = speed * np.array([-np.cos(th) * np.sin(ph), -np.cos(th) * np.cos(ph), np.sin(th)])
        x0 = np.concatenate([rng.normal(0.0, 0.03, 3) + [0, 0, 1], v0])
        uv = rig.project(_states(x0, T20)[:, :3])
        if all(cam.in_image(uv[:, i], margin_px=3).all() for i, cam in enumerate(rig.cameras)):
            return x0
    raise AssertionError("no random throw stays inside both images: check the rig")


def _crossing_error(est, x_true_0, model=GRAVITY) -> float:
    ref = estim.ballistic.crossing.crossing_of_state(model, 0.0, x_true_0, np.zeros((6, 6)), PLANE)
    return float(np.linalg.norm(est.crossing(PLANE).p_world - ref.p_world))


def _run_tracker(rig, track, method, **kw):
    tr = SmootherTracker(rig, method, **kw)
    out = [tr.update(t, uv) for t, uv in zip(track.t_s, track.uv_px)]
    return tr, out


# ---------------------------------------------------------------------- native factors vs estim
def test_native_cameras_match_estim_projection_and_residual_sign(rig, distorted_rig):
    """TriangulationFactor residual = project(P) - measured [px], the same h(x) as Camera.project."""
    p = thesis_throw(T20)
    noise = gtsam.noiseModel.Isotropic.Sigma(2, 0.5)
    for cam in (*rig.cameras, distorted_rig.cam_b):          # pinhole, pinhole, Cal3DS2 (k3 = 0)
        gcam = gtsam_camera(cam)
        assert not gcam.undistort
        uv = cam.project(p)
        for i in (0, 7, 19):
            np.testing.assert_allclose(gcam.camera.project(p[i]), uv[i], atol=1e-9)
            measured = uv[i] + np.array([0.3, -0.2])
            factor = gcam.factor_type(gcam.camera, measured, noise, P(0))
            values = gtsam.Values()
            values.insertPoint3(P(0), p[i])
            np.testing.assert_allclose(factor.unwhitenedError(values), uv[i] - measured, atol=1e-9)
    assert isinstance(gtsam_camera(distorted_rig.cam_b).camera, gtsam.PinholeCameraCal3DS2)


def test_k3_fallback_undistorts_and_maps_the_noise(distorted_rig):
    cam = distorted_rig.cam_a                        # k3 = -0.01: Cal3DS2 cannot hold it
    gcam = gtsam_camera(cam)
    assert gcam.undistort and isinstance(gcam.camera, gtsam.PinholeCameraCal3_S2)
    p = thesis_throw(T20)[12]
    uv_d = cam.project(p)
    uv_u, cov = _undistorted_measurement(cam, uv_d, 0.5)
    np.testing.assert_allclose(gcam.camera.project(p), uv_u, atol=1e-8)
    # first-order covariance of the undistorted pixel against finite differences of undistort_px
    h = 1e-4
    J = np.column_stack([(cam.undistort_px(uv_d + h * e) - cam.undistort_px(uv_d - h * e)) / (2 * h)
                         for e in np.eye(2)])
    np.testing.assert_allclose(cov, 0.25 * J @ J.T, rtol=1e-6)


def _pv_values(x0, x1, keys=(0, 1)):
    values = gtsam.Values()
    for k, x in zip(keys, (x0, x1)):
        values.insertPoint3(P(k), x[:3])
        values.insert(V(k), x[3:6])
    return values


def test_gravity_dynamics_factors_are_the_exact_whitened_q():
    """Between + conditional factors: zero on the model, and 1/2 r^T Q^-1 r for any perturbation."""
    dt, q = 0.03, 0.7
    factors = gravity_dynamics_factors(0, 1, dt, G, q)
    graph = gtsam.NonlinearFactorGraph()
    for f in factors:
        graph.add(f)
    x1 = GRAVITY.propagate(X0, dt)
    assert graph.error(_pv_values(X0, x1)) == pytest.approx(0.0, abs=1e-20)
    Q_inv = np.linalg.inv(process_noise(dt, q))
    rng = np.random.default_rng(3)
    for _ in range(5):
        d0, d1 = rng.normal(0, 1e-3, 6), rng.normal(0, 1e-3, 6)
        r = (x1 + d1) - GRAVITY.propagate(X0 + d0, dt)
        assert graph.error(_pv_values(X0 + d0, x1 + d1)) == pytest.approx(0.5 * r @ Q_inv @ r, rel=1e-9)


def test_linear_container_without_zero_point_is_silently_wrong():
    """The pitfall of docs/libraries.md (GTSAM), pinned: no linearisation point -> error 0 at any values."""
    dt, i3 = 0.03, np.eye(3)
    ours = gravity_dynamics_factors(0, 1, dt, G, 1.0)[0]
    conditional = gtsam.GaussianConditional([(P(1), i3), (P(0), -i3), (V(0), -dt / 2 * i3), (V(1), -dt / 2 * i3)], 1,
                                            np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 1e-3))
    bare = gtsam.LinearContainerFactor(gtsam.JacobianFactor(conditional))
    wrong = _pv_values(X0, X0 + 0.1)
    assert ours.error(wrong) > 1.0
    assert bare.error(wrong) == 0.0


@pytest.mark.parametrize("estimate_drag", [False, True])
def test_drag_factor_jacobians_match_finite_differences(estimate_drag):
    dt, k = 0.03, 0.0204
    model = BallisticModel(G, k)
    factor = drag_dynamics_factor(0, 1, dt, model, 1e-3, estimate_drag)
    x0 = X0.copy()
    x1 = model.propagate(x0, dt) + 1e-3

    def values_of(z):
        v = _pv_values(z[:6], z[6:12])
        if estimate_drag:
            v.insert(K(0), z[12])
        return v

    z = np.concatenate([x0, x1] + ([[k]] if estimate_drag else []))
    lin = factor.linearize(values_of(z))
    A, b = lin.jacobian()            # whitened, columns in key order p0 v0 p1 v1 (k)
    h = 1e-6
    num = []
    for i in range(z.size):
        e = np.zeros(z.size)
        e[i] = h
        num.append((factor.whitenedError(values_of(z + e)) - factor.whitenedError(values_of(z - e))) / (2 * h))
    np.testing.assert_allclose(A, np.column_stack(num), rtol=1e-6, atol=1e-6 * np.abs(A).max())
    np.testing.assert_allclose(-b, factor.whitenedError(values_of(z)), rtol=1e-10)


# ---------------------------------------------------------------------- online factors over X(k) = [p; v]
def _x_values(xs, extra=None):
    values = gtsam.Values()
    for k, x in enumerate(xs):
        values.insert(X(k), np.asarray(x[:6], dtype=float))
    if extra is not None:
        values.insert(K(0), float(extra))
    return values


def test_online_gravity_step_is_the_exact_whitened_q(rig):
    dt, q = 0.03, 0.7
    factors = online_factors.StateFactors(PixelModel(rig, 0.5), GRAVITY, ParamLayout(), q, None)
    f = factors.dynamics(0, 1, dt)
    x1 = GRAVITY.propagate(X0, dt)
    assert f.error(_x_values([X0, x1])) == pytest.approx(0.0, abs=1e-20)
    Q_inv = np.linalg.inv(process_noise(dt, q))
    rng = np.random.default_rng(4)
    for _ in range(5):
        d0, d1 = rng.normal(0, 1e-3, 6), rng.normal(0, 1e-3, 6)
        r = (x1 + d1) - GRAVITY.propagate(X0 + d0, dt)
        assert f.error(_x_values([X0 + d0, x1 + d1])) == pytest.approx(0.5 * r @ Q_inv @ r, rel=1e-9)


@pytest.mark.parametrize("estimate_drag", [False, True])
def test_online_drag_step_jacobians_match_finite_differences(rig, estimate_drag):
    dt, k = 0.03, 0.0204
    model = BallisticModel(G, k)
    f = online_factors.StateFactors(PixelModel(rig, 0.5), model, ParamLayout(drag=estimate_drag), 1e-3,
                                  None).dynamics(0, 1, dt)
    x1 = model.propagate(X0, dt) + 1e-3

    def values_of(z):
        return _x_values([z[:6], z[6:12]], z[12] if estimate_drag else None)

    z = np.concatenate([X0, x1] + ([[k]] if estimate_drag else []))
    A, b = f.linearize(values_of(z)).jacobian()        # whitened, columns x0 x1 (k)
    h = 1e-6
    num = [(f.whitenedError(values_of(z + h * e)) - f.whitenedError(values_of(z - h * e))) / (2 * h)
           for e in np.eye(z.size)]
    np.testing.assert_allclose(A, np.column_stack(num), rtol=1e-6, atol=1e-6 * np.abs(A).max())
    np.testing.assert_allclose(-b, f.whitenedError(values_of(z)), rtol=1e-10)
    # the same residual as the batch graphs' single-step factor over (P, V)
    single = drag_dynamics_factor(0, 1, dt, model, 1e-3, estimate_drag)
    pv = _pv_values(z[:6], z[6:12])
    if estimate_drag:
        pv.insert(K(0), z[12])
    assert f.error(values_of(z)) == pytest.approx(single.error(pv), rel=1e-12)


@pytest.mark.parametrize("cams", [(0,), (0, 1)])
def test_online_measurement_is_the_frame_linearised_at_the_prediction(rig, cams):
    """Hessian H^T R^-1 H on the position, nothing on the velocity; gradient -H^T R^-1 (z - h(p^-))."""
    sensor = PixelModel(rig, 0.5)
    x_pred = _states(X0, T20)[7]
    uv = rig.project(x_pred[:3] + np.array([2e-3, -1e-3, 3e-3])).reshape(2, 2)
    uv[[c for c in range(2) if c not in cams]] = np.nan
    frame = estim.ballistic.sensors.Frame(0.21, uv)
    rows = sensor.rows(frame)
    f = online_factors.StateFactors(sensor, GRAVITY, ParamLayout(), 1e-8, None).measurement(0, frame, rows, x_pred)
    H = sensor.jacobian(x_pred[:3])[rows]
    y = sensor.flat(frame)[rows] - sensor.h(x_pred[:3])[rows]
    A, b = f.linearize(_x_values([x_pred])).jacobian()        # whitened: |A dx - b|^2
    info, grad = A.T @ A, A.T @ b
    expected = np.zeros((6, 6))
    expected[:3, :3] = H.T @ H / 0.25
    np.testing.assert_allclose(info, expected, rtol=1e-10, atol=1e-12 * np.abs(expected).max())
    np.testing.assert_allclose(grad[:3], H.T @ y / 0.25, rtol=1e-9)
    np.testing.assert_allclose(grad[3:], 0.0, atol=1e-12)
    if len(cams) == 1:                                # two rows: the error is the whitened innovation
        assert 2 * f.error(_x_values([x_pred])) == pytest.approx(y @ y / 0.25, rel=1e-9)


# ---------------------------------------------------------------------- exactness
@pytest.mark.parametrize("method", ["batch", "isam2", "fixed_lag"])
def test_noise_free_thesis_throw_is_recovered(rig, method):
    track = _track(rig, X0)
    truth = _states(X0, T20)[-1]
    if method == "batch":
        est = estimate_gtsam(rig, track, model=GRAVITY)
        assert est.method == "gtsam" and est.info["iterations"] >= 1
        assert est.info["final_error"] <= est.info["initial_error"]
    else:
        est = _run_tracker(rig, track, method, model=GRAVITY)[1][-1]
        assert est.method == method
    assert est.t_s == pytest.approx(T20[-1]) and est.t_first_s == 0.0 and est.n_frames == 20
    np.testing.assert_allclose(est.mean, truth, atol=1e-6)
    assert _crossing_error(est, X0) < 1e-6
    np.testing.assert_allclose(est.crossing(PLANE).p_world, [-3.0, -0.75, 1.672], atol=2e-3)  # docs/sources.md


def test_noise_free_distorted_rig_is_recovered(distorted_rig):
    """Cal3DS2 for camera b, the undistorted k3 fallback for camera a."""
    est = estimate_gtsam(distorted_rig, _track(distorted_rig, X0), model=GRAVITY)
    np.testing.assert_allclose(est.mean, _states(X0, T20)[-1], atol=1e-6)


# ---------------------------------------------------------------------- independent dense solves
def _dense_hard_solve(rig, track, sigma_px, t_ref):
    """Gauss-Newton over the 6 parameters (p, v) at t_ref with exact gravity dynamics (q = 0)."""
    tau = track.t_s - t_ref
    z = track.uv_px.reshape(-1, 4)
    x = _states(X0, [t_ref])[0] + 0.01
    for _ in range(20):
        pts = x[:3] + np.outer(tau, x[3:]) - np.outer(0.5 * G * tau**2, [0, 0, 1])
        r = (rig.project(pts).reshape(-1, 4) - z).ravel() / sigma_px
        Jp = rig.project_jacobian(pts) / sigma_px                       # (N, 4, 3)
        J = np.concatenate([Jp, Jp * tau[:, None, None]], axis=2).reshape(-1, 6)
        step = np.linalg.lstsq(J, -r, rcond=None)[0]
        x = x + step
        if np.abs(step).max() < 1e-14:
            break
    return x, np.linalg.inv(J.T @ J)


def _dense_smoother(rig, track, sigma_px, q):
    """Gauss-Newton over all 6N states with pixel rows and dense Q^-1 dynamics (independent of gtsam)."""
    t = track.t_s
    n = t.size
    z = track.uv_px.reshape(-1, 4)
    X = _states(X0, t) + 1e-3
    F = np.eye(6)
    for _ in range(20):
        rows, res = [], []
        J = rig.project_jacobian(X[:, :3]) / sigma_px
        rr = (rig.project(X[:, :3]).reshape(-1, 4) - z) / sigma_px
        for k in range(n):
            A = np.zeros((4, 6 * n))
            A[:, 6 * k:6 * k + 3] = J[k]
            rows.append(A)
            res.append(rr[k])
        for k in range(n - 1):
            dt = t[k + 1] - t[k]
            F[:3, 3:] = dt * np.eye(3)
            W = np.linalg.cholesky(np.linalg.inv(process_noise(dt, q))).T      # W^T W = Q^-1
            A = np.zeros((6, 6 * n))
            A[:, 6 * k:6 * k + 6] = -W @ F
            A[:, 6 * k + 6:6 * k + 12] = W
            rows.append(A)
            res.append(W @ (X[k + 1] - GRAVITY.propagate(X[k], dt)))
        A, r = np.vstack(rows), np.concatenate(res)
        step = np.linalg.lstsq(A, -r, rcond=None)[0].reshape(n, 6)
        X = X + step
        if np.abs(step).max() < 1e-13:
            break
    cov = np.linalg.inv(A.T @ A)[-6:, -6:]
    return X[-1], cov


def test_q0_agrees_with_dense_hard_constraint_solve_and_floor_is_negligible(rig):
    """q = 0 (floor 1e-8 m^2/s^3) against the exact 6-parameter least squares from pixels, noisy data."""
    rng = np.random.default_rng(11)
    track = _track(rig, X0, sigma_px=0.5, rng=rng)
    est = estimate_gtsam(rig, track, model=GRAVITY)
    x_ref, cov_ref = _dense_hard_solve(rig, track, 0.5, T20[-1])
    np.testing.assert_allclose(est.mean[:3], x_ref[:3], atol=1e-6)
    np.testing.assert_allclose(est.mean[3:], x_ref[3:], atol=1e-5)
    np.testing.assert_allclose(est.cov, cov_ref, rtol=2e-3, atol=1e-12)
    ref = estim.ballistic.estimate.BallisticEstimate("dense", T20[-1], x_ref, cov_ref, GRAVITY)
    d_cross = np.linalg.norm(est.crossing(PLANE).p_world - ref.crossing(PLANE).p_world)
    assert d_cross < 1e-5, f"the q floor {Q_FLOOR_M2PS3} moved the crossing by {d_cross * 1e3:.2e} mm"


def _gravity_start_inputs(rig, track, sigma_px=0.5):
    sensor = PixelModel(rig, sigma_px)
    frames = [f for f in sensor.frames(track) if sensor.rows(f).any()]
    rows = [sensor.rows(f) for f in frames]
    start, _ = smoother.initial_trajectory(sensor, frames, GRAVITY, ParamLayout(), None, OutlierPolicy())
    return sensor, frames, rows, start


def test_warm_start_is_the_hard_dynamics_optimum(rig):
    """From the consensus start (3 frames, centimetres off at the far end) to the 6-parameter
    least squares of every pixel, as the independent dense solve finds it."""
    track = _track(rig, X0, sigma_px=0.5, rng=np.random.default_rng(11))
    sensor, frames, rows, start = _gravity_start_inputs(rig, track)
    x = warm_start.gravity_start(sensor, frames, rows, GRAVITY, start, 0.9999)
    x_ref, _ = _dense_hard_solve(rig, track, 0.5, start.t_ref_s)
    np.testing.assert_allclose(x[:3], x_ref[:3], atol=1e-8)
    np.testing.assert_allclose(x[3:], x_ref[3:], atol=1e-7)
    assert np.abs(start.x - x_ref).max() > 1e-3                  # the consensus start was far off


def test_warm_start_keeps_the_consensus_start_when_they_disagree(rig):
    track = _track(rig, X0, sigma_px=0.5, rng=np.random.default_rng(11))
    sensor, frames, rows, start = _gravity_start_inputs(rig, track)
    overconfident = dataclasses.replace(start, P=1e-14 * np.eye(6))   # the refinement leaves its gate
    assert warm_start.gravity_start(sensor, frames, rows, GRAVITY, overconfident, 0.9999) is overconfident.x
    uv = track.uv_px.copy()
    uv[12:, 0] = [5.0, 5.0]                                      # camera a sees another object from frame 12
    sensor, frames, rows, start = _gravity_start_inputs(rig, estim.StereoTrack(T20, uv))
    assert warm_start.gravity_start(sensor, frames, rows, GRAVITY, start, 0.9999) is start.x
    uv = track.uv_px.copy()
    uv[15, 1] += [6.0, -4.0]                                     # one detection 7 px (14 sigma) off, late
    sensor, frames, rows, start = _gravity_start_inputs(rig, estim.StereoTrack(T20, uv))
    assert warm_start.gravity_start(sensor, frames, rows, GRAVITY, start, 0.9999) is start.x


def test_warm_start_on_a_long_clean_track_is_not_refused_by_chance(rig):
    """2,000 frames 0.3 ms apart: the consensus of the first three is metres per second off, and
    of 4,000 clean observations some pass a single observation's 99.99 % gate by chance; the
    warm start still converges and the track-wise gate keeps it."""
    t = np.linspace(0.0, 0.57, 2000)
    track = _track(rig, X0, t_s=t, sigma_px=0.5, rng=np.random.default_rng(4))   # a seed with such an observation
    sensor, frames, rows, start = _gravity_start_inputs(rig, track)
    x = warm_start.gravity_start(sensor, frames, rows, GRAVITY, start, 0.9999)
    assert x is not start.x and np.abs(x[3:] - start.x[3:]).max() > 0.3
    tau = t - start.t_ref_s
    p = x[:3] + np.outer(tau, x[3:]) - np.outer(0.5 * G * tau**2, [0, 0, 1])
    d2 = ((rig.project(p) - track.uv_px) ** 2).sum(axis=2) / 0.25
    assert d2.max() > chi2.ppf(0.9999, 2)                        # one observation's own gate would refuse it
    assert estimate_gtsam(rig, track).info["iterations"] <= 2


def test_a_late_outlier_leaves_the_robust_batch_as_it_was(rig, monkeypatch):
    """With an outlier the consensus did not see, the batch starts from the consensus start, so a
    Cauchy kernel (more than one minimum) begins where it began before the warm start existed."""
    rng = np.random.default_rng(12)
    track = _track(rig, X0, sigma_px=0.5, rng=rng)
    uv = track.uv_px.copy()
    uv[15, 1] += [6.0, -4.0]
    track = estim.StereoTrack(T20, uv)
    warm = estimate_gtsam(rig, track, robust="cauchy")
    monkeypatch.setattr(smoother, "gravity_start", lambda sensor, frames, rows, model, start, gate_probability: start.x)
    cold = estimate_gtsam(rig, track, robust="cauchy")
    np.testing.assert_array_equal(warm.mean, cold.mean)
    assert warm.info["outliers_rejected"] == cold.info["outliers_rejected"] == 1


@pytest.mark.parametrize("seed", range(4))
def test_warm_started_batch_takes_one_step_to_the_same_optimum(rig, monkeypatch, seed):
    """With the warm start GN stops after one step; from the bare consensus start it takes three
    or more; both reach the optimum to 1e-8 m."""
    rng = np.random.default_rng(40 + seed)
    track = _track(rig, _random_throw(rng, rig), sigma_px=0.5, rng=rng)
    warm = estimate_gtsam(rig, track)
    monkeypatch.setattr(smoother, "gravity_start", lambda sensor, frames, rows, model, start, gate_probability: start.x)
    cold = estimate_gtsam(rig, track)
    assert warm.info["iterations"] == 1 and cold.info["iterations"] >= 3
    np.testing.assert_allclose(warm.mean[:3], cold.mean[:3], atol=1e-8)
    np.testing.assert_allclose(warm.mean[3:], cold.mean[3:], atol=1e-7)
    np.testing.assert_allclose(warm.cov, cold.cov, rtol=1e-5, atol=1e-15)


def test_process_noise_agrees_with_dense_smoother(rig):
    """The Q whitening (Between + conditional) against a dense Gauss-Newton with Q^-1 (q = 0.5 m^2/s^3)."""
    rng = np.random.default_rng(12)
    track = _track(rig, X0, sigma_px=0.5, rng=rng)
    q = 0.5
    est = estimate_gtsam(rig, track, model=GRAVITY, process_noise_q=q)
    x_ref, cov_ref = _dense_smoother(rig, track, 0.5, q + Q_FLOOR_M2PS3)
    np.testing.assert_allclose(est.mean, x_ref, atol=1e-7)
    np.testing.assert_allclose(est.cov, cov_ref, rtol=1e-5, atol=1e-14)


# ---------------------------------------------------------------------- statistics
def _nees(est, truth):
    e = est.mean - truth
    return float(e @ np.linalg.solve(est.cov, e))


def _chi2_band(n, dof=6):
    return chi2.ppf([0.025, 0.975], dof * n) / n


def test_monte_carlo_nees_batch(rig):
    rng = np.random.default_rng(2024)
    n = 150
    nees = []
    for _ in range(n):
        x0 = _random_throw(rng, rig)
        est = estimate_gtsam(rig, _track(rig, x0, sigma_px=0.5, rng=rng), model=GRAVITY)
        nees.append(_nees(est, _states(x0, T20)[-1]))
    lo, hi = _chi2_band(n)
    assert lo < np.mean(nees) < hi, f"average NEES {np.mean(nees):.3f} outside [{lo:.3f}, {hi:.3f}]"


@pytest.mark.parametrize("method", ["isam2", "fixed_lag"])
def test_monte_carlo_nees_online(rig, method):
    rng = np.random.default_rng(7 if method == "isam2" else 8)
    n = 100
    nees = []
    for _ in range(n):
        x0 = _random_throw(rng, rig)
        est = _run_tracker(rig, _track(rig, x0, sigma_px=0.5, rng=rng), method, model=GRAVITY)[1][-1]
        nees.append(_nees(est, _states(x0, T20)[-1]))
    lo, hi = _chi2_band(n)
    assert lo < np.mean(nees) < hi, f"{method}: average NEES {np.mean(nees):.3f} outside [{lo:.3f}, {hi:.3f}]"


def test_outliers_need_a_robust_kernel(rig):
    """10 % of the detections moved by 25 px: Huber and Cauchy stay near the clean error, L2 does not."""
    rng = np.random.default_rng(5)
    errors = {"clean": [], None: [], "huber": [], "cauchy": []}
    for _ in range(20):
        x0 = _random_throw(rng, rig)
        clean = _track(rig, x0, sigma_px=0.5, rng=rng)
        uv = np.array(clean.uv_px)
        hit = rng.random((20, 2)) < 0.10
        angle = rng.uniform(0, 2 * np.pi, (20, 2))
        uv[hit] += 25.0 * np.stack([np.cos(angle), np.sin(angle)], axis=-1)[hit]
        dirty = estim.StereoTrack(T20, uv)
        errors["clean"].append(_crossing_error(estimate_gtsam(rig, clean, model=GRAVITY), x0))
        for robust in (None, "huber", "cauchy"):
            errors[robust].append(_crossing_error(estimate_gtsam(rig, dirty, model=GRAVITY, robust=robust), x0))
    rms = {key: float(np.sqrt(np.mean(np.square(v)))) for key, v in errors.items()}
    assert rms["huber"] < 1.6 * rms["clean"], rms
    assert rms["cauchy"] < 1.3 * rms["clean"], rms
    assert rms[None] > 2.5 * max(rms["huber"], rms["cauchy"]), rms


@pytest.mark.parametrize("method", ["batch", "isam2", "fixed_lag"])
def test_thirty_percent_dropouts(rig, method):
    rng = np.random.default_rng(9)
    nees = []
    for _ in range(30):
        x0 = _random_throw(rng, rig)
        uv = np.array(_track(rig, x0, sigma_px=0.5, rng=rng).uv_px)
        uv[rng.random((20, 2)) < 0.30] = np.nan
        track = estim.StereoTrack(T20, uv)
        used = np.flatnonzero(track.detected.any(axis=1))
        if method == "batch":
            est = estimate_gtsam(rig, track, model=GRAVITY)
        else:
            est = _run_tracker(rig, track, method, model=GRAVITY)[1][-1]
        assert est.t_s == pytest.approx(T20[used[-1]])
        # batch uses every frame; a tracker only those from its consensus start on
        assert est.n_frames == used.size if method == "batch" else est.n_frames <= used.size
        nees.append(_nees(est, _states(x0, [est.t_s])[0]))
    assert np.mean(nees) < _chi2_band(30)[1] * 1.2


# ---------------------------------------------------------------------- drag
def test_drag_aware_smoothing_beats_drag_blind(rig):
    k_true = 0.0204
    drag = BallisticModel(G, k_true)
    rng = np.random.default_rng(21)
    track = _track(rig, X0, sigma_px=0.5, rng=rng, model=drag)
    blind = estimate_gtsam(rig, track, model=GRAVITY)
    known = estimate_gtsam(rig, track, model=drag)
    fitted = estimate_gtsam(rig, track, model=GRAVITY, estimate_drag=True)
    e_blind, e_known, e_fit = (_crossing_error(e, X0, drag) for e in (blind, known, fitted))
    assert e_blind > 0.01, e_blind                         # centimetres off
    assert e_known < 0.2 * e_blind and e_fit < 0.3 * e_blind, (e_blind, e_known, e_fit)
    assert fitted.drag_k_per_m == pytest.approx(k_true, abs=4 * np.sqrt(fitted.cov_full[6, 6]))
    assert fitted.cov_full.shape == (7, 7) and known.drag_k_per_m is None
    np.testing.assert_allclose(fitted.cov_full[:6, :6], fitted.cov)


def test_drag_online_tracker_estimates_k(rig):
    k_true = 0.0204
    drag = BallisticModel(G, k_true)
    track = _track(rig, X0, sigma_px=0.5, rng=np.random.default_rng(22), model=drag)
    for method in ("isam2", "fixed_lag"):
        est = _run_tracker(rig, track, method, model=GRAVITY, estimate_drag=True)[1][-1]
        assert est.drag_k_per_m == pytest.approx(k_true, abs=4 * np.sqrt(est.cov_full[6, 6]))
        assert _crossing_error(est, X0, drag) < 0.01


# ---------------------------------------------------------------------- online = batch, causality
def test_isam2_after_last_frame_equals_batch(rig):
    """Online = batch on the frames so far: each frame is linearised at its prediction (the older
    ones again after 6, 9, 14, 20 frames), and `refine` relinearises all of them."""
    track = _track(rig, X0, sigma_px=0.5, rng=np.random.default_rng(31))
    tracker, out = _run_tracker(rig, track, "isam2", model=GRAVITY)
    batch = {n: estimate_gtsam(rig, estim.StereoTrack(T20[:n], track.uv_px[:n]), model=GRAVITY) for n in (17, 19, 20)}
    assert 20 in online_smoother.REFINE_AT_FRAMES and not {17, 18, 19} & online_smoother.REFINE_AT_FRAMES
    for n, atol_p, atol_v in ((20, 2e-6, 5e-6), (17, 3e-5, 6e-5)):   # refined at it; 3 frames after
        np.testing.assert_allclose(out[n - 1].mean[:3], batch[n].mean[:3], atol=atol_p)
        np.testing.assert_allclose(out[n - 1].mean[3:], batch[n].mean[3:], atol=atol_v)
        assert np.abs(out[n - 1].mean[:3] - batch[n].mean[:3]).max() < 0.01 * np.sqrt(batch[n].cov[0, 0])
    tracker = SmootherTracker(rig, "isam2", model=GRAVITY)
    for t, uv in zip(track.t_s[:19], track.uv_px[:19]):
        est = tracker.update(t, uv)
    assert np.abs(est.mean[:3] - batch[19].mean[:3]).max() > 1e-7          # not yet on the optimum
    refined = tracker.refine(2)
    np.testing.assert_allclose(refined.mean[:3], batch[19].mean[:3], atol=2e-6)
    np.testing.assert_allclose(refined.mean[3:], batch[19].mean[3:], atol=5e-6)
    np.testing.assert_allclose(refined.cov, batch[19].cov, rtol=1e-4, atol=1e-11)


def test_trackers_are_causal_and_wait_for_two_stereo_frames(rig):
    rng = np.random.default_rng(41)
    a = np.array(_track(rig, X0, sigma_px=0.5, rng=rng).uv_px)
    b = a.copy()
    b[10:] += rng.normal(0.0, 3.0, b[10:].shape)              # different future
    a[0, 1] = np.nan                                          # frame 0: camera a only
    b[0, 1] = np.nan
    for method in ("isam2", "fixed_lag"):
        ta, tb = SmootherTracker(rig, method, model=GRAVITY), SmootherTracker(rig, method, model=GRAVITY)
        for i in range(20):
            ea, eb = ta.update(T20[i], a[i]), tb.update(T20[i], b[i])
            if i < 3:
                # frame 0 is one camera (no 3-D point): the consensus needs frames 1, 2, 3
                assert ea is None and eb is None and ta.estimate is None
                continue
            if i < 10:
                np.testing.assert_array_equal(ea.mean, eb.mean)
                np.testing.assert_array_equal(ea.cov, eb.cov)
            assert ea.t_s == T20[i] and ea.t_first_s == T20[1]
        assert not np.allclose(ta.estimate.mean, tb.estimate.mean)
        # a frame without any detection changes nothing
        before = ta.estimate
        assert ta.update(0.6, np.full((2, 2), np.nan)) is before


# ---------------------------------------------------------------------- bad input
def test_bad_input_is_rejected(rig):
    track = _track(rig, X0)
    with pytest.raises(InvalidInputError, match="sigma_px"):
        estimate_gtsam(rig, track, sigma_px=0.0)
    with pytest.raises(InvalidInputError, match="robust"):
        estimate_gtsam(rig, track, robust="tukey")
    with pytest.raises(InvalidInputError, match="process_noise_q"):
        estimate_gtsam(rig, track, process_noise_q=-1.0)
    with pytest.raises(InvalidInputError, match="track must be"):
        estimate_gtsam(rig, track.uv_px)
    with pytest.raises(InvalidInputError, match="rig must be"):
        estimate_gtsam(rig.cam_a, track)
    with pytest.raises(InvalidInputError, match="backend must be"):
        SmootherTracker(rig, "kf")
    with pytest.raises(InvalidInputError, match="lag_s"):
        SmootherTracker(rig, "fixed_lag", lag_s=0.0)
    with pytest.raises(InvalidInputError, match="sigma_px"):
        SmootherTracker(rig, sigma_px=-1.0)
    tr = SmootherTracker(rig)
    with pytest.raises(InvalidInputError, match=r"uv_px must have shape \(2, 2\)"):
        tr.update(0.0, np.zeros(4))
    tr.update(0.0, track.uv_px[0])
    with pytest.raises(InvalidInputError, match="t_s must increase"):
        tr.update(0.0, track.uv_px[1])


def test_too_few_stereo_frames(rig):
    uv = np.full((20, 2, 2), np.nan)
    with pytest.raises(estim.InsufficientDataError, match="track has 0 frame\\(s\\) with a 3-D point.*the "
                                                         "gtsam needs at least 3"):
        estimate_gtsam(rig, estim.StereoTrack(T20, uv))


def test_one_stereo_frame_and_one_camera_after_it_start_from_pixels(rig):
    """Camera b sees only the first frame: too few 3-D points for the consensus, but with gravity
    camera a's 20 frames (and b's one) determine the flight, so the start comes from pixels."""
    uv = np.array(_track(rig, X0).uv_px)
    uv[1:, 1] = np.nan
    est = estimate_gtsam(rig, estim.StereoTrack(T20, uv))
    truth = estim.BallisticModel().propagate(X0, T20[-1] - T20[0])
    err = est.mean[:3] - truth[:3]
    assert err @ np.linalg.solve(est.cov[:3, :3], err) < 16.3       # chi-square 3 dof, 99.9 %


def test_gravity_chunk_factor_is_the_sum_of_single_steps():
    dts = np.array([0.03, 0.03, 0.02, 0.035, 0.03])
    q = 1e-3
    rng = np.random.default_rng(5)
    values = gtsam.Values()
    xs = [X0]
    for dt in dts:
        xs.append(GRAVITY.propagate(xs[-1], dt) + rng.normal(0, 1e-3, 6))
    for k, xk in enumerate(xs):
        factor_graph.insert_state(values, k, xk)
    singles = [f for k, dt in enumerate(dts) for f in gravity_dynamics_factors(k, k + 1, dt, G, q)]
    chunks = factor_graph.batch_dynamics_factors(dts, GRAVITY, ParamLayout(), q, chunk=3)
    assert len(chunks) == 2
    Q_inv = [np.linalg.inv(process_noise(dt, q)) for dt in dts]
    expected = sum(0.5 * r @ Qi @ r for r, Qi in ((xs[k + 1] - GRAVITY.propagate(xs[k], dt), Q_inv[k])
                                                   for k, dt in enumerate(dts)))
    assert sum(f.error(values) for f in chunks) == pytest.approx(expected, rel=1e-9)
    assert sum(f.error(values) for f in singles) == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("layout", [ParamLayout(), ParamLayout(True), ParamLayout(True, True)])
def test_chunked_dynamics_factor_is_the_sum_of_single_steps(layout):
    """The vectorised batch factor has the error and the (whitened) Jacobian of its M single-step factors."""
    model = BallisticModel(G, 0.0204, magnus_k=1.2e-3, spin_radps=(-150.0, 40.0, 0.0))
    dts = np.array([0.03, 0.03, 0.02, 0.035])
    q = 1e-3
    rng = np.random.default_rng(3)
    values = gtsam.Values()
    x = np.concatenate([X0, ([0.025] if layout.drag else []) + ([-160.0, 30.0, 5.0] if layout.spin else [])])
    factor_graph.insert_parameters(values, x, layout)
    xs = [x]
    for dt in dts:
        xs.append(model.propagate_state(xs[-1], dt, layout) + np.r_[rng.normal(0, 1e-3, 6), np.zeros(layout.dim - 6)])
    for k, xk in enumerate(xs):
        factor_graph.insert_state(values, k, xk)
    chunk = factor_graph.chunked_dynamics_factor(0, dts, model, layout, q)
    singles = [f for k, dt in enumerate(dts) for f in factor_graph.dynamics_factors(k, k + 1, dt, model, layout, q)]
    if not (model.is_linear and layout.dim == 6):
        assert chunk.error(values) == pytest.approx(sum(f.error(values) for f in singles), rel=1e-9)
        g1 = gtsam.NonlinearFactorGraph()
        g1.add(chunk)
        g2 = gtsam.NonlinearFactorGraph()
        for f in singles:
            g2.add(f)
        H1 = g1.linearize(values).hessian()[0]
        H2 = g2.linearize(values).hessian()[0]
        np.testing.assert_allclose(H1, H2, rtol=1e-7, atol=1e-9 * np.abs(H2).max())


@pytest.mark.parametrize("drag", [False, True])
def test_chunked_spin_factor_jacobian_is_the_derivative_of_its_error(drag):
    """The spin held per frame (through a bounce): the chunk's whitened Jacobian blocks, frame by
    frame and for k, are the central differences of its whitened error."""
    model = BallisticModel(G, 0.0204, magnus_k=1.2e-3, table=estim.Table.level(0.0))
    layout = ParamLayout(drag, True)
    dts = np.array([0.03, 0.02, 0.035, 0.025])
    rng = np.random.default_rng(4)
    x = np.r_[0.0, 0.0, 1.5, 1.0, 4.0, 2.0, [0.025] if drag else [], -160.0, 30.0, 5.0]   # well above the table
    values = gtsam.Values()
    for k in range(len(dts) + 1):
        xk = model.propagate_state(x, float(np.sum(dts[:k])), layout) + np.r_[rng.normal(0, 1e-3, 6),
                                                                               np.zeros(layout.dim - 6)]
        factor_graph.insert_state(values, k, xk)
        values.insert(W(k), xk[layout.spin_slice] + rng.normal(0, 1.0, 3))
    if drag:
        values.insert(K(0), 0.025)
    factor = factor_graph.chunked_spin_dynamics_factor(0, dts, model, layout, 1e-3)
    A = factor.linearize(values).augmentedJacobian()[:, :-1]
    e0 = factor.unwhitenedError(values)
    assert e0.shape == (9 * len(dts),)
    col, eps = 0, 1e-6
    for key in factor.keys():
        dim = 1 if key == K(0) else 3
        for i in range(dim):
            errs = []
            for sign in (1.0, -1.0):
                delta = gtsam.VectorValues()          # a step on this one coordinate, by gtsam's retract
                for other in factor.keys():
                    d = np.zeros(1 if other == K(0) else 3)
                    if other == key:
                        d[i] = sign * eps
                    delta.insert(other, d)
                errs.append(factor.unwhitenedError(values.retract(delta)))
            np.testing.assert_allclose(A[:, col], (errs[0] - errs[1]) / (2 * eps), rtol=1e-5,
                                       atol=1e-6 * np.abs(A).max())
            col += 1
    assert col == A.shape[1]


def test_resumed_batch_is_the_cold_solve(rig):
    """`Resume` keeps the consensus start of the first frames: the solve on more frames is the cold
    one bit for bit (outlier counts included); a resume from another track is ignored."""
    rng = np.random.default_rng(51)
    uv = np.array(_track(rig, X0, sigma_px=0.5, rng=rng).uv_px)
    uv[1, 0] = (5.0, 5.0)                                    # an outlier the consensus refuses
    sensor = PixelModel(rig, 0.5)
    resume = None
    for n in (8, 9, 14, 20):
        track = estim.StereoTrack(T20[:n], uv[:n])
        est, resume = smoother.estimate_gtsam_resumable(sensor, track, model=GRAVITY, resume=resume)
        cold = smoother.estimate_gtsam(sensor, track, model=GRAVITY)
        np.testing.assert_array_equal(est.mean, cold.mean)
        np.testing.assert_array_equal(est.cov, cold.cov)
        assert est.info["outliers_rejected"] == cold.info["outliers_rejected"] >= 1
    other = estim.StereoTrack(T20[2:] + 0.001, uv[2:])
    est, _ = smoother.estimate_gtsam_resumable(sensor, other, model=GRAVITY, resume=resume)
    np.testing.assert_array_equal(est.mean, smoother.estimate_gtsam(sensor, other, model=GRAVITY).mean)
