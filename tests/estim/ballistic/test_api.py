"""One API for all estimators: agreement in the linear-Gaussian limit, efficiency, bad tracks."""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim.ballistic.crossing import crossing_of_state
from estim.evaluation.metrics import in_plane
from tests.conftest import thesis_throw

T = np.arange(20) * 0.03
PLANE = estim.Plane.x_equals(-3.0)
X0 = np.array([0.0, 0.0, 1.0, -6.30126038, -1.57531509, 3.75])
TRUTH = crossing_of_state(estim.BallisticModel(), 0.0, X0, np.zeros((6, 6)), PLANE)


def _track(rig, sigma, rng, x0=X0):
    p = np.array([estim.BallisticModel().propagate(x0, t)[:3] for t in T])
    return estim.StereoTrack(T, rig.project(p) + rng.normal(scale=sigma, size=(20, 2, 2)))


def test_linear_gaussian_limit_gtsam_rts_and_lsq_agree(rig):
    """With small noise every estimator is the first-order ML estimate of the same model:
    batch GTSAM, the filterpy RTS smoother and the one-solve 'lsq' agree to 1e-6 m."""
    track = _track(rig, 0.01, np.random.default_rng(5))
    states = {}
    for method in ("gtsam", "kf", "lsq"):
        est = estim.estimate_ballistic(rig, track, method, sigma_px=0.01)
        states[method] = est.state_at(0.0)[0]
    for method in ("kf", "lsq"):
        np.testing.assert_allclose(states[method][:3], states["gtsam"][:3], atol=1e-6)
        np.testing.assert_allclose(states[method][3:], states["gtsam"][3:], atol=1e-5)
    # and the noise moved them by much more than they disagree
    assert np.abs(states["gtsam"][:3] - X0[:3]).max() > 5e-6


def test_gtsam_is_efficient_and_consistent(rig):
    """Seeded Monte Carlo, sigma 0.5 px: crossing RMSE within 1.10 x the Cramér-Rao bound."""
    rng = np.random.default_rng(11)
    bound = estim.crlb_crossing(rig, T, X0, 0.5, PLANE)
    errs = []
    for _ in range(150):
        c = estim.estimate_ballistic(rig, _track(rig, 0.5, rng), "gtsam", sigma_px=0.5).crossing(PLANE)
        errs.append(in_plane(PLANE, c.p_world - TRUTH.p_world))
    rmse = np.sqrt(np.mean(np.sum(np.square(errs), axis=1)))
    assert rmse / np.sqrt(np.trace(bound.cov_p)) < 1.10


@pytest.mark.parametrize("method", ["thesis", "lsq", "kf", "ekf", "ukf", "gtsam"])
def test_all_nan_track_is_a_clear_error(rig, method):
    nan = estim.StereoTrack(T, np.full((20, 2, 2), np.nan))
    with pytest.raises(estim.InsufficientDataError, match="track has 0"):
        estim.estimate_ballistic(rig, nan, method)


@pytest.mark.parametrize("method", ["thesis", "kf", "ekf", "ukf", "gtsam"])
def test_too_few_frames_is_a_clear_error(rig, method):
    track = _track(rig, 0.5, np.random.default_rng(0)).head(2 if method != "gtsam" else 1)
    with pytest.raises(estim.InsufficientDataError, match="needs at least"):
        estim.estimate_ballistic(rig, track, method)


def test_ball_behind_one_camera(rig):
    """A camera that never sees the ball (it is behind it): stereo methods say so."""
    cam_b = rig.cam_b
    # move camera b in front of the throw, looking away from it
    T_flip = cam_b.T_world_cam.copy()
    T_flip[:3, 3] = (-5.0, 0.5, 1.1)
    rig_bad = estim.StereoRig(rig.cam_a, estim.Camera(cam_b.K, T_flip, cam_b.size_px, name="cam3"))
    p = thesis_throw(T)
    assert (rig_bad.cam_b.depth(p) < 0).all()
    track = estim.StereoTrack(T, rig_bad.project(p))
    assert not track.detected[:, 1].any()
    for method in ("kf", "gtsam", "thesis"):
        with pytest.raises(estim.InsufficientDataError, match="seen by both cameras|with a 3-D point"):
            estim.estimate_ballistic(rig_bad, track, method)


def test_methods_swap_with_one_argument(rig):
    track = _track(rig, 0.5, np.random.default_rng(1))
    for method in estim.ballistic.BATCH_METHODS:
        est = estim.estimate_ballistic(rig, track, method, sigma_px=0.5)
        assert isinstance(est, estim.BallisticEstimate) and est.method == method
        c = est.crossing(PLANE)
        assert np.linalg.norm(c.p_world - TRUTH.p_world) < 0.02
    for method in estim.ballistic.ONLINE_METHODS:
        tracker = estim.OnlineTracker(rig, method, sigma_px=0.5)
        ests = [tracker.update(t, uv) for t, uv in zip(track.t_s, track.uv_px)]
        assert ests[0] is None and isinstance(ests[-1], estim.BallisticEstimate)
        assert np.linalg.norm(ests[-1].crossing(PLANE).p_world - TRUTH.p_world) < 0.02


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"method": "magic"}, "method must be one of"),
        ({"method": "ukf_drag", "drag": 0.02}, "estimates the drag constant"),
        ({"method": "kf_spin"}, "cannot estimate"),
        ({"sigma_px": 0.0}, "sigma_px must be finite and > 0"),
        ({"method": "kf", "drag": 0.02}, "linear and has no drag"),
        ({"method": "lsq", "drag": "estimate"}, "cannot estimate the drag constant"),
        ({"method": "ukf", "spin": "estimate"}, "magnus_k"),
        ({"method": "lsq", "process_noise_q": 1.0}, "takes no process noise"),
        ({"method": "ukf", "robust": "huber"}, "robust='huber' is for gtsam"),
        ({"method": "gtsam", "drag": "lots"}, "drag must be None"),
    ],
)
def test_bad_arguments(rig, kwargs, message):
    track = _track(rig, 0.5, np.random.default_rng(2))
    with pytest.raises(estim.InvalidInputError, match=message):
        estim.estimate_ballistic(rig, track, **kwargs)
