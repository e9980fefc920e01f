"""The thesis's baseline and the one-solve 'lsq' baseline."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

import estim
from estim.ballistic.baselines import (
    estimate_lsq,
    estimate_thesis,
    thesis_crossing,
    thesis_parameters,
    thesis_regression,
)
from estim.ballistic.models import BallisticModel
from tests.conftest import thesis_throw

T = np.arange(20) * 0.03
PLANE = estim.Plane.x_equals(-3.0)
X0 = np.array([0.0, 0.0, 1.0, -6.30126038, -1.57531509, 3.75])


def _track(rig, sigma=0.0, seed=0, t=T):
    uv = rig.project(thesis_throw(t))
    uv = uv + np.random.default_rng(seed).normal(scale=sigma, size=uv.shape) if sigma else uv
    return estim.StereoTrack(t, uv)


def test_thesis_parameters_of_the_nominal_throw(rig):
    theta = thesis_regression(T, thesis_throw(T), 9.82)
    p = thesis_parameters(theta)
    assert p["v"] == pytest.approx(7.5, abs=1e-9)
    assert np.rad2deg(p["theta"]) == pytest.approx(30.0, abs=1e-7)
    assert np.tan(p["phi"]) == pytest.approx(4.0, abs=1e-7)
    t_p, c = thesis_crossing(p, -3.0, 9.82)
    assert t_p == pytest.approx(0.476, abs=1e-3)
    np.testing.assert_allclose(c, [-3.0, -0.75, 1.672], atol=2e-3)


@pytest.mark.parametrize("method", [estimate_thesis, estimate_lsq])
def test_exact_on_noise_free_pixels(rig, method):
    est = method(rig, _track(rig))
    mean, _ = est.state_at(0.0)
    np.testing.assert_allclose(mean, X0, atol=1e-7)
    truth = estim.ballistic.crossing.crossing_of_state(BallisticModel(), 0.0, X0, np.zeros((6, 6)), PLANE)
    np.testing.assert_allclose(est.crossing(PLANE).p_world, truth.p_world, atol=1e-7)


def test_thesis_estimate_crossing_equals_eq_8_15(rig):
    est = estimate_thesis(rig, _track(rig, sigma=0.5))
    t_p, c = thesis_crossing(dict(est.info), -3.0, 9.82)
    generic = est.crossing(PLANE)
    assert generic.t_s == pytest.approx(t_p, abs=1e-12)
    np.testing.assert_allclose(generic.p_world, c, atol=1e-12)


@pytest.mark.parametrize("method", [estimate_thesis, estimate_lsq])
def test_covariance_is_consistent(rig, method):
    """Seeded Monte Carlo: mean NEES of the release state inside the 95 % interval."""
    n = 200
    nees = []
    for seed in range(n):
        est = method(rig, _track(rig, sigma=0.5, seed=seed))
        mean, cov = est.state_at(0.0)
        d = mean - X0
        nees.append(d @ np.linalg.solve(cov, d))
    lo, hi = chi2.ppf([0.025, 0.975], 6 * n) / n
    assert lo < np.mean(nees) < hi


def test_lsq_beats_or_matches_thesis(rig):
    err = {"thesis": [], "lsq": []}
    truth = estim.ballistic.crossing.crossing_of_state(BallisticModel(), 0.0, X0, np.zeros((6, 6)), PLANE)
    for seed in range(100):
        track = _track(rig, sigma=1.0, seed=seed)
        for name, fn in (("thesis", estimate_thesis), ("lsq", estimate_lsq)):
            err[name].append(np.linalg.norm(fn(rig, track).crossing(PLANE).p_world - truth.p_world))
    assert np.sqrt(np.mean(np.square(err["lsq"]))) <= 1.02 * np.sqrt(np.mean(np.square(err["thesis"])))


def test_too_few_frames(rig):
    with pytest.raises(estim.InsufficientDataError, match="needs at least 6"):
        estimate_thesis(rig, _track(rig).head(5))
    track = _track(rig)
    nan = estim.StereoTrack(track.t_s, np.full_like(track.uv_px, np.nan))
    with pytest.raises(estim.InsufficientDataError, match="'lsq' needs at least"):
        estimate_lsq(rig, nan)


def test_sign_assumption_is_flagged(rig):
    # a throw towards +y: the thesis's phi formula loses the sign of J
    t = np.arange(12) * 0.03
    p = thesis_throw(t) * np.array([1.0, -0.2, 1.0])
    track = estim.StereoTrack(t, rig.project(p))
    est = estimate_thesis(rig, track)
    assert "thesis_sign_assumption_violated" in est.flags
