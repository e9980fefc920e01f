"""The estimator registry: names round-trip, bad names are refused, `BatchTracker` is
`estimate_ballistic` on the frames so far, and loops swallow only `InsufficientDataError`."""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim.ballistic import registry
from estim.ballistic.registry import BatchTracker, EstimatorSpec, Tracker
from estim.errors import InvalidInputError

T = np.arange(20) * 0.03
X0 = np.array([0.0, 0.0, 1.0, -6.30126038, -1.57531509, 3.75])  # the thesis throw (eq. 4.7-4.9)
MAGNUS_K = 1.5e-3  # a ball constant, given to every spin-aware estimator


FAR_TABLE = estim.Table.level(-50.0)   # a table the throw never reaches: the _bounce names fly as the others


def _ball(spec):
    """The ball's constants a spec needs (the Magnus constant where it models spin, a table to bounce on)."""
    return ({"magnus_k": MAGNUS_K} if spec.estimate_spin else {}) | ({"bounce": FAR_TABLE} if spec.bounce else {})


@pytest.fixture(scope="module")
def track(rig):
    p = np.array([estim.BallisticModel().propagate(X0, t)[:3] for t in T])
    return estim.StereoTrack(T, rig.project(p) + np.random.default_rng(3).normal(scale=0.5, size=(20, 2, 2)))


def test_names_follow_backend_and_estimated_parameters():
    assert set(registry.names(online=True)) | set(registry.names(online=False)) == set(registry.names())
    for name in registry.names():
        spec = registry.parse(name)
        assert spec.name == name and name.startswith(spec.backend)
        assert spec.estimate_drag == ("_drag" in name) and spec.estimate_spin == ("_spin" in name)
        assert spec.bounce == name.endswith("_bounce")
    assert registry.parse("ukf_drag") == EstimatorSpec("ukf_drag", "ukf", True, True, False)
    assert not registry.parse("gtsam").online and registry.parse("kf").online
    assert not registry.parse("kf", online=False).online  # the batch kf (RTS), used causally


@pytest.mark.parametrize("name", registry.names())
def test_every_name_round_trips(rig, track, name):
    """The estimate's `method` is the name it was asked for (batch solve and causal tracker alike),
    parses back to the same spec, and is accepted unchanged as `method=` (docs/architecture.md, Public API)."""
    spec = registry.parse(name)
    est = spec.estimate(rig, track, sigma_px=0.5, **_ball(spec))
    tracker = spec.make_tracker(rig, sigma_px=0.5, **_ball(spec))
    short = track.head(8)
    for t_s, uv in zip(short.t_s, short.uv_px):
        causal = tracker.update(t_s, uv)
    assert est.method == name and causal.method == name
    assert registry.parse(est.method) == spec
    if spec.backend in registry.BATCH_BACKENDS:
        again = estim.estimate_ballistic(rig, track, method=est.method, sigma_px=0.5, **_ball(spec))
        np.testing.assert_allclose(again.mean, est.mean, rtol=1e-9, atol=1e-12)
    else:
        online = estim.OnlineTracker(rig, method=est.method, sigma_px=0.5, **_ball(spec))
        for t_s, uv in zip(short.t_s, short.uv_px):
            online.update(t_s, uv)
        assert online.estimate.method == est.method


@pytest.mark.parametrize("bad", ["", "crystal_ball", "GTSAM", "lsq_drag", "gtsam_drag_drag", "thesis_spin",
                                 "ukf_spin_drag", "_drag", None, 3])
def test_bad_names_list_the_valid_ones(bad):
    with pytest.raises(InvalidInputError, match="estimator must be one of thesis, lsq") as err:
        registry.parse(bad)
    assert repr(bad) in str(err.value)


def test_inconsistent_specs_and_modes_are_refused():
    with pytest.raises(InvalidInputError, match="cannot estimate the drag"):
        EstimatorSpec("lsq_drag", "lsq", False, True, False)
    with pytest.raises(InvalidInputError, match="does not match"):
        EstimatorSpec("ukf", "ukf", True, True, False)
    with pytest.raises(InvalidInputError, match="no batch form"):
        registry.parse("isam2", online=False)
    with pytest.raises(InvalidInputError, match="no online form"):
        registry.parse("thesis", online=True)


