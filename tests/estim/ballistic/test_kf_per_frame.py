"""The kf's per-frame fast paths give what the full paths give: the argument checks, the
state checks, the point gate's NIS, the filter's predict and update (filterpy's), the estimate."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

import estim
from estim.ballistic import tracker as tracker_module
from estim.ballistic.backends import kalman
from estim.ballistic.gating import nis3, nis3_between
from estim.ballistic.models import BallisticModel
from estim.ballistic.sensors import PixelModel, PointModel
from estim.ballistic.sensors import points as points_module
from estim.errors import InvalidInputError
from tests.conftest import thesis_throw


def _outcome(check, value):
    """What a check does with `value`: ("ok", the returned object) or ("error", its message)."""
    try:
        return "ok", check(value)
    except InvalidInputError as exc:
        return "error", str(exc)


def _covariances(rng):
    """Covariances a point check must accept or refuse: well and badly conditioned, singular,
    indefinite, asymmetric by one ulp, NaN / inf, of any scale."""
    out = []
    for cond in (1.0, 1e2, 1e4, 1e6, 1e9, 1e11, 1e13, 1e15, 1e17):
        for scale in (1e-30, 1e-6, 1.0, 1e100):
            Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            c = scale * (Q * np.array([1.0, cond ** -0.5, 1.0 / cond])) @ Q.T
            out.append(0.5 * (c + c.T))                      # exactly symmetric
    base = np.array([[4e-6, 1e-6, 2e-7], [1e-6, 5e-6, 3e-7], [2e-7, 3e-7, 9e-6]])
    asym = base.copy()
    asym[0, 1] = np.nextafter(asym[0, 1], 1.0)
    far = base.copy()
    far[0, 1] *= 2.0
    out += [base, asym, far, -base, np.zeros((3, 3)), np.diag([1e-6, 1e-6, 0.0]), np.diag([1.0, -1.0, -1.0]),
            np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), np.diag([1.0, 1.0, 1e-17]),
            np.array([[1.0, 1.0 - 1e-12, 0.0], [1.0 - 1e-12, 1.0, 0.0], [0.0, 0.0, 1.0]]), np.eye(3) * 1e300]
    for bad in (np.nan, np.inf, -np.inf):
        for idx in ((0, 0), (0, 1), (2, 1)):
            c = base.copy()
            c[idx] = bad
            out.append(c)
    return out


def test_the_point_covariance_fast_path_decides_as_the_full_check(monkeypatch):
    pm = PointModel(0.003)
    covs = _covariances(np.random.default_rng(3))
    fast = [_outcome(pm.check_cov, c) for c in covs]
    vouched = [c for c in covs if points_module._clearly_spd(c)]
    assert len(vouched) >= 12                                # the common covariances take the fast path
    for c in vouched:                                        # and numpy's check accepts what it vouches for
        assert np.allclose(c, c.T, rtol=1e-9, atol=1e-15) and np.linalg.eigvalsh(c)[0] > 0
    monkeypatch.setattr(points_module, "_clearly_spd", lambda c: False)
    full = [_outcome(pm.check_cov, c) for c in covs]
    assert [kind for kind, _ in fast] == [kind for kind, _ in full]
    for c, (kind, a), (_, b) in zip(covs, fast, full):
        assert (a is b is c) if kind == "ok" else a == b


def test_the_point_frame_fast_path_returns_what_the_full_check_returns():
    pm = PointModel(0.003)
    z = np.array([0.1, -0.2, 1.0])
    assert pm.check_frame(z) is z
    big = np.array([1e308, 1e308, 1.0])                      # a sum that overflows: the full check decides
    assert pm.check_frame(big) is big
    assert np.isnan(pm.check_frame(np.full(3, np.nan))).all()
    with pytest.raises(InvalidInputError, match="partly NaN"):
        pm.check_frame(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(InvalidInputError, match="inf"):
        pm.check_frame(np.array([np.inf, 0.0, 0.0]))
    with pytest.raises(InvalidInputError, match=r"shape \(3\)"):
        pm.check_frame(np.zeros(4))


def test_the_pixel_frame_fast_path_copies_and_checks(rig):
    sensor = PixelModel(rig, 0.5)
    uv = np.array([[100.0, 120.0], [1e308, 1e308]])
    out = sensor.check_frame(uv)
    assert out is not uv and np.array_equal(out, uv)
    missed = np.array([[100.0, 120.0], [np.nan, np.nan]])
    assert np.array_equal(sensor.check_frame(missed), missed, equal_nan=True)
    with pytest.raises(InvalidInputError, match="one NaN coordinate"):
        sensor.check_frame(np.array([[100.0, np.nan], [1.0, 2.0]]))
    with pytest.raises(InvalidInputError, match="inf"):
        sensor.check_frame(np.array([[100.0, np.inf], [1.0, 2.0]]))


def test_the_state_check_is_numpys():
    finite = tracker_module._all_finite
    x, P = np.ones(6), np.eye(6)
    assert finite(x, P) and finite(x, np.full((6, 6), 1e308))         # the sum overflows, the entries do not
    for bad in (np.nan, np.inf, -np.inf):
        for where in ("x", "P"):
            xb, Pb = x.copy(), P.copy()
            (xb if where == "x" else Pb).flat[4] = bad
            assert not finite(xb, Pb)
    assert finite([1.0, 2.0], [[1.0]]) and not finite([1.0, np.nan], [[1.0]])   # not arrays: numpy decides


def test_nis3_between_is_nis3_of_the_difference():
    rng = np.random.default_rng(5)
    for _ in range(200):
        z, p = rng.normal(size=3), rng.normal(size=3)
        A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
        P, R = A @ A.T, 1e-3 * (B @ B.T)
        assert nis3_between(z, p, P, R) == nis3(z - p, P + R)
        z32, R32 = z.astype(np.float32), R.astype(np.float32)     # not float64: numpy's own arithmetic
        assert nis3_between(z32, p, P, R32) == nis3(z32 - p, P + R32)
    assert nis3_between(np.zeros(3), np.zeros(3), np.zeros((3, 3)), np.zeros((3, 3))) == np.inf


@pytest.mark.parametrize("q", [0.0, 0.05])
def test_the_kf_backend_runs_filterpys_kalman_filter_equations(q):
    """predict and update are `KalmanFilter.predict` / `update` (with the backend's S^-1 hook), number for number."""
    rng = np.random.default_rng(11)
    x0 = np.array([0.0, 0.0, 1.0, -6.3, -1.6, 3.75])
    P0 = np.diag([1e-4] * 3 + [1e-2] * 3)
    P0[0, 4] = P0[4, 0] = 2e-4
    backend = kalman.KfBackend(x0, P0, BallisticModel(9.82), q, PointModel(0.003), record=False)
    ref = KalmanFilter(dim_x=7, dim_z=3)
    ref.inv = kalman._inv_spd3
    ref.x, ref.H = np.append(x0, -9.82), np.hstack([np.eye(3), np.zeros((3, 4))])
    ref.P = np.zeros((7, 7))
    ref.P[:6, :6] = P0
    for k in range(40):
        dt = 0.03 + 1e-17 * k                                # stamps' differences vary in the last bits
        backend.predict(dt)
        F, Q, _ = kalman._transition_and_noise(dt, q)
        ref.predict(F=F, Q=Q)
        assert np.array_equal(backend._kf.x, ref.x) and np.array_equal(backend._kf.P, ref.P)
        A = rng.normal(size=(3, 3))
        R = 1e-6 * (A @ A.T + np.eye(3))
        point = estim.ballistic.sensors.base.TriangulatedPoint(ref.x[:3] + rng.normal(0.0, 1e-3, 3), R, 0.0, 0)
        value = backend.update(None, np.ones(3, bool), point)
        assert value == nis3(point.p_world - ref.x[:3], ref.P[:3, :3] + R)
        ref.update(point.p_world, R=R)
        assert np.array_equal(backend._kf.x, ref.x) and np.array_equal(backend._kf.P, ref.P)


def test_online_kf_estimates_are_read_only_values_of_their_own():
    t = np.arange(20) * 0.03
    p = thesis_throw(t)
    tracker = estim.OnlineTracker(PointModel(0.003), "kf")
    estimates = [tracker.update(ti, pi) for ti, pi in zip(t, p)]
    est = estimates[10]
    mean, cov = est.mean.copy(), est.cov.copy()
    assert not (est.mean.flags.writeable or est.cov.flags.writeable)
    assert np.array_equal(est.cov, est.cov.T)
    filt = tracker.backend.filter._kf
    assert not (np.shares_memory(estimates[-1].mean, filt.x) or np.shares_memory(estimates[-1].cov, filt.P))
    assert np.array_equal(est.mean, mean) and np.array_equal(est.cov, cov)   # later frames left it alone
    with pytest.raises(ValueError):
        est.mean[0] = 1.0
