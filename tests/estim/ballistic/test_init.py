"""The consensus initialiser's closed forms (gravity only) against the general weighted solves."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import estim
from estim.ballistic.init import RobustInitialiser, fit_state
from estim.ballistic.models import ParamLayout

GRAVITY = estim.BallisticModel(9.82)


def _points(rng, n):
    t = np.sort(rng.uniform(0.0, 0.6, n))
    p = rng.normal(size=(n, 3))
    L = rng.normal(size=(n, 3, 3)) * 0.01
    R = L @ L.swapaxes(1, 2) + 1e-6 * np.eye(3)
    return t, p, R


def _pair_reference(t, p, R, i, j, g):
    """The pair's weighted solve for [p, v] at t_j, and every point's Mahalanobis distance to it."""
    W = np.linalg.inv(R)
    A = [np.hstack([np.eye(3), (t[m] - t[j]) * np.eye(3)]) for m in range(len(t))]
    b = [p[m] + [0.0, 0.0, 0.5 * g * (t[m] - t[j]) ** 2] for m in range(len(t))]
    info = sum(A[m].T @ W[m] @ A[m] for m in (i, j))
    P = np.linalg.inv(info)
    x = P @ sum(A[m].T @ W[m] @ b[m] for m in (i, j))
    return np.array([(b[m] - A[m] @ x) @ np.linalg.solve(R[m] + A[m] @ P @ A[m].T, b[m] - A[m] @ x)
                     for m in range(len(t))])


@pytest.mark.parametrize("seed", range(5))
def test_gravity_pair_tests_are_the_weighted_pair_solves(seed):
    rng = np.random.default_rng(seed)
    t, p, R = _points(rng, 3 + seed)
    init = RobustInitialiser(GRAVITY, ParamLayout(), None)
    tests = init._pair_tests(GRAVITY, t, p, R, np.linalg.inv(R))
    pairs = list(itertools.combinations(range(len(t)), 2))
    assert len(tests) == len(pairs)
    for (inliers, d2), (i, j) in zip(tests, pairs):
        ref = _pair_reference(t, p, R, i, j, GRAVITY.g)
        np.testing.assert_allclose(d2, ref, rtol=1e-9, atol=1e-9)
        assert d2[i] == pytest.approx(0.0, abs=1e-9) and d2[j] == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_array_equal(inliers, d2 <= init._gates[3])


def test_a_pair_at_one_time_is_left_out():
    rng = np.random.default_rng(9)
    t, p, R = _points(rng, 4)
    t[1] = t[0]
    tests = RobustInitialiser(GRAVITY, ParamLayout(), None)._pair_tests(GRAVITY, t, p, R, np.linalg.inv(R))
    assert len(tests) == 5                                   # 6 pairs, (0, 1) fixes no velocity


@pytest.mark.parametrize("seed", range(3))
def test_gravity_fit_is_the_weighted_least_squares(seed):
    rng = np.random.default_rng(10 + seed)
    t, p, R = _points(rng, 6)
    W = np.linalg.inv(R)
    x, P, chi2_fit = fit_state(GRAVITY, ParamLayout(), None, t - t[-1], p, W)
    tau = t - t[-1]
    A = np.concatenate([np.hstack([np.eye(3), tm * np.eye(3)]) for tm in tau])
    b = np.concatenate([pm + [0.0, 0.0, 0.5 * GRAVITY.g * tm**2] for pm, tm in zip(p, tau)])
    Wbig = np.zeros((18, 18))
    for m in range(6):
        Wbig[3 * m:3 * m + 3, 3 * m:3 * m + 3] = W[m]
    info = A.T @ Wbig @ A
    x_ref = np.linalg.solve(info, A.T @ Wbig @ b)
    np.testing.assert_allclose(x, x_ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(P, np.linalg.inv(info), rtol=1e-9, atol=1e-15)
    r = b - A @ x_ref
    assert chi2_fit == pytest.approx(r @ Wbig @ r, rel=1e-9)
