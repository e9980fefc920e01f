"""Cameras without a shared clock (`estim.ballistic.clock`): the offsets estimated in the batch graph
and in ISAM2, their bound, the epipolar start, known offsets, and the errors of bad arguments."""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim.ballistic import OnlineTracker, crlb_time_offsets, estimate_ballistic
from estim.ballistic.clock import ClockAligner, check_clock, initial_time_offsets, shifted_track
from estim.ballistic.models import BallisticModel
from estim.evaluation.metrics import consistency
from estim.io.detections import CameraDetections, PixelDetections

K = np.array([[800.0, 0.0, 640.0], [0.0, 800.0, 360.0], [0.0, 0.0, 1.0]])
CAMS = (estim.Camera.look_at(K, (0.0, -4.0, 1.5), (0.0, 1.0, 1.2), (1280, 720), name="a"),
        estim.Camera.look_at(K, (3.5, -1.0, 1.8), (0.0, 1.0, 1.2), (1280, 720), name="b"))
RIG = estim.Rig(list(CAMS))
X0 = np.array([-0.5, 0.0, 1.0, 3.0, 2.0, 3.0])       # [p [m], v [m/s]] at t = 0
T_FRAMES = np.arange(0.0, 0.6, 1.0 / 50.0)           # camera a's exposures, 50 Hz
LAG_S = 0.007                                         # camera b exposes 7 ms after a
PLANE = estim.Plane.x_equals(1.0)
MODEL = BallisticModel()


def unsynced_track(delta_b_s: float, rng: np.random.Generator, sigma_px: float = 0.5):
    """(track on the cameras' own clocks, true exposure times (N,), detected (N, 2)): camera b
    exposes `LAG_S` after a and its stamps + `delta_b_s` are the reference clock's."""
    t_a, t_b = T_FRAMES, T_FRAMES + LAG_S
    uv_a = CAMS[0].project(np.array([MODEL.propagate(X0, t)[:3] for t in t_a]))
    uv_b = CAMS[1].project(np.array([MODEL.propagate(X0, t)[:3] for t in t_b]))
    n = t_a.size
    files = PixelDetections((CameraDetections("a", t_a, uv_a + sigma_px * rng.standard_normal((n, 2))),
                             CameraDetections("b", t_b - delta_b_s, uv_b + sigma_px * rng.standard_normal((n, 2)))))
    t_true = np.concatenate([t_a, t_b])
    detected = np.zeros((2 * n, 2), bool)
    detected[:n, 0] = detected[n:, 1] = True
    o = np.argsort(t_true)
    return files.pixel_track(RIG), t_true[o], detected[o]      # stamps that coincide are one frame


def test_shifted_track_puts_each_camera_on_the_reference_clock():
    track, t_true, _ = unsynced_track(0.012, np.random.default_rng(0))
    moved = shifted_track(track, [0.0, 0.012])
    assert np.allclose(moved.t_s, t_true)
    assert (np.isnan(moved.uv_px).any(axis=2).sum(axis=1) == 1).all()       # one camera per frame
    same = shifted_track(track, [0.0, 0.0])
    assert np.array_equal(same.t_s, track.t_s)


def test_epipolar_start_finds_the_offset_to_a_few_ms():
    rng = np.random.default_rng(1)
    for delta in (-0.018, -0.004, 0.011):
        track, _, _ = unsynced_track(delta, rng)
        base = initial_time_offsets(RIG, track, 0.02)
        assert base[0] == 0.0 and abs(base[1] - delta) < 0.003, (delta, base)


def test_epipolar_start_is_zero_when_a_camera_has_too_few_detections():
    track, _, _ = unsynced_track(0.01, np.random.default_rng(2))
    uv = np.array(track.uv_px)
    seen_b = np.flatnonzero(~np.isnan(uv[:, 1]).any(axis=1))
    uv[seen_b[3:], 1] = np.nan
    assert initial_time_offsets(RIG, estim.PixelTrack(track.t_s, uv), 0.02)[1] == 0.0


