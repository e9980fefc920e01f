"""Sensor models: h and H against the cameras and finite differences, R, points, gtsam factors;
n-camera and point tracks in the linear-Gaussian limit (batch gtsam = RTS = lsq)."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import P

import estim
from estim.ballistic.backends.gtsam_sensors import SensorFactors
from estim.ballistic.sensors import Frame, PixelModel, PointModel
from tests.conftest import thesis_throw

T = np.arange(20) * 0.03
X0 = np.array([0.0, 0.0, 1.0, -6.30126038, -1.57531509, 3.75])


@pytest.fixture(scope="module")
def rig3(rig) -> estim.Rig:
    """The thesis's two cameras and a third one 5.5 m to the side of the throw, looking at its middle."""
    K4 = np.array([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])
    cam4 = estim.Camera.look_at(K4, (-1.8, -6.0, 1.6), (-1.8, -0.45, 1.4), (320, 240), name="cam4")
    return estim.Rig((rig.cam_a, rig.cam_b, cam4))


@pytest.fixture(scope="module")
def rig3_distorted(rig3) -> estim.Rig:
    d = ((-0.25, 0.08, 0.001, -0.0005, -0.01), (-0.2, 0.05, -0.001, 0.0008, 0.0), (-0.1, 0.02, 0.0, 0.0, 0.0))
    return estim.Rig(tuple(c.with_dist(k) for c, k in zip(rig3.cameras, d)))


def test_third_camera_sees_the_whole_throw(rig3):
    uv = rig3.project(thesis_throw(T))
    assert rig3.cameras[2].in_image(uv[:, 2], margin_px=5).all()


@pytest.mark.parametrize("which", ["rig3", "rig3_distorted"])
def test_pixel_model_h_and_jacobian(which, request):
    rig = request.getfixturevalue(which)
    model = PixelModel(rig, 0.5)
    p = thesis_throw(np.array([0.21]))[0]
    np.testing.assert_allclose(model.h(p), rig.project(p).ravel(), atol=1e-10)
    np.testing.assert_allclose(model.h_batch(p[None])[0], model.h(p), atol=1e-12)
    h = 1e-6
    num = np.column_stack([(model.h(p + h * e) - model.h(p - h * e)) / (2 * h) for e in np.eye(3)])
    np.testing.assert_allclose(model.jacobian(p), num, rtol=1e-6, atol=1e-4)
    assert model.dim == 6 and len(model.groups) == 3
    np.testing.assert_allclose(model.noise_cov(Frame(0.0, rig.project(p)), np.ones(6, bool)), 0.25 * np.eye(6))


@pytest.mark.parametrize("which", ["rig3", "rig3_distorted", "points"])
def test_h_and_jacobian_batch_is_the_per_frame_pair(which, request):
    model = PointModel(0.003) if which == "points" else PixelModel(request.getfixturevalue(which), 0.5)
    p = thesis_throw(T[::4])
    h, H = model.h_and_jacobian_batch(p)
    assert h.shape == (len(p), model.dim) and H.shape == (len(p), model.dim, 3)
    for k, pk in enumerate(p):
        hk, Hk = model.h_and_jacobian(pk)
        np.testing.assert_allclose(h[k], hk, rtol=1e-13, atol=1e-10)
        np.testing.assert_allclose(H[k], Hk, rtol=1e-12, atol=1e-10)


def test_h_and_jacobian_batch_marks_a_point_behind_a_camera(rig3):
    model = PixelModel(rig3, 0.5)
    behind = 2 * rig3.cameras[0].T_world_cam[:3, 3] - thesis_throw(np.array([0.3]))[0]   # mirrored through camera 0
    h, _ = model.h_and_jacobian_batch(np.stack([thesis_throw(np.array([0.3]))[0], behind]))
    assert np.isfinite(h[0]).all() and np.isnan(h[1, :2]).all()


@pytest.mark.parametrize("which", ["rig3", "rig3_distorted"])
def test_point_from_any_two_or_more_cameras(which, request):
    rig = request.getfixturevalue(which)
    model = PixelModel(rig, 0.5)
    p = thesis_throw(np.array([0.3]))[0]
    uv = rig.project(p)
    for seen in ([0, 1], [0, 2], [1, 2], [0, 1, 2]):
        z = np.full_like(uv, np.nan)
        z[seen] = uv[seen]
        pt = model.point(Frame(0.0, z))
        np.testing.assert_allclose(pt.p_world, p, atol=1e-9)
        assert pt.dof == 2 * len(seen) - 3
    z = np.full_like(uv, np.nan)
    z[1] = uv[1]
    assert model.point(Frame(0.0, z)) is None                     # one camera: no point


