"""The Cramér-Rao bound: against Monte Carlo of an efficient estimator, with drag, with dropouts."""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim.ballistic.baselines import estimate_lsq
from estim.ballistic.crossing import crossing_of_state
from estim.ballistic.models import BallisticModel
from estim.evaluation.metrics import consistency, in_plane, in_plane_covariance, nees, rmse
from tests.conftest import thesis_throw

T = np.arange(20) * 0.03
PLANE = estim.Plane.x_equals(-3.0)
X0 = np.array([0.0, 0.0, 1.0, -6.30126038, -1.57531509, 3.75])


def test_lsq_attains_the_bound(rig):
    """The first-order ML 'lsq' solve is (nearly) efficient: RMSE / bound within 10 %."""
    bound = estim.crlb_crossing(rig, T, X0, 0.5, PLANE)
    truth = crossing_of_state(BallisticModel(), 0.0, X0, np.zeros((6, 6)), PLANE)
    np.testing.assert_allclose(bound.p_world, truth.p_world)
    rng = np.random.default_rng(0)
    uv0 = rig.project(thesis_throw(T))
    errs, covs = [], []
    for _ in range(300):
        est = estimate_lsq(rig, estim.StereoTrack(T, uv0 + rng.normal(scale=0.5, size=uv0.shape)), sigma_px=0.5)
        c = est.crossing(PLANE)
        errs.append(c.p_world - truth.p_world)
        covs.append(c.cov_p)
    e2 = in_plane(PLANE, np.array(errs))
    ratio = rmse(e2) / np.sqrt(np.trace(bound.cov_p))
    assert 0.9 < ratio < 1.1
    # 99 % interval: a 95 % one fails one seed in twenty by design
    check = consistency(nees(e2, in_plane_covariance(PLANE, np.array(covs))), dof=2, probability=0.99)
    assert check.inside, str(check)


def test_bound_shrinks_with_more_frames_and_grows_with_noise(rig):
    b10 = estim.crlb_crossing(rig, T[:10], X0, 0.5, PLANE)
    b20 = estim.crlb_crossing(rig, T, X0, 0.5, PLANE)
    b20_noisy = estim.crlb_crossing(rig, T, X0, 1.0, PLANE)
    assert np.trace(b20.cov_p) < np.trace(b10.cov_p)
    assert np.trace(b20_noisy.cov_p) == pytest.approx(4 * np.trace(b20.cov_p))


def test_dropouts_and_estimated_drag_loosen_the_bound(rig):
    base = estim.crlb_crossing(rig, T, X0, 0.5, PLANE, drag_k_per_m=0.02)
    detected = np.ones((20, 2), bool)
    detected[::3, 1] = False
    dropped = estim.crlb_crossing(rig, T, X0, 0.5, PLANE, drag_k_per_m=0.02, detected=detected)
    with_k = estim.crlb_crossing(rig, T, X0, 0.5, PLANE, drag_k_per_m=0.02, estimate_drag=True)
    assert np.trace(dropped.cov_p) > np.trace(base.cov_p)
    assert np.trace(with_k.cov_p) > np.trace(base.cov_p)


def test_too_little_information(rig):
    with pytest.raises(estim.GeometryError, match="singular"):
        estim.crlb_crossing(rig, T[:1], X0, 0.5, PLANE)
    with pytest.raises(estim.InvalidInputError, match="detected"):
        estim.crlb_crossing(rig, T, X0, 0.5, PLANE, detected=np.ones((3, 2), bool))