def test_batch_offsets_are_consistent_and_near_their_bound():
    """30 seeded flights: the offset's NEES inside its 99 % interval, its RMSE within 1.3x the bound;
    the crossing's NEES too."""
    rng = np.random.default_rng(3)
    d_err, d_nees, c_nees, bounds = [], [], [], []
    truth = estim.crlb_crossing(RIG, T_FRAMES, X0, 0.5, PLANE)
    for _ in range(30):
        delta = rng.uniform(-0.02, 0.02)
        track, t_true, detected = unsynced_track(delta, rng)
        est = estimate_ballistic(RIG, track, "gtsam", sigma_px=0.5, time_offsets="estimate")
        off = est.time_offsets
        assert off.names == ("a", "b") and off.offsets_s[0] == 0.0 and off.cov_s2[0, 0] == 0.0
        e = off.offsets_s[1] - delta
        d_err.append(e)
        d_nees.append(e**2 / off.cov_s2[1, 1])
        c = est.crossing(PLANE)
        ec = c.p_world - truth.p_world
        B = PLANE.basis()
        c_nees.append(float((ec @ B) @ np.linalg.solve(B.T @ c.cov_p @ B, ec @ B)))
        bounds.append(crlb_time_offsets(RIG, t_true, X0, 0.5, detected=detected, t_state_s=0.0,
                                        time_offset_sd_s=0.02)[1, 1])
    assert consistency(d_nees, 1, 0.99).inside, np.mean(d_nees)
    assert consistency(c_nees, 2, 0.99).inside, np.mean(c_nees)
    assert np.sqrt(np.mean(np.square(d_err))) < 1.3 * np.sqrt(np.mean(bounds))


def test_isam2_ends_where_the_batch_does():
    track, _, _ = unsynced_track(-0.013, np.random.default_rng(4))
    batch = estimate_ballistic(RIG, track, "gtsam", sigma_px=0.5, time_offsets="estimate")
    tracker = OnlineTracker(RIG, "isam2", sigma_px=0.5, time_offsets="estimate")
    firsts = [tracker.update(t, z) for t, z in zip(track.t_s, track.uv_px)]
    assert firsts[0] is None                                  # the first frames wait for the offsets' start
    tracker.flush()
    online = tracker.refine(2)
    # the last frame's time is its stamp + the start offset, which differ (the online start saw fewer frames)
    assert online.t_s == pytest.approx(batch.t_s, abs=0.003)
    assert online.time_offsets.offsets_s[1] == pytest.approx(batch.time_offsets.offsets_s[1], abs=2e-6)
    assert np.sqrt(online.time_offsets.cov_s2[1, 1]) == pytest.approx(np.sqrt(batch.time_offsets.cov_s2[1, 1]),
                                                                       rel=0.02)
    assert np.allclose(online.state_at(batch.t_s)[0][:3], batch.mean[:3], atol=2e-4)


def test_known_offsets_are_the_stamps_moved():
    delta = 0.009
    track, _, _ = unsynced_track(delta, np.random.default_rng(5))
    for method in ("gtsam", "ukf", "ekf"):
        a = estimate_ballistic(RIG, track, method, sigma_px=0.5, time_offsets=[0.0, delta])
        b = estimate_ballistic(RIG, shifted_track(track, [0.0, delta]), method, sigma_px=0.5, time_offsets="zero")
        assert np.allclose(a.mean, b.mean) and a.time_offsets.as_dict() == {"a": 0.0, "b": delta}
        assert not a.time_offsets.sd_s.any()


def test_ignored_offsets_leave_the_estimate_off():
    track, _, _ = unsynced_track(0.015, np.random.default_rng(6))
    truth = estim.crlb_crossing(RIG, T_FRAMES, X0, 0.5, PLANE)
    est = estimate_ballistic(RIG, track, "gtsam", sigma_px=0.5, time_offsets="zero")
    good = estimate_ballistic(RIG, track, "gtsam", sigma_px=0.5, time_offsets="estimate")
    bad_err = np.linalg.norm(est.crossing(PLANE).p_world - truth.p_world)
    good_err = np.linalg.norm(good.crossing(PLANE).p_world - truth.p_world)
    assert bad_err > 5 * good_err


