"""The one outlier policy: each case measured on main before the composed estimators, as a test.

Thesis throw on the lund2002 rig, sigma 0.5 px. Before: one detection at (5, 5) px
in camera b at frame 1 sent ISAM2 to (8.55, 1.32, 0.49) m (1e9 m with Cauchy);
(3, 197384) px sent it to 2e15 m; a second throw 2 s later gave (-165, -31, 12) m
with no flag; with 20 % gross outliers robust ISAM2 ended > 5 cm off on 8 of 50
tracks; batch kf/ekf/ukf raised numpy's LinAlgError on one wild detection.
"""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim.ballistic.crossing import crossing_of_state

T = np.arange(20) * 0.03
PLANE = estim.Plane.x_equals(-3.0)
X0 = np.array([0.0, 0.0, 1.0, -6.30126038, -1.57531509, 3.75])
MODEL = estim.BallisticModel()
TRUTH = crossing_of_state(MODEL, 0.0, X0, np.zeros((6, 6)), PLANE)
ONLINE = ("kf", "ekf", "ukf", "isam2", "fixed_lag")


def _uv(rig, rng, sigma=0.5):
    p = np.array([MODEL.propagate(X0, t)[:3] for t in T])
    return rig.project(p) + rng.normal(scale=sigma, size=(20, 2, 2))


def _run(rig, method, t, uv, **kw):
    tracker = estim.OnlineTracker(rig, method, sigma_px=0.5, **kw)
    for ti, z in zip(t, uv):
        est = tracker.update(ti, z)
    return est


def _gross(rig, uv, rng, rate):
    """Replace a fraction `rate` of the detections by pixels uniform over the image."""
    uv = uv.copy()
    hit = rng.random((20, 2)) < rate
    size = np.array([cam.size_px for cam in rig.cameras], float)
    uv[hit] = (-0.5 + rng.random((20, 2, 2)) * size[None])[hit]
    return uv


@pytest.mark.parametrize("method", ONLINE)
@pytest.mark.parametrize("wild", [(5.0, 5.0), (3.0, 197384.0)])
def test_one_wild_detection_in_the_first_frames(rig, method, wild):
    uv = _uv(rig, np.random.default_rng(1))
    uv[1, 1] = wild
    for robust in ((None, "cauchy") if method in ("isam2", "fixed_lag") else (None,)):
        est = _run(rig, method, T, uv, robust=robust)
        err = np.linalg.norm(est.crossing(PLANE).p_world - TRUTH.p_world)
        assert err < 0.005, (method, robust, err)
        assert est.info["outliers_rejected"] >= 1


@pytest.mark.slow
def test_twenty_percent_gross_outliers_never_diverge(rig):
    rng = np.random.default_rng(2)
    worst = {m: 0.0 for m in ("isam2", "ukf")}
    for _ in range(15):
        uv = _gross(rig, _uv(rig, rng), rng, 0.2)
        for method in worst:
            est = _run(rig, method, T, uv, **({"robust": "huber"} if method == "isam2" else {}))
            worst[method] = max(worst[method], np.linalg.norm(est.crossing(PLANE).p_world - TRUTH.p_world))
    assert max(worst.values()) < 0.05, worst


@pytest.mark.parametrize("method", ONLINE)
def test_a_second_throw_after_a_gap_restarts(rig, method):
    rng = np.random.default_rng(3)
    t = np.concatenate([T, T + T[-1] + 2.0])
    uv = np.concatenate([_uv(rig, rng), _uv(rig, rng)])
    est = _run(rig, method, t, uv)
    assert est.info["reinitialised"] == 1 and est.t_first_s == pytest.approx(T[-1] + 2.0)
    second = crossing_of_state(MODEL, T[-1] + 2.0, X0, np.zeros((6, 6)), PLANE)
    assert np.linalg.norm(est.crossing(PLANE).p_world - second.p_world) < 0.005


@pytest.mark.parametrize("method", ["gtsam", "lsq", "thesis"])
def test_batch_methods_flag_or_reject_outliers(rig, method):
    rng = np.random.default_rng(4)
    uv = _gross(rig, _uv(rig, rng), rng, 0.2)
    track = estim.StereoTrack(T, uv)
    flagged = estim.estimate_ballistic(rig, track, method)
    assert "outliers" in flagged.flags and flagged.info["outliers_rejected"] > 0
    robust = estim.estimate_ballistic(rig, track, method, robust="huber")
    assert "outliers" not in robust.flags and robust.info["outliers_rejected"] > 0
    c = robust.crossing(PLANE)
    err = c.p_world - TRUTH.p_world
    # the robust result is consistent: its error within 4 sigma of its own covariance (in the plane)
    E = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    d2 = (E @ err) @ np.linalg.solve(E @ c.cov_p @ E.T, E @ err)
    assert d2 < 16.0 and np.linalg.norm(err) < 0.05, (d2, err)


@pytest.mark.parametrize("method", ["kf", "ekf", "ukf"])
def test_batch_filters_never_raise_numpy_errors_on_a_wild_detection(rig, method):
    for wild in [(1e12, -1e12), (160.0, 120.0), (0.0, 0.0)]:
        uv = _uv(rig, np.random.default_rng(5))
        uv[0, 0] = wild
        est = estim.estimate_ballistic(rig, estim.StereoTrack(T, uv), method)
        assert np.linalg.norm(est.crossing(PLANE).p_world - TRUTH.p_world) < 0.005
