"""The flight model: eq. 1 and its Jacobians, the bounce map, and the rollout exact on simulated bounces."""

from __future__ import annotations

import numpy as np
import pytest

from estim.ballistic.motion import DEFAULT_G as G_MPS2
from estim.errors import InsufficientDataError, InvalidInputError
from estim.flights.ball import BALL_RADIUS_M, acceleration, acceleration_jacobians, propagate
from estim.flights.bounce import LinearBounce, bounce_frame
from estim.flights.rollout import rollout
from estim.flights.table import TableSurface


def _num_jac(f, x, eps):
    cols = []
    for j in range(x.shape[-1]):
        dx = np.zeros_like(x)
        dx[..., j] = eps[j]
        cols.append((f(x + dx) - f(x - dx)) / (2 * eps[j]))
    return np.stack(cols, -1)


def test_acceleration_jacobians_match_finite_differences():
    rng = np.random.default_rng(1)
    v = rng.normal(0, 4, (5, 3))
    th = np.c_[rng.uniform(0.05, 0.2, 5), rng.normal(0, 400, (5, 3))]
    da_dv, da_dth = acceleration_jacobians(v, th[:, 0], th[:, 1:])
    num_v = _num_jac(lambda x: acceleration(x, th[:, 0], th[:, 1:]), v, [1e-6] * 3)
    num_th = _num_jac(lambda t: acceleration(v, t[:, 0], t[:, 1:]), th, [1e-7, 1e-4, 1e-4, 1e-4])
    np.testing.assert_allclose(da_dv, num_v, atol=1e-7)
    np.testing.assert_allclose(da_dth, num_th, atol=1e-7)


def test_sensitivities_match_finite_differences():
    s0 = np.array([[0.1, -1.2, 0.3, 0.2, 4.5, 1.5], [0.0, 1.0, 0.3, -0.3, -4.0, 2.0]])
    th = np.array([[0.13, -400.0, 50.0, 100.0], [0.1, 300.0, -20.0, 50.0]])
    t = np.array([[0.01, 0.05, 0.1, 0.1], [-0.02, -0.03, 0.04, 0.09]])  # forwards, backwards, padded
    s, phi = propagate(s0, th, t, sensitivities=True)
    x = np.c_[s0, th]
    num = _num_jac(lambda y: propagate(y[:, :6], y[:, 6:], t)[0], x, [1e-6] * 7 + [1e-3] * 3)
    np.testing.assert_allclose(phi, num, atol=1e-7)


def test_free_fall_is_a_parabola():
    s0 = np.array([[0.0, -1.0, 0.3, 0.5, 4.0, 2.0]])
    t = np.linspace(0.0, 0.5, 7)
    s, _ = propagate(s0, np.zeros((1, 4)), t)
    expect = s0[0, :3] + np.outer(t, s0[0, 3:]) - 0.5 * G_MPS2 * np.outer(t**2, [0, 0, 1])
    np.testing.assert_allclose(s[0, :, :3], expect, atol=1e-12)


def test_magnus_pushes_topspin_down():
    """omega along -x for a ball flying +y (topspin): omega x v points down."""
    a = acceleration(np.array([[0.0, 5.0, 0.0]]), np.zeros(1), np.array([[-400.0, 0.0, 0.0]]))
    assert a[0, 2] < -G_MPS2


def test_physical_bounce_restitution_and_rolling():
    """kappa = 2/5 ends the slip of a hollow sphere's contact point (it rolls off, eq. 2)."""
    b = LinearBounce.physical(0.9, 0.4)
    v_in = np.array([[1.0, 4.0, -3.0]])
    w_in = np.array([[-300.0, 50.0, 20.0]])
    v_out, w_out = b.apply(v_in, w_in)
    assert v_out[0, 2] == pytest.approx(2.7)
    slip = v_out[0] + np.cross(w_out[0], [0.0, 0.0, -BALL_RADIUS_M])
    assert np.abs(slip[:2]).max() < 1e-12
    assert w_out[0, 2] == pytest.approx(20.0)
    with pytest.raises(InvalidInputError, match="restitution"):
        LinearBounce.physical(1.2, 0.4)


def test_bounce_map_is_heading_invariant():
    b = LinearBounce.physical(0.9, 0.3)
    rot = bounce_frame(np.array([[np.cos(1.0), np.sin(1.0), 0.0]]))[0]
    v, w = np.array([[0.0, 4.0, -3.0]]), np.array([[-300.0, 0.0, 10.0]])
    rz = np.array([[np.cos(0.7), -np.sin(0.7), 0], [np.sin(0.7), np.cos(0.7), 0], [0, 0, 1]])
    vo, wo = b.apply(v, w)
    vo2, wo2 = b.apply(v @ rz.T, w @ rz.T)
    np.testing.assert_allclose(vo2, vo @ rz.T, atol=1e-12)
    np.testing.assert_allclose(wo2, wo @ rz.T, atol=1e-9)
    assert np.allclose(rot @ rot.T, np.eye(3))


