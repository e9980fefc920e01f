"""Fuzz: the ballistic estimators' public entry points (estimate_ballistic, OnlineTracker,
estimates' state_at / crossing, crlb_crossing) with hostile arguments and messy tracks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import estim
from tests.conftest import K2, K3, TARGET_CAM2, TARGET_CAM3
from tests.fuzz._common import all_finite, arrays_like, fuzz_settings, nasty_scalars, outcome

T = np.arange(20) * 0.03
X0 = np.array([0.0, 0.0, 1.0, -6.30126038, -1.57531509, 3.75])
PLANE = estim.Plane.x_equals(-3.0)


@pytest.fixture(scope="module")
def rig() -> estim.StereoRig:
    cam2 = estim.Camera.look_at(K2, (1.0, -0.5, 1.1), TARGET_CAM2, (320, 240), name="cam2")
    cam3 = estim.Camera.look_at(K3, (1.0, 0.5, 1.1), TARGET_CAM3, (320, 240), name="cam3")
    return estim.StereoRig(cam2, cam3)


@pytest.fixture(scope="module")
def uv_true(rig) -> np.ndarray:
    p = np.array([estim.BallisticModel().propagate(X0, t)[:3] for t in T])
    return rig.project(p)


def _is_bool(v) -> bool:
    return isinstance(v, (bool, np.bool_))


@st.composite
def messy_tracks(draw, uv_true):
    """The thesis throw with noise, dropouts, outliers, clock offsets and truncation."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    uv = uv_true + rng.normal(scale=draw(st.sampled_from([0.0, 0.5, 3.0])), size=uv_true.shape)
    drop = rng.random(uv.shape[:2]) < draw(st.sampled_from([0.0, 0.2, 0.6, 1.0]))
    uv[drop] = np.nan
    n_out = draw(st.integers(0, 3))
    for i in rng.choice(20, n_out, replace=False):
        uv[i] += rng.normal(scale=80.0, size=(2, 2))
    t = T + draw(st.sampled_from([0.0, 1000.0, 1.7e9, -5.0]))
    n = draw(st.integers(1, 20))
    return estim.StereoTrack(t[:n], uv[:n])


METHODS = ["thesis", "lsq", "kf", "ekf", "ukf", "gtsam", "", "GTSAM", "bogus", None, 3]
ONLINE = ["isam2", "ekf", "ukf", "kf", "gtsam", "bogus", None]


@fuzz_settings(60)
@given(data=st.data(), method=st.sampled_from(METHODS),
       sigma=st.one_of(st.none(), st.just(0.5), nasty_scalars),
       g=st.one_of(st.just(9.82), nasty_scalars), drag=st.one_of(st.none(), st.booleans(), st.sampled_from(
           ["estimate", "fixed", 0.0, 0.01, -1.0, "bogus"])),
       q=st.one_of(st.just(0.0), st.just(1e-3), nasty_scalars))
