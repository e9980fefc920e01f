"""Robust batch fits start from the consensus, and say so when much of the data was refused.

A robust kernel or a remove-the-worst loop started from all frames can settle on whichever
half of the data dominates; gated against the consensus start, the batch methods keep the
frames that agree with it, as the online trackers do, and flag "many_outliers" when more than
`gating.MANY_OUTLIERS_SHARE` of the observations went.
"""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim.ballistic.gating import MANY_OUTLIERS_SHARE
from tests.conftest import thesis_throw

T = np.arange(20) * 0.03
PLANE = estim.Plane.x_equals(-3.0)


def _uv(rig, seed=0):
    p = thesis_throw(T)
    return np.stack([c.project(p) for c in rig.cameras], axis=1) + np.random.default_rng(seed).normal(0, 0.5, (20, 2, 2))


def _damaged(uv, how):
    z = uv.copy()
    if how == "half the frames jump 80 px":
        z[10:] += 80.0
    elif how == "camera a's u +40 px for a contiguous half":
        z[10:, 0, 0] += 40.0
    elif how == "camera a's u +80 px every other frame":
        z[::2, 0, 0] += 80.0
    return z


@pytest.mark.parametrize("how", ["half the frames jump 80 px", "camera a's u +40 px for a contiguous half",
                                 "camera a's u +80 px every other frame"])
@pytest.mark.parametrize("method, robust", [("lsq", "huber"), ("thesis", "huber"), ("gtsam", "huber"),
                                            ("gtsam", "cauchy")])
def test_a_robust_batch_fit_keeps_the_consensus_half(rig, how, method, robust):
    uv = _uv(rig)
    truth = estim.estimate_ballistic(rig, estim.StereoTrack(T, uv), "gtsam").crossing(PLANE)
    est = estim.estimate_ballistic(rig, estim.StereoTrack(T, _damaged(uv, how)), method, robust=robust)
    c = est.crossing(PLANE)
    err = c.p_world - truth.p_world
    assert float(err @ np.linalg.pinv(c.cov_p) @ err) < 16.3 or np.linalg.norm(err) < 0.01, (err, c.cov_p)
    assert est.info["outlier_share"] > 0.0
    assert ("many_outliers" in est.flags) == (est.info["outlier_share"] > MANY_OUTLIERS_SHARE)


def test_half_the_data_wrong_is_flagged_even_without_a_kernel(rig):
    est = estim.estimate_ballistic(rig, estim.StereoTrack(T, _damaged(_uv(rig), "half the frames jump 80 px")),
                                   "gtsam")
    assert "outliers" in est.flags and "many_outliers" in est.flags
