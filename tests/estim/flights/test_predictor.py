"""The predictor: GTSAM and the vectorised LM find the same MAP, the UKF agrees, and the
unscented covariance through the bounce matches a Monte Carlo of the same Gaussian."""

from __future__ import annotations

import numpy as np
import pytest

from estim.ballistic.motion import STATE_DIM as N_STATE
from estim.errors import InsufficientDataError, InvalidInputError
from estim.flights.benchmark import learn_fold_priors
from estim.flights.predictor import N_X, predict_crossing, sigma_points
from estim.flights.priors import ModelConfig
from estim.flights.rollout import rollout
from estim.tracks import PointTrack


@pytest.fixture(scope="module")
def priors(tt_prep):
    return learn_fold_priors(tt_prep, 0, 20, ModelConfig())


@pytest.fixture(scope="module")
def track(tt_prep):
    return next(s for s in tt_prep.shots if s.cv_fold == 0).track


def test_gtsam_and_lm_find_the_same_map(priors, track):
    g = predict_crossing(track, priors, backend="gtsam")
    lm = predict_crossing(track, priors, backend="lm")
    assert g.status == lm.status == "ok"
    np.testing.assert_allclose(g.x, lm.x, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(g.cov_x, lm.cov_x, rtol=1e-3, atol=1e-12)
    assert np.linalg.norm(g.p_world - lm.p_world) < 1e-3
    assert g.t_ref_s == track.t_s[0] and g.n_frames == 20


def test_ukf_backend_predicts_the_same_flight_roughly(priors, track):
    u = predict_crossing(track, priors, backend="ukf")
    g = predict_crossing(track, priors, backend="gtsam")
    assert u.status == "ok" and u.t_ref_s == track.t_s[19]
    assert np.linalg.norm(u.p_world - g.p_world) < 0.1
    assert abs(u.t_s - g.t_s) < 0.02
    assert np.all(np.linalg.eigvalsh(u.cov_p[:2, :2]) > 0)


def test_unscented_covariance_through_the_bounce_matches_monte_carlo(priors, track):
    pred = predict_crossing(track, priors, backend="lm")
    rng = np.random.default_rng(4)
    n = 4000
    cov = np.zeros((N_X + 3, N_X + 3))
    cov[:N_X, :N_X] = priors.cov_scale * pred.cov_x
    cov[N_X:, N_X:] = priors.bounce.cov_v_out
    draws = rng.multivariate_normal(np.r_[pred.x, np.zeros(3)], cov, size=n)
    mc = rollout(draws[:, :N_STATE], draws[:, N_STATE:N_X], priors.table, priors.bounce, z_cross_m=0.25,
                 k_out_per_m=np.full(n, priors.k_out_per_m), bounce_noise_v=draws[:, N_X:])
    ok = np.isfinite(mc.t_cross_s)
    assert ok.mean() > 0.95
    c_mc = np.cov(mc.p_cross[ok, :2].T)
    c_ut = pred.cov_p[:2, :2]
    # same ellipse to ~15 %: sd along both axes, and the mean point
    np.testing.assert_allclose(np.sqrt(np.diag(c_ut)), np.sqrt(np.diag(c_mc)), rtol=0.15)
    d = mc.p_cross[ok, :2].mean(0) - pred.p_world[:2]
    assert d @ np.linalg.solve(c_mc / ok.sum(), d) < 200  # the mean flight is near the cloud's mean
    assert np.var(mc.t_cross_s[ok]) == pytest.approx(pred.var_t_s, rel=0.3)
    assert sigma_points(pred.x, pred.cov_x, priors.bounce.cov_v_out).shape == (27, 13)


def test_bad_inputs(priors, track):
    with pytest.raises(InvalidInputError, match="backend"):
        predict_crossing(track, priors, backend="kalman")
    with pytest.raises(InvalidInputError, match="n_frames"):
        predict_crossing(track, priors, n_frames=3)
    holes = PointTrack(track.t_s[:20], np.where(np.arange(20)[:, None] < 17, np.nan, track.p_world[:20]))
    with pytest.raises(InsufficientDataError, match="need >= 4"):
        predict_crossing(holes, priors)


def test_thirty_frames_see_the_first_bounce_better(priors, tt_prep):
    """More frames, less uncertainty: the predicted crossing's covariance shrinks."""
    tr = next(s for s in tt_prep.shots if s.cv_fold == 0).track
    p20 = learn_fold_priors(tt_prep, 0, 30, ModelConfig())
    a = predict_crossing(tr, priors, backend="lm", n_frames=20)
    b = predict_crossing(tr, p20, backend="lm", n_frames=30)
    assert np.linalg.det(b.cov_x[:6, :6]) < np.linalg.det(a.cov_x[:6, :6])
