"""The flight model: eq. 1 and its Jacobians, the bounce map, and the rollout exact on simulated bounces."""

from __future__ import annotations

import numpy as np
import pytest

from estim.ballistic.motion import DEFAULT_G as G_MPS2
from estim.ballistic.motion.bounce import LinearBounce, bounce_frame
from estim.ballistic.motion.table import Table
from estim.errors import InsufficientDataError, InvalidInputError
from estim.flights.ball import BALL_RADIUS_M, acceleration, acceleration_jacobians, propagate
from estim.flights.rollout import rollout

UNBOUNDED = (np.inf, np.inf)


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
    v_out, w_out = b.local_batch(v_in, w_in)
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
    vo, wo = b.local_batch(v, w)
    vo2, wo2 = b.local_batch(v @ rz.T, w @ rz.T)
    np.testing.assert_allclose(vo2, vo @ rz.T, atol=1e-12)
    np.testing.assert_allclose(wo2, wo @ rz.T, atol=1e-9)
    assert np.allclose(rot @ rot.T, np.eye(3))


def test_fit_recovers_a_simulated_bounce_map_exactly():
    rng = np.random.default_rng(2)
    truth = LinearBounce.physical(0.88, 0.3)
    v_in = np.c_[rng.normal(0, 1, 40), rng.normal(0, 4, 40), rng.uniform(-4, -2, 40)]
    w_in = rng.normal(0, 300, (40, 3))
    v_out, w_out = truth.local_batch(v_in, w_in)
    fit = LinearBounce.fit(v_in, w_in, v_out, w_out, ridge=0.0)
    cols = [0, 2, 3, 4, 5, 6]  # column 1 multiplies v_s, zero in the bounce frame by definition
    np.testing.assert_allclose(fit.a_v[:, cols], truth.a_v[:, cols], atol=1e-9)
    np.testing.assert_allclose(fit.a_w[:, cols], truth.a_w[:, cols], atol=1e-9)
    v_new = np.c_[rng.normal(0, 1, 5), rng.normal(0, 4, 5), rng.uniform(-4, -2, 5)]
    w_new = rng.normal(0, 300, (5, 3))
    for got, want in zip(fit.local_batch(v_new, w_new), truth.local_batch(v_new, w_new), strict=True):
        np.testing.assert_allclose(got, want, atol=1e-9)
    assert np.abs(fit.cov_v_out).max() < 1e-18
    with pytest.raises(InsufficientDataError):
        LinearBounce.fit(v_in[:5], w_in[:5], v_out[:5], w_out[:5])


def _tilted_table(bounce, c0=0.04, c1=-0.05, c2=-0.02):
    """An unbounded table whose contact plane (ball centres at contact) is z = c0 + c1 x + c2 y."""
    n = np.array([-c1, -c2, 1.0]) / np.linalg.norm([-c1, -c2, 1.0])
    return Table(np.array([0.0, 0.0, c0]) - BALL_RADIUS_M * n, n, UNBOUNDED, bounce=bounce)


def test_rollout_exact_on_a_simulated_bounce():
    """Gravity only (no drag, and no Magnus force from the spin the bounce gives), a tilted table
    and the physical map in its frame: the bounce and the crossing after it in closed form."""
    bounce = LinearBounce.physical(0.9, 0.3)
    table = _tilted_table(bounce)
    s0 = np.array([[0.1, -1.2, 0.45, 0.3, 4.0, 0.5]])
    out = rollout(s0, np.zeros((1, 4)), table, z_cross_m=0.25, k_magnus=0.0)
    p0, v0 = s0[0, :3], s0[0, 3:]
    # gap(t) = n . p(t) - d: a quadratic in t
    n, d = table.normal, table.contact_offset_m
    a2, a1, a0 = -0.5 * G_MPS2 * n[2], v0 @ n, p0 @ n - d
    t_b = max(np.roots([a2, a1, a0]).real)
    p_b = p0 + v0 * t_b - 0.5 * G_MPS2 * t_b**2 * np.array([0, 0, 1])
    v_b = v0 - G_MPS2 * t_b * np.array([0, 0, 1])
    v_o = table.axes @ bounce.local(table.axes.T @ v_b, np.zeros(3))[0]   # the bounce in the table frame
    assert v_o @ n == pytest.approx(-0.9 * (v_b @ n), abs=1e-12)          # restitution along the table's normal
    v_o = v_o[None]
    t_c = min(r for r in np.roots([-0.5 * G_MPS2, v_o[0, 2], p_b[2] - 0.25]).real if r > 0)  # rising
    p_c = p_b + v_o[0] * t_c - 0.5 * G_MPS2 * t_c**2 * np.array([0, 0, 1])
    assert out.t_bounce_s[0] == pytest.approx(t_b, abs=1e-12)
    np.testing.assert_allclose(out.p_bounce[0], p_b, atol=1e-12)
    np.testing.assert_allclose(out.v_out[0], v_o[0], atol=1e-12)
    assert out.t_cross_s[0] == pytest.approx(t_b + t_c, abs=1e-12)
    np.testing.assert_allclose(out.p_cross[0], p_c, atol=1e-11)