def test_gtsam_factors_have_the_model_residual(rig3):
    model = PixelModel(rig3, 0.5)
    p = thesis_throw(np.array([0.3]))[0]
    z = rig3.project(p) + np.array([[0.3, -0.2], [0.1, 0.4], [-0.5, 0.2]])
    frame = Frame(0.0, z)
    values = gtsam.Values()
    values.insertPoint3(P(0), p)
    factors = SensorFactors(model, None).factors(P(0), frame, model.rows(frame))
    assert len(factors) == 3
    err = sum(f.error(values) for f in factors)
    r = (z - rig3.project(p)).ravel()
    assert err == pytest.approx(0.5 * r @ r / 0.25, rel=1e-9)


def test_point_model(rig):
    pm = PointModel(0.003)
    p = np.array([0.1, 0.2, 0.3])
    np.testing.assert_allclose(pm.h(p), p)
    np.testing.assert_allclose(pm.jacobian(p), np.eye(3))
    cov = np.diag([1e-6, 4e-6, 9e-6])
    assert np.allclose(pm.noise_cov(Frame(0.0, p, cov), np.ones(3, bool)), cov)
    assert np.allclose(pm.noise_cov(Frame(0.0, p), np.ones(3, bool)), 9e-6 * np.eye(3))
    values = gtsam.Values()
    values.insertPoint3(P(0), p + [0.003, 0.0, 0.0])
    (f,) = SensorFactors(pm, None).factors(P(0), Frame(0.0, p), np.ones(3, bool))
    assert f.error(values) == pytest.approx(0.5, rel=1e-9)
    with pytest.raises(estim.InvalidInputError, match="sigma_m"):
        PointModel(0.0)
    with pytest.raises(estim.InvalidInputError, match="sigma_m"):
        PointModel(True)
    with pytest.raises(estim.InvalidInputError, match="sigma_px is given twice"):
        estim.estimate_ballistic(pm, estim.PointTrack(T, thesis_throw(T)), "kf", sigma_px=0.5)


def _pixel_track(rig, sigma, rng):
    p = np.array([estim.BallisticModel().propagate(X0, t)[:3] for t in T])
    uv = rig.project(p)
    return estim.PixelTrack(T, uv + rng.normal(scale=sigma, size=uv.shape))


def test_linear_gaussian_limit_with_three_cameras(rig3):
    """Small noise: batch GTSAM, the RTS smoother and 'lsq' are the same ML estimate (1e-6 m)."""
    track = _pixel_track(rig3, 0.01, np.random.default_rng(5))
    sensor = estim.PixelModel(rig3, 0.01)
    states = {m: estim.estimate_ballistic(sensor, track, m).state_at(0.0)[0] for m in ("gtsam", "kf", "lsq")}
    for m in ("kf", "lsq"):
        np.testing.assert_allclose(states[m][:3], states["gtsam"][:3], atol=1e-6)
        np.testing.assert_allclose(states[m][3:], states["gtsam"][3:], atol=1e-5)
    assert np.abs(states["gtsam"][:3] - X0[:3]).max() > 5e-6


def test_linear_gaussian_limit_with_points():
    """3-D points are a linear-Gaussian problem: gtsam, RTS and lsq agree to 1e-6 m at any noise."""
    rng = np.random.default_rng(6)
    p = np.array([estim.BallisticModel().propagate(X0, t)[:3] for t in T])
    cov = np.tile(np.diag([4e-6, 9e-6, 1e-6]), (20, 1, 1))
    track = estim.PointTrack(T, p + rng.normal(size=p.shape) * np.sqrt([4e-6, 9e-6, 1e-6]), cov)
    sensor = estim.PointModel(0.003)
    states = {m: estim.estimate_ballistic(sensor, track, m).state_at(0.0) for m in ("gtsam", "kf", "lsq")}
    for m in ("kf", "lsq"):
        np.testing.assert_allclose(states[m][0], states["gtsam"][0], atol=1e-6)
        # the covariances differ by the smoother's process-noise floor (backends/factor_graph.py), < 2 %
        np.testing.assert_allclose(states[m][1], states["gtsam"][1], rtol=2e-2, atol=1e-12)
    assert np.abs(states["gtsam"][0][:3] - X0[:3]).max() > 1e-4


def test_online_trackers_take_points_with_their_covariances():
    rng = np.random.default_rng(7)
    p = np.array([estim.BallisticModel().propagate(X0, t)[:3] for t in T])
    z = p + rng.normal(scale=0.003, size=p.shape)
    for method in ("kf", "ekf", "ukf", "isam2", "fixed_lag"):
        tracker = estim.OnlineTracker(estim.PointModel(0.003), method)
        for t, zi in zip(T, z):
            est = tracker.update(t, zi, cov=9e-6 * np.eye(3))
        assert est.method == method and np.linalg.norm(est.p_world - p[-1]) < 0.01
    with pytest.raises(estim.InvalidInputError, match="cov_world"):
        tracker.update(1.0, z[0], cov=-np.eye(3))
