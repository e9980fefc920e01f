"""Times in the wrong unit: the closed-form baselines refuse a track that is no ballistic flight in
seconds (and flag, not refuse, one with outliers or more noise than stated), and the drag
estimators' consensus start refuses it fast."""

from __future__ import annotations

import math
import re
import time

import numpy as np
import pytest

import estim
from estim.ballistic.backends.smoother import _inconsistent
from estim.ballistic.baselines import estimate_lsq, estimate_thesis, gravity_test_points
from estim.ballistic.crossing import MAX_HORIZON_S
from estim.ballistic.gating import INCONSISTENT_SIGMAS, OutlierPolicy, chi2_inconsistent
from estim.ballistic.init import RobustInitialiser
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.sensors import PointModel
from estim.ballistic.sensors.base import TriangulatedPoint
from tests.conftest import thesis_throw

T = np.arange(20) * 0.03
SIGMA_M = 0.003


def _pixels(rig, sigma_px=0.5, seed=0, t=T):
    uv = rig.project(thesis_throw(t))
    return uv + np.random.default_rng(seed).normal(scale=sigma_px, size=uv.shape)


def _points(seed=0, t=T):
    return thesis_throw(t) + np.random.default_rng(seed).normal(scale=SIGMA_M, size=(len(t), 3))


def test_the_rule_is_the_smoothers():
    for dof in (1, 6, 54, 1000):
        edge = dof + INCONSISTENT_SIGMAS * np.sqrt(2.0 * dof)
        assert not chi2_inconsistent(edge, dof) and chi2_inconsistent(edge * 1.001, dof)
        assert _inconsistent(edge / 2.0, dof + 6) == chi2_inconsistent(edge, dof) is False
        assert _inconsistent(edge * 1.001 / 2.0, dof + 6)
    assert chi2_inconsistent(float("nan"), 10)
    assert not chi2_inconsistent(0.5, 0)         # no dof left: one, as the smoother counts


def test_the_gravity_test_finds_the_tracks_own_acceleration():
    tau = T
    p = thesis_throw(tau)
    C = np.broadcast_to(SIGMA_M**2 * np.eye(3), (len(tau), 3, 3))
    chi2_g, chi2_free, a, dof = gravity_test_points(tau, p, C, 9.82)
    assert chi2_g < 1e-12 and chi2_free < 1e-12 and dof == 3 * len(tau) - 9
    np.testing.assert_allclose(a, [0.0, 0.0, -9.82], atol=1e-6)
    # the same points at times in milliseconds: a parabola of a millionth of g
    chi2_g, chi2_free, a, _ = gravity_test_points(tau * 1000.0, p, C, 9.82)
    assert chi2_g > 1e12 and chi2_free < 1e-6
    np.testing.assert_allclose(a, [0.0, 0.0, -9.82e-6], atol=1e-12)


@pytest.mark.parametrize("robust", [None, "huber"])
@pytest.mark.parametrize("method", ["thesis", "lsq"])
def test_pixels_in_milliseconds_are_no_estimate(rig, method, robust):
    track = estim.StereoTrack(T * 1000.0, _pixels(rig))
    with pytest.raises(estim.InsufficientDataError, match="gap of 30 s .* times are in seconds"):
        estim.estimate_ballistic(rig, track, method, sigma_px=0.5, robust=robust)   # every gap a new throw
    with pytest.raises(estim.EstimError) as err:        # told that one flight has gaps of 30 s: still refused
        estim.estimate_ballistic(rig, track, method, sigma_px=0.5, robust=robust,
                                 policy=OutlierPolicy(max_gap_s=math.inf))
    if method == "thesis":      # ('lsq' finds its solution behind a camera first)
        assert isinstance(err.value, estim.InsufficientDataError)
        assert "contradicts gravity" in str(err.value) and "times in seconds" in str(err.value)
        assert re.search(r"(999|1e\+03) times too large", str(err.value))


@pytest.mark.parametrize("robust", [None, "huber"])
def test_points_in_milliseconds_are_refused(robust):
    track = estim.PointTrack(T * 1000.0, _points())
    with pytest.raises(estim.InsufficientDataError, match="times in seconds"):
        estim.estimate_ballistic(PointModel(SIGMA_M), track, "lsq", robust=robust,
                                 policy=OutlierPolicy(max_gap_s=math.inf))


def test_the_refusal_names_the_consensus_too(rig):
    track = estim.PointTrack(T * 1000.0, _points())
    with pytest.raises(estim.InsufficientDataError, match="agree on a trajectory"):
        estimate_lsq(PointModel(SIGMA_M), track)