def test_estimate_ballistic(count_case, rig, uv_true, data, method, sigma, g, drag, q):
    count_case()
    track = data.draw(messy_tracks(uv_true))
    ok, est = outcome(estim.estimate_ballistic, rig, track, method, sigma_px=sigma, g=g, drag=drag,
                      process_noise_q=q)
    if not ok:
        return
    for name, value in (("sigma_px", sigma), ("g", g), ("process_noise_q", q)):
        assert not _is_bool(value), f"{name}={value!r} accepted"
    assert not _is_bool(drag), f"drag={drag!r} accepted (a drag option is a number, a string or None)"
    assert all_finite(est.p_world) and all_finite(est.v_world), est
    t_mid = float(track.t_s[len(track.t_s) // 2])
    ok, (mean, cov) = outcome(est.state_at, t_mid)
    assert ok and all_finite(mean) and all_finite(cov)
    assert np.abs(np.asarray(cov)).max() > 0, f"sigma_px={sigma!r} gave an all-zero covariance"
    for bad in ("now", None, True, np.nan, [t_mid]):
        outcome(est.state_at, bad)
    outcome(est.crossing, PLANE)
    for bad in (None, "x", 3.0, (1, 0, 0)):
        outcome(est.crossing, bad)


def _online_run(rig, uv_true, method, sigma, updates):
    ok, tracker = outcome(estim.OnlineTracker, rig, method, sigma_px=sigma)
    if not ok:
        return
    assert not _is_bool(sigma), f"OnlineTracker(sigma_px={sigma!r}) accepted"
    for k in range(8):  # a good start, then hostile updates
        outcome(tracker.update, float(T[k]), uv_true[k])
    for t, z in updates:
        ok, est = outcome(tracker.update, t, z)
        if ok and est is not None:
            assert all_finite(est.p_world)
    outcome(lambda: tracker.estimate)


hostile_updates = st.lists(st.tuples(st.one_of(st.floats(0, 1), nasty_scalars),
                                     st.one_of(arrays_like((2, 2), st.floats(-100, 500)), nasty_scalars)), max_size=6)


@fuzz_settings(40)
@given(method=st.sampled_from(ONLINE), sigma=st.sampled_from([0.5, 2.0]), updates=hostile_updates)
def test_online_tracker_updates(count_case, rig, uv_true, method, sigma, updates):
    """Hostile update() calls (times, detections of every type) after a good start."""
    count_case()
    _online_run(rig, uv_true, method, sigma, updates)


@fuzz_settings(40)
@given(method=st.sampled_from(ONLINE), sigma=nasty_scalars)
def test_online_tracker_sigma(count_case, rig, uv_true, method, sigma):
    """Any sigma_px: refused with the library's error, or a tracker that runs on the thesis frames."""
    count_case()
    _online_run(rig, uv_true, method, sigma, [])


@fuzz_settings(60)
@given(t=st.one_of(st.just(T), arrays_like((20,), st.floats(0, 1))), state=arrays_like((6,), st.floats(-10, 10)),
       sigma=st.one_of(st.just(0.5), nasty_scalars), drag=st.one_of(st.just(0.0), nasty_scalars),
       detected=st.one_of(st.none(), st.just(np.ones((20, 2), bool)), arrays_like((20, 2))))
def test_crlb_crossing(count_case, rig, t, state, sigma, drag, detected):
    count_case()
    ok, c = outcome(estim.crlb_crossing, rig, t, state, sigma, PLANE, drag_k_per_m=drag, detected=detected)
    if ok:
        assert not _is_bool(sigma) and not _is_bool(drag), f"sigma_px={sigma!r} / drag_k_per_m={drag!r} accepted"
        assert all_finite(c.p_world) and all_finite(c.cov_p)


@pytest.fixture(scope="module")
def estimates(rig, uv_true):
    track = estim.StereoTrack(T, uv_true)
    return [estim.estimate_ballistic(rig, track, m) for m in ("gtsam", "gtsam_drag")]


@fuzz_settings(80)
@given(t=st.one_of(nasty_scalars, st.sampled_from([1e6, 1e300, -1e300, 0.3, "0.3", True, None, 1j, [0.3]]),
                   arrays_like((2,), st.floats(0, 1))),
       after=st.one_of(st.none(), nasty_scalars, st.sampled_from(["x", 1e300, 0.1])))
def test_state_at_and_crossing_take_no_wild_time_and_never_hang(count_case, estimates, t, after):
    """Every propagation is bounded: a time far from the estimate, or not a time, is refused at once."""
    count_case()
    for est in estimates:
        ok, value = outcome(est.state_at, t)
        if ok:
            assert not _is_bool(t) and not isinstance(t, (str, list, complex)), f"state_at({t!r}) accepted"
            assert abs(float(t) - est.t_s) <= 10.0
            assert all_finite(value[0]) and all_finite(value[1])
        ok, c = outcome(est.crossing, PLANE, after_t_s=after)
        if ok:
            assert after is None or (not _is_bool(after) and abs(float(after) - est.t_s) <= 10.0)