def test_rollout_with_drag_and_spin_converges_with_the_step():
    table = Table.level(0.0, UNBOUNDED)
    bounce = LinearBounce.physical(0.9, 0.3)
    s0 = np.array([[0.0, -1.2, 0.4, 0.2, 5.0, 1.0]])
    th = np.array([[0.14, -450.0, 30.0, 80.0]])
    coarse = rollout(s0, th, table, bounce, z_cross_m=0.25)
    fine = rollout(s0, th, table, bounce, z_cross_m=0.25, step_s=0.001)
    np.testing.assert_allclose(coarse.p_cross, fine.p_cross, atol=1e-6)
    assert coarse.t_cross_s[0] == pytest.approx(fine.t_cross_s[0], abs=1e-7)


def test_table_fit_recovers_a_plane():
    """Ball centres at contact on z = 0.03 - 0.05 x + 0.01 y: the fitted table's contact plane is that
    plane, the playing surface a radius below it along the normal."""
    rng = np.random.default_rng(3)
    xy = rng.uniform(-0.8, 0.8, (30, 2))
    p = np.c_[xy, 0.03 - 0.05 * xy[:, 0] + 0.01 * xy[:, 1]]
    t = Table.fit(p, size_m=None, ball_centres=True, ball_radius_m=BALL_RADIUS_M)
    n = np.array([0.05, -0.01, 1.0]) / np.linalg.norm([0.05, -0.01, 1.0])
    np.testing.assert_allclose(t.normal, n, atol=1e-12)
    np.testing.assert_allclose(t.gap(p), 0.0, atol=1e-12)
    assert t.gap(np.array([0.0, 0.0, 0.05])) == pytest.approx(0.02 * n[2])   # the distance along the normal
    assert not t.bounded
    with pytest.raises(InsufficientDataError):
        Table.fit(p[:2], size_m=None, ball_centres=True)


def test_table_fit_matches_the_height_regression_on_near_level_bounces():
    """On bounces like the data's (a plane a few degrees off level, millimetres of scatter), the
    orthogonal fit and a height regression z = c0 + c1 x + c2 y give the same contact plane
    to a small fraction of the scatter."""
    rng = np.random.default_rng(4)
    xy = np.c_[rng.normal(0.0, 0.2, 130), rng.normal(0.0, 0.7, 130)]
    p = np.c_[xy, 0.04 - 0.05 * xy[:, 0] - 0.017 * xy[:, 1] + rng.normal(0.0, 0.006, 130)]
    t = Table.fit(p, size_m=None, ball_centres=True)
    a = np.c_[np.ones(len(p)), xy]
    coef = np.linalg.lstsq(a, p[:, 2], rcond=None)[0]
    grid = np.c_[rng.uniform(-0.76, 0.76, (50, 2)), np.zeros(50)]
    grid[:, 2] = np.c_[np.ones(50), grid[:, :2]] @ coef            # points of the regression's plane
    assert np.abs(t.gap(grid)).max() < 0.05 * 0.006


def test_rollout_bounces_with_the_tables_own_model_and_refuses_noise_it_cannot_take():
    """Without a `bounce`, the rollout uses ``table.bounce`` (here the physical model); the
    bounce-frame noise of the sigma points is for a `LinearBounce` only."""
    from estim.ballistic.motion.bounce import PhysicalBounce

    table = Table.level(0.0, UNBOUNDED, bounce=PhysicalBounce())
    s0 = np.array([[0.0, -1.2, 0.4, 0.2, 5.0, 1.0]])
    out = rollout(s0, np.zeros((1, 4)), table, z_cross_m=0.25, k_magnus=0.0)
    v_want, _ = PhysicalBounce().local(out.v_in[0], np.zeros(3), BALL_RADIUS_M)
    np.testing.assert_allclose(out.v_out[0], v_want, atol=1e-12)
    with pytest.raises(InvalidInputError, match="bounce_noise_v"):
        rollout(s0, np.zeros((1, 4)), table, z_cross_m=0.25, bounce_noise_v=np.zeros((1, 3)))