def test_the_bound_with_estimated_offsets_is_never_below_the_known_one():
    _, t_true, detected = unsynced_track(0.0, np.random.default_rng(7))
    known = estim.crlb_crossing(RIG, t_true, X0, 0.5, PLANE, detected=detected, t_state_s=0.0)
    free = estim.crlb_crossing(RIG, t_true, X0, 0.5, PLANE, detected=detected, t_state_s=0.0,
                               estimate_time_offsets=True)
    tight = estim.crlb_crossing(RIG, t_true, X0, 0.5, PLANE, detected=detected, t_state_s=0.0,
                                estimate_time_offsets=True, time_offset_sd_s=1e-9)
    assert np.trace(free.cov_p) >= np.trace(known.cov_p)
    assert np.trace(tight.cov_p) == pytest.approx(np.trace(known.cov_p), rel=1e-6)
    with pytest.raises(estim.InvalidInputError, match="two cameras or more"):
        crlb_time_offsets(estim.Rig([CAMS[0]]), t_true, X0, 0.5)


@pytest.mark.parametrize("value, message", [
    ("soon", "time_offsets must be None, 'zero', 'estimate'"),
    ([0.0, "0.01"], "time_offsets must be numbers"),
    ([0.0, True], "time_offsets must be numbers"),
    ([0.0, 12.0], "seconds, not milliseconds"),
    ([0.0], "time_offsets"),
    ([0.0, float("nan")], "time_offsets"),
])
def test_bad_time_offsets_are_clear_errors(value, message):
    track, _, _ = unsynced_track(0.0, np.random.default_rng(8))
    with pytest.raises(estim.InvalidInputError, match=message):
        estimate_ballistic(RIG, track, "gtsam", time_offsets=value)


def test_what_cannot_estimate_offsets_says_so():
    track, _, _ = unsynced_track(0.0, np.random.default_rng(9))
    with pytest.raises(estim.InvalidInputError, match="use method 'gtsam'"):
        estimate_ballistic(RIG, track, "ukf", time_offsets="estimate")
    with pytest.raises(estim.InvalidInputError, match="'isam2' smoother"):
        OnlineTracker(RIG, "fixed_lag", time_offsets="estimate")
    with pytest.raises(estim.InvalidInputError, match="two cameras or more"):
        estimate_ballistic(estim.Rig([CAMS[0]]), estim.PixelTrack(T_FRAMES, np.zeros((T_FRAMES.size, 1, 2))),
                           "gtsam", time_offsets="estimate")
    with pytest.raises(estim.InvalidInputError, match="3-D points carry one clock"):
        estimate_ballistic(estim.PointModel(0.003), estim.PointTrack(T_FRAMES, np.zeros((T_FRAMES.size, 3))),
                           "gtsam", time_offsets="estimate")
    with pytest.raises(estim.InvalidInputError, match="time_offset_sd_s"):
        estimate_ballistic(RIG, track, "gtsam", time_offsets="estimate", time_offset_sd_s=5.0)


def test_the_aligner_releases_frames_in_time_order_and_flushes_the_rest():
    option = check_clock([0.0, -0.012], 0.02, 2)

    class Backend:
        def set_clock(self, setup):
            pass

    aligner = ClockAligner(RIG, option, Backend())
    track, _, _ = unsynced_track(-0.012, np.random.default_rng(10))
    out = []
    for t, z in zip(track.t_s, track.uv_px):
        out += aligner.push(float(t), np.array(z))
    held = aligner.flush()
    times = [t for t, _, _ in out + held]
    assert np.all(np.diff(times) > 0) and len(times) == len(track.t_s)
    assert len(held) <= 2                                     # at most the offsets' spread held back
    with pytest.raises(estim.InvalidInputError, match="increase strictly"):
        aligner.push(0.0, np.array(track.uv_px[0]))
    late = ClockAligner(RIG, check_clock([0.0, 0.012], 0.02, 2), Backend())
    track, _, _ = unsynced_track(0.012, np.random.default_rng(11))
    released = sum(len(late.push(float(t), np.array(z))) for t, z in zip(track.t_s, track.uv_px))
    assert len(late.flush()) >= 1 and released < len(track.t_s)   # camera b's last frame waits for the flush