def test_fit_recovers_a_simulated_bounce_map_exactly():
    rng = np.random.default_rng(2)
    truth = LinearBounce.physical(0.88, 0.3)
    v_in = np.c_[rng.normal(0, 1, 40), rng.normal(0, 4, 40), rng.uniform(-4, -2, 40)]
    w_in = rng.normal(0, 300, (40, 3))
    v_out, w_out = truth.apply(v_in, w_in)
    fit = LinearBounce.fit(v_in, w_in, v_out, w_out, ridge=0.0)
    cols = [0, 2, 3, 4, 5, 6]  # column 1 multiplies v_s, zero in the bounce frame by definition
    np.testing.assert_allclose(fit.a_v[:, cols], truth.a_v[:, cols], atol=1e-9)
    np.testing.assert_allclose(fit.a_w[:, cols], truth.a_w[:, cols], atol=1e-9)
    v_new = np.c_[rng.normal(0, 1, 5), rng.normal(0, 4, 5), rng.uniform(-4, -2, 5)]
    w_new = rng.normal(0, 300, (5, 3))
    for got, want in zip(fit.apply(v_new, w_new), truth.apply(v_new, w_new), strict=True):
        np.testing.assert_allclose(got, want, atol=1e-9)
    assert np.abs(fit.cov_v_out).max() < 1e-18
    with pytest.raises(InsufficientDataError):
        LinearBounce.fit(v_in[:5], w_in[:5], v_out[:5], w_out[:5])


def test_rollout_exact_on_a_simulated_bounce():
    """Gravity only (no drag, and no Magnus force from the spin the bounce gives), a tilted table
    and the physical map: the bounce and the crossing after it in closed form."""
    table = TableSurface(np.array([0.04, -0.05, -0.02]))
    bounce = LinearBounce.physical(0.9, 0.3)
    s0 = np.array([[0.1, -1.2, 0.45, 0.3, 4.0, 0.5]])
    out = rollout(s0, np.zeros((1, 4)), table, bounce, z_cross_m=0.25, k_magnus=0.0)
    p0, v0 = s0[0, :3], s0[0, 3:]
    # gap(t) = z(t) - c0 - c1 x(t) - c2 y(t): a quadratic in t
    c0, c1, c2 = table.coef
    a2, a1 = -0.5 * G_MPS2, v0[2] - c1 * v0[0] - c2 * v0[1]
    a0 = p0[2] - c0 - c1 * p0[0] - c2 * p0[1]
    t_b = max(np.roots([a2, a1, a0]).real)
    p_b = p0 + v0 * t_b - 0.5 * G_MPS2 * t_b**2 * np.array([0, 0, 1])
    v_b = v0 - G_MPS2 * t_b * np.array([0, 0, 1])
    v_o, _ = bounce.apply(v_b[None], np.zeros((1, 3)))
    t_c = min(r for r in np.roots([-0.5 * G_MPS2, v_o[0, 2], p_b[2] - 0.25]).real if r > 0)  # rising
    p_c = p_b + v_o[0] * t_c - 0.5 * G_MPS2 * t_c**2 * np.array([0, 0, 1])
    assert out.t_bounce_s[0] == pytest.approx(t_b, abs=1e-12)
    np.testing.assert_allclose(out.p_bounce[0], p_b, atol=1e-12)
    np.testing.assert_allclose(out.v_out[0], v_o[0], atol=1e-12)
    assert out.t_cross_s[0] == pytest.approx(t_b + t_c, abs=1e-12)
    np.testing.assert_allclose(out.p_cross[0], p_c, atol=1e-11)


def test_rollout_with_drag_and_spin_converges_with_the_step():
    table = TableSurface.level(0.02)
    bounce = LinearBounce.physical(0.9, 0.3)
    s0 = np.array([[0.0, -1.2, 0.4, 0.2, 5.0, 1.0]])
    th = np.array([[0.14, -450.0, 30.0, 80.0]])
    coarse = rollout(s0, th, table, bounce, z_cross_m=0.25)
    fine = rollout(s0, th, table, bounce, z_cross_m=0.25, step_s=0.001)
    np.testing.assert_allclose(coarse.p_cross, fine.p_cross, atol=1e-6)
    assert coarse.t_cross_s[0] == pytest.approx(fine.t_cross_s[0], abs=1e-7)


def test_table_fit_recovers_a_plane():
    rng = np.random.default_rng(3)
    xy = rng.uniform(-0.8, 0.8, (30, 2))
    p = np.c_[xy, 0.03 - 0.05 * xy[:, 0] + 0.01 * xy[:, 1]]
    t = TableSurface.fit(p)
    np.testing.assert_allclose(t.coef, [0.03, -0.05, 0.01], atol=1e-12)
    assert t.gap(np.array([0.0, 0.0, 0.05])) == pytest.approx(0.02)
    with pytest.raises(InsufficientDataError):
        TableSurface.fit(p[:2])
