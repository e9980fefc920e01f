"""Plane crossings: the thesis's numbers, drag, delta-method covariance against an unscented transform."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, unscented_transform

from estim.ballistic.crossing import crossing_of_state
from estim.ballistic.estimate import BallisticEstimate
from estim.ballistic.models import BallisticModel
from estim.errors import GeometryError
from estim.geometry.plane import Plane

X0 = np.array([0.0, 0.0, 1.0, -6.30126038, -1.57531509, 3.75])
PLANE = Plane.x_equals(-3.0)


def test_nominal_thesis_crossing():
    """docs/sources.md (Lund 2002): t_p ~ 0.476 s, crossing ~ (-3, -0.75, 1.672) m."""
    c = crossing_of_state(BallisticModel(9.82), 0.0, X0, np.zeros((6, 6)), PLANE)
    assert c.t_s == pytest.approx(3.0 / 6.30126038, rel=1e-12)
    np.testing.assert_allclose(c.p_world, [-3.0, -0.75, 1.672], atol=2e-3)


def test_crossing_from_a_later_or_passed_state():
    m = BallisticModel(9.82)
    ref = crossing_of_state(m, 0.0, X0, np.zeros((6, 6)), PLANE)
    x_late = m.propagate(X0, 0.57)
    est = BallisticEstimate("test", 0.57, x_late, np.eye(6) * 1e-6, m, t_first_s=0.0)
    c = est.crossing(PLANE)
    assert c.t_s == pytest.approx(ref.t_s, abs=1e-12)
    np.testing.assert_allclose(c.p_world, ref.p_world, atol=1e-12)
    with pytest.raises(GeometryError, match="never crosses"):
        est.crossing(PLANE, after_t_s=0.57)


def test_drag_crossing_matches_dense_integration():
    m = BallisticModel(9.82, 0.0204)
    c = crossing_of_state(m, 0.0, X0, np.zeros((6, 6)), PLANE)
    x = m.propagate(X0, c.t_s)
    assert x[0] == pytest.approx(-3.0, abs=1e-10)
    free = crossing_of_state(BallisticModel(9.82), 0.0, X0, np.zeros((6, 6)), PLANE)
    assert c.t_s > free.t_s  # drag slows the ball down


@pytest.mark.parametrize("k", [0.0, 0.0204])
def test_delta_method_matches_unscented_transform(k):
    model = BallisticModel(9.82, k)
    cov = np.diag([2e-3, 1e-3, 1e-3, 2e-2, 1e-2, 1e-2]) ** 2
    c = crossing_of_state(model, 0.0, X0, cov, PLANE)
    points = MerweScaledSigmaPoints(6, alpha=1e-2, beta=2.0, kappa=0.0)
    sigmas = points.sigma_points(X0, cov)
    out = []
    for s in sigmas:
        ci = crossing_of_state(model, 0.0, s, np.zeros((6, 6)), PLANE)
        out.append(np.append(ci.p_world, ci.t_s))
    mean_ut, cov_ut = unscented_transform(np.array(out), points.Wm, points.Wc)
    np.testing.assert_allclose(c.cov_pt, cov_ut, rtol=2e-3, atol=1e-12)
    # the means differ by the second-order bias the delta method ignores (~2e-5 m here)
    np.testing.assert_allclose(np.append(c.p_world, c.t_s), mean_ut, atol=5e-5)


def test_estimated_drag_enters_the_covariance():
    model = BallisticModel(9.82)
    cov7 = np.diag([1e-3] * 3 + [1e-2] * 3 + [5e-3]) ** 2
    est = BallisticEstimate("ukf", 0.0, X0, cov7[:6, :6], model, drag_k_per_m=0.02, cov_full=cov7)
    with_k = est.crossing(PLANE)
    without = BallisticEstimate("ukf", 0.0, X0, cov7[:6, :6], model.with_drag(0.02)).crossing(PLANE)
    assert with_k.t_s == pytest.approx(without.t_s, abs=1e-9)
    assert np.trace(with_k.cov_p) > np.trace(without.cov_p)


def test_state_at_propagates_covariance():
    m = BallisticModel(9.82)
    est = BallisticEstimate("test", 0.0, X0, np.eye(6) * 1e-4, m)
    mean, cov = est.state_at(0.3)
    np.testing.assert_allclose(mean, m.propagate(X0, 0.3))
    assert cov[0, 0] == pytest.approx(1e-4 * (1 + 0.3**2))


def test_ball_moving_away_never_crosses():
    x = X0.copy()
    x[3] = 6.3
    with pytest.raises(GeometryError, match="never crosses"):
        crossing_of_state(BallisticModel(9.82), 0.0, x, np.zeros((6, 6)), PLANE)


def test_a_crossing_behind_a_bounce_the_forward_flight_does_not_retrace_is_refused():
    """A wild state (a 25 Hz one-camera batch that did not converge): carried back to its first
    frame it meets the table sliding at 50 m/s, a bounce that carrying it forward again does not
    retrace, so the root found forward from the first frame (y = 1.67 m) and the point carried
    from the state differ by metres. Refused; never a point off the plane."""
    from estim.ballistic.motion.table import Table

    magnus = BallisticModel(9.82, 0.0, magnus_k=5.585e-3, table=Table.level(0.76))
    x = np.array([-4.650205027949047, -5.475709392250191, 3.769830465523379, -12.098530018213342,
                  -18.439326059083808, 8.662256181578568, 0.09509939372865775, -265.9548355475303,
                  -260.4642074370386, 315.56782634434546])
    plane = Plane(np.array([0.0, 1.67, 0.0]), np.array([0.0, 1.0, 0.0]))
    with pytest.raises(GeometryError, match="does not retrace"):
        crossing_of_state(magnus, 0.4, x, np.eye(10) * 1e-4, plane, after_t_s=0.0)
    # ahead only: no crossing (the ball flies away from the plane)
    with pytest.raises(GeometryError, match="never crosses"):
        crossing_of_state(magnus, 0.4, x, np.eye(10) * 1e-4, plane)
    # a state of a real flight, carried back through its own bounce: on the plane
    c = crossing_of_state(magnus, 0.0, np.array([0.05, -1.5, 1.0, 0.2, 5.0, 1.0, 0.14, -300.0, 20.0, 30.0]),
                          np.eye(10) * 1e-6, plane)
    assert abs(c.p_world[1] - 1.67) < 1e-6       # (the root and the point: one path, two RK4 step grids)
