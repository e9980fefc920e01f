"""estim.linalg against numpy, including the singular cases it must report."""

from __future__ import annotations

import numpy as np
import pytest

from estim import linalg


def _spd(rng: np.random.Generator) -> np.ndarray:
    A = rng.normal(size=(3, 3))
    return A @ A.T + 0.1 * np.eye(3)


def test_inverse_solve_and_cholesky_match_numpy():
    rng = np.random.default_rng(0)
    for _ in range(50):
        S = _spd(rng)
        g = rng.normal(size=3)
        np.testing.assert_allclose(linalg.inv3_sym_matrix(S), np.linalg.inv(S), rtol=1e-10, atol=1e-12)
        inv, x = linalg.solve3_sym(S[0, 0], S[0, 1], S[0, 2], S[1, 1], S[1, 2], S[2, 2], *g)
        np.testing.assert_allclose(x, np.linalg.solve(S, g), rtol=1e-9, atol=1e-12)
        U = linalg.cholesky3_upper(S)
        np.testing.assert_allclose(U, np.linalg.cholesky(S).T, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(linalg.solve_upper3(U, g), np.linalg.solve(S, g), rtol=1e-9, atol=1e-12)
        w = rng.normal(size=3)
        np.testing.assert_allclose(linalg.skew(w) @ g, np.cross(w, g), atol=1e-14)


def test_element_wise_forms_match_the_scalar_ones():
    rng = np.random.default_rng(1)
    S = np.stack([_spd(rng) for _ in range(20)])
    entries = [S[:, 0, 0], S[:, 0, 1], S[:, 0, 2], S[:, 1, 1], S[:, 1, 2], S[:, 2, 2]]
    inv = linalg.inv3_sym_arrays(*entries)
    g = rng.normal(size=(3, 20))
    x = np.stack(linalg.apply3_sym_arrays(inv, *g), axis=1)
    np.testing.assert_allclose(x, np.linalg.solve(S, g.T[..., None])[..., 0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(linalg.skew_batch(g.T) @ g.T[..., None], np.zeros((20, 3, 1)), atol=1e-13)


@pytest.mark.parametrize("S", [np.zeros((3, 3)), np.diag([1.0, 1.0, 0.0]), np.ones((3, 3))])
def test_singular_matrices_are_reported(S):
    assert linalg.inv3_sym_matrix(S) is None
    assert linalg.solve3_sym(S[0, 0], S[0, 1], S[0, 2], S[1, 1], S[1, 2], S[2, 2], 1.0, 2.0, 3.0) is None
    assert linalg.cholesky3_upper(S) is None
    inv = linalg.inv3_sym_arrays(*(np.array([v]) for v in (S[0, 0], S[0, 1], S[0, 2], S[1, 1], S[1, 2], S[2, 2])))
    assert not np.isfinite(np.stack(inv)).all()
