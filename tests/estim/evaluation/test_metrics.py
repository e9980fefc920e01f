"""estim.evaluation.metrics: the Mahalanobis distance, the crossing error, NEES and the consistency check."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estim.ballistic.crossing import Crossing
from estim.errors import InvalidInputError
from estim.evaluation.metrics import consistency, crossing_error_m, efficiency, mahalanobis2, nees, rmse


def _crossing(p_world) -> Crossing:
    return Crossing(t_s=0.5, p_world=np.asarray(p_world, dtype=np.float64), v_world=np.array([-5.0, 0.0, 0.0]),
                    cov_p=np.eye(3) * 1e-4, var_t_s=1e-6, cov_pt=np.eye(4) * 1e-4)


def test_mahalanobis2_is_the_nees_of_one_run():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 3))
    cov = a @ a.T + np.eye(3)
    d = rng.normal(size=3)
    assert mahalanobis2(d, cov) == pytest.approx(float(nees(d[None], cov[None])[0]), rel=1e-12)
    assert mahalanobis2([3.0, 4.0], np.eye(2) * 25.0) == pytest.approx(1.0)


def test_crossing_error_is_the_distance_and_nan_without_a_crossing():
    truth = _crossing([-3.0, 0.1, 1.2])
    assert crossing_error_m(_crossing([-3.0, 0.13, 1.24]), truth) == pytest.approx(0.05)
    assert math.isnan(crossing_error_m(None, truth))
    assert math.isnan(crossing_error_m(truth, None))


def test_consistency_of_chi_square_draws_is_inside_its_interval():
    rng = np.random.default_rng(4)
    check = consistency(rng.chisquare(2, size=500), dof=2)
    assert check.inside and check.lower < 2.0 < check.upper
    assert not consistency(rng.chisquare(2, size=500) * 2.0, dof=2).inside
    assert rmse([[3.0, 4.0], [0.0, 0.0]]) == pytest.approx(math.sqrt(12.5))
    with pytest.raises(InvalidInputError, match="bound_rms"):
        efficiency(1.0, 0.0)