def test_known_and_estimated_parameters_do_not_mix(rig):
    with pytest.raises(InvalidInputError, match="estimates the drag constant"):
        registry.parse("ukf_drag").make_tracker(rig, sigma_px=0.5, drag=0.01)
    with pytest.raises(InvalidInputError, match="estimates the spin"):
        registry.parse("isam2_spin").make_tracker(rig, sigma_px=0.5, spin=(0.0, 10.0, 0.0), magnus_k=MAGNUS_K)


def test_defaults_of_compare_and_catch():
    plain = [s.name for s in registry.default_estimators(has_drag=False)]
    assert plain == ["thesis", "lsq", "kf", "ekf", "ukf", "gtsam", "isam2", "fixed_lag"]
    with_drag = [s.name for s in registry.default_estimators(has_drag=True)]
    assert with_drag[:8] == plain and {"ukf_drag", "gtsam_drag", "isam2_drag"} <= set(with_drag[8:])
    assert all(s.estimate_drag and not s.estimate_spin for s in registry.default_estimators(has_drag=True)[8:])
    both = registry.default_estimators(has_drag=True, has_spin=True)[8:]
    assert {"ukf_drag_spin", "gtsam_drag_spin", "ukf_drag"} <= {s.name for s in both}  # + the spin-blind
    assert not any(s.estimate_spin for s in registry.default_estimators(has_drag=True)[8:])
    assert registry.best_estimator(has_drag=False).name == "isam2"
    assert registry.best_estimator(has_drag=True).name == "ukf_drag"
    assert registry.best_estimator(has_drag=True, has_spin=True).name == "ukf_drag_spin"


@pytest.mark.parametrize("name", ["lsq", "gtsam"])
def test_batch_tracker_starts_afresh_after_a_gap(rig, track, name):
    """Two throws 75 s apart: the second is solved alone (estimate_ballistic refuses them together),
    and with a policy that allows the gap, the frames of both are one track."""
    tracker = registry.parse(name).make_tracker(rig, sigma_px=0.5)
    for t0 in (0.0, 75.0):
        for t, z in zip(track.t_s, track.uv_px):
            tracker.update(t0 + t, z)
    assert tracker.n_frames == track.n_frames
    ref = estim.estimate_ballistic(rig, track, name, sigma_px=0.5)
    np.testing.assert_allclose(tracker.estimate.state_at(75.3)[0], ref.state_at(0.3)[0], atol=1e-6)
    with pytest.raises(estim.InsufficientDataError, match="gap of 7[0-9.]* s"):
        estim.estimate_ballistic(rig, estim.StereoTrack(np.r_[track.t_s, track.t_s + 75.0],
                                                        np.concatenate([track.uv_px, track.uv_px])), name, sigma_px=0.5)
    patient = registry.parse(name).make_tracker(rig, sigma_px=0.5, policy=estim.ballistic.OutlierPolicy(max_gap_s=100.0))
    patient.update(0.0, track.uv_px[0])
    patient.update(75.0, track.uv_px[1])
    assert patient.n_frames == 2
    with pytest.raises(estim.InvalidInputError, match="t_s"):
        tracker.update("76.0", track.uv_px[0])                # text is no time