@pytest.mark.parametrize("clock", ["epoch", "negative", "1 kHz"])
def test_a_shifted_or_fine_clock_is_still_seconds(rig, clock):
    """Epoch or negative stamps, and a throw at 1 kHz (stamps 1 ms apart): estimates, not flagged."""
    t = np.arange(20) * 1e-3 if clock == "1 kHz" else T
    stamps = t + {"epoch": 1.7e9, "negative": -100.0, "1 kHz": 0.0}[clock]
    for est in (estimate_thesis(rig, estim.StereoTrack(stamps, _pixels(rig, t=t)), sigma_px=0.5),
                estimate_lsq(rig, estim.StereoTrack(stamps, _pixels(rig, t=t)), sigma_px=0.5),
                estimate_lsq(PointModel(SIGMA_M), estim.PointTrack(stamps, _points(t=t)))):
        assert "inconsistent" not in est.flags
        assert np.linalg.norm(est.state_at(float(stamps[0]))[0][:3] - thesis_throw(t[:1])[0]) < 0.05


@pytest.mark.parametrize("method", [estimate_thesis, estimate_lsq])
def test_clean_tracks_are_not_flagged(rig, method):
    flagged = sum("inconsistent" in method(rig, estim.StereoTrack(T, _pixels(rig, seed=s)), sigma_px=0.5).flags
                  for s in range(30))
    assert flagged == 0


def test_clean_points_are_not_flagged():
    model = PointModel(SIGMA_M)
    assert not any("inconsistent" in estimate_lsq(model, estim.PointTrack(T, _points(s))).flags for s in range(30))


@pytest.mark.parametrize("method", ["thesis", "lsq"])
def test_outliers_without_a_kernel_are_flagged_not_refused(rig, method):
    uv = _pixels(rig)
    uv[[6, 13], 0] += 200.0                              # two wild detections
    est = estim.estimate_ballistic(rig, estim.StereoTrack(T, uv), method, sigma_px=0.5)
    assert {"outliers", "inconsistent"} <= set(est.flags)
    robust = estim.estimate_ballistic(rig, estim.StereoTrack(T, uv), method, sigma_px=0.5, robust="huber")
    assert "inconsistent" not in robust.flags and robust.info["outliers_rejected"] > 0


def test_outlier_points_without_a_kernel_are_flagged_not_refused():
    p = _points()
    p[[5, 12]] += 0.4
    est = estimate_lsq(PointModel(SIGMA_M), estim.PointTrack(T, p))
    assert {"outliers", "inconsistent"} <= set(est.flags)


@pytest.mark.parametrize("method", [estimate_thesis, estimate_lsq])
def test_more_noise_than_stated_is_flagged_never_refused(rig, method):
    for seed in range(20):
        est = method(rig, estim.StereoTrack(T, _pixels(rig, sigma_px=3.0, seed=seed)), sigma_px=0.5)
        assert "inconsistent" in est.flags


def test_dropouts_are_not_flagged(rig):
    uv = _pixels(rig)
    uv[np.random.default_rng(1).choice(20, 6, replace=False)] = np.nan
    for method in (estimate_thesis, estimate_lsq):
        assert "inconsistent" not in method(rig, estim.StereoTrack(T, uv), sigma_px=0.5).flags


@pytest.mark.parametrize("method", ["gtsam_drag", "ekf_drag", "ukf_drag"])
def test_drag_estimators_refuse_milliseconds_fast(rig, method):
    track = estim.StereoTrack(T * 1000.0, _pixels(rig))
    t0 = time.perf_counter()
    with pytest.raises(estim.InsufficientDataError, match="agree on a trajectory|gap of 30 s"):
        estim.estimate_ballistic(rig, track, method, sigma_px=0.5)
    with pytest.raises(estim.InsufficientDataError, match="agree on a trajectory"):    # no gap refusal
        estim.estimate_ballistic(rig, track, method, sigma_px=0.5, policy=OutlierPolicy(max_gap_s=math.inf))
    assert time.perf_counter() - t0 < 10.0         # was over 20 s (RK4 over 40-60 s spans, every try)


def test_the_drag_consensus_tests_no_pair_beyond_the_horizon():
    model = BallisticModel()
    init = RobustInitialiser(model, ParamLayout(drag=True), None)
    gap = 2.0 * MAX_HORIZON_S
    for k, p in enumerate(_points()[:8]):
        init.add(k * gap, TriangulatedPoint(p, SIGMA_M**2 * np.eye(3), 0.0, 0))
    t0 = time.perf_counter()
    assert init.try_initialise() is None
    assert time.perf_counter() - t0 < 0.5


def test_the_drag_consensus_still_starts_a_real_flight():
    init = RobustInitialiser(BallisticModel(), ParamLayout(drag=True), None)
    for t, p in zip(T[:4], _points()[:4]):
        init.add(t, TriangulatedPoint(p, SIGMA_M**2 * np.eye(3), 0.0, 0))
    start = init.try_initialise()
    assert start is not None and start.n_outliers == 0