@pytest.mark.parametrize("name", ["thesis", "lsq", "gtsam"])
def test_batch_tracker_is_estimate_ballistic_on_the_frames_so_far(rig, track, name):
    """Re-run on the frames so far (with a missed frame: not re-solved, the same estimate)."""
    uv = track.uv_px.copy()
    uv[9] = np.nan
    gappy = estim.StereoTrack(track.t_s, uv)
    tracker = registry.parse(name).make_tracker(rig, sigma_px=0.5, g=9.82)
    assert isinstance(tracker, BatchTracker) and isinstance(tracker, Tracker)
    seen = 0
    for k in range(gappy.n_frames):
        est = tracker.update(gappy.t_s[k], gappy.uv_px[k])
        assert est is tracker.estimate
        if est is None:
            continue
        seen += 1
        ref = estim.estimate_ballistic(rig, gappy.head(k + 1), name, sigma_px=0.5, g=9.82)
        np.testing.assert_allclose(est.state_at(0.3)[0], ref.state_at(0.3)[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(est.state_at(0.3)[1], ref.state_at(0.3)[1], rtol=1e-9, atol=1e-18)
    assert seen >= 20 - 6  # the thesis needs six frames, the others fewer
    tracker.reset()
    assert tracker.estimate is None and tracker.n_frames == 0
    assert tracker.update(0.0, gappy.uv_px[0]) is None  # starts again: one frame fixes nothing


def test_batch_tracker_refuses_bad_frames(rig, track):
    tracker = registry.parse("gtsam").make_tracker(rig, sigma_px=0.5)
    tracker.update(0.0, track.uv_px[0])
    with pytest.raises(InvalidInputError, match="t_s must increase"):
        tracker.update(0.0, track.uv_px[1])
    with pytest.raises(InvalidInputError, match="shape of the earlier frames"):
        tracker.update(0.03, track.uv_px[1, 0])


def test_an_argument_bug_is_not_a_lost_frame(rig, track):
    """Only `InsufficientDataError` means "not yet": any other error of the estimator surfaces
    from the loop, at the first frame that reaches the solver."""
    tracker = registry.parse("gtsam").make_tracker(rig, sigma_px=-1.0)
    with pytest.raises(InvalidInputError, match="sigma_px"):
        for t_s, uv in zip(track.t_s, track.uv_px):
            tracker.update(t_s, uv)
    robust = registry.parse("gtsam", robust="tukey-ish").make_tracker(rig, sigma_px=0.5)
    with pytest.raises(InvalidInputError, match="robust"):
        for t_s, uv in zip(track.t_s, track.uv_px):
            robust.update(t_s, uv)


def test_online_trackers_follow_the_protocol(rig, track):
    tracker = registry.parse("isam2").make_tracker(rig, sigma_px=0.5)
    assert isinstance(tracker, Tracker)
    for t_s, uv in zip(track.t_s, track.uv_px):
        tracker.update(t_s, uv)
    first = tracker.estimate
    tracker.reset()
    assert tracker.estimate is None
    for t_s, uv in zip(track.t_s, track.uv_px):
        tracker.update(t_s, uv)
    np.testing.assert_allclose(tracker.estimate.mean, first.mean, atol=1e-9)


def test_online_only_backends_estimate_a_whole_track(rig, track):
    est = registry.parse("fixed_lag").estimate(rig, track, sigma_px=0.5)
    assert est.method == "fixed_lag" and est.n_frames == 20
    with pytest.raises(estim.InsufficientDataError):
        registry.parse("isam2").estimate(rig, track.head(1), sigma_px=0.5)


def test_batch_tracker_takes_points_and_n_camera_pixels(rig):
    """The frames so far become the sensor's own track type: 3-D points, or pixels of 3 cameras."""
    p = np.array([estim.BallisticModel().propagate(X0, t)[:3] for t in T])
    rng = np.random.default_rng(8)
    points = estim.PointTrack(T, p + rng.normal(scale=0.003, size=p.shape))
    sensor = estim.PointModel(sigma_m=0.003)
    K = np.array([[200.0, 0.0, 160.0], [0.0, 200.0, 120.0], [0.0, 0.0, 1.0]])
    rig3 = estim.Rig([rig.cam_a, rig.cam_b, estim.Camera.look_at(K, (-1.5, -6.0, 2.0), (-1.7, -0.4, 1.2), (320, 240))])
    pixels = estim.PixelTrack(T, rig3.project(p) + rng.normal(scale=0.5, size=(20, 3, 2)))
    for sens, track, opts in ((sensor, points, {}), (rig3, pixels, {"sigma_px": 0.5})):
        tracker = registry.parse("gtsam").make_tracker(sens, **opts)
        for t_s, z in zip(*registry.track_arrays(track.head(10))):
            est = tracker.update(t_s, z)
        ref = estim.estimate_ballistic(sens, track.head(10), "gtsam", **opts)
        np.testing.assert_allclose(est.mean, ref.mean, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", registry.names(online=False))
def test_too_few_frames_is_insufficient_data_not_an_error(rig, track, name):
    """The frames so far may not yet determine the state (here camera b misses frame 1, so frames
    0-1 give 6 pixel equations of rank 5): every batch backend says so with
    `InsufficientDataError` (BatchTracker then returns None), never with another error."""
    spec = registry.parse(name, online=False)
    uv = track.uv_px.copy()
    uv[1, 1] = np.nan
    tracker = spec.make_tracker(rig, sigma_px=0.5, **_ball(spec))
    for k in range(4):
        tracker.update(track.t_s[k], uv[k])
    assert tracker.update(track.t_s[4], uv[4]) is not None or name == "thesis"
