"""Attacks on the real-flights API, the camera and the sweep: each ends in the library's own
error that names the problem, quickly, never a NaN result, a numpy error or a hang."""

from __future__ import annotations

import contextlib
import math
import signal

import numpy as np
import pytest

from estim.errors import InsufficientDataError, InvalidInputError
from estim.flights.predictor import predict_crossing
from estim.flights.priors import FlightPriors
from estim.flights.whole_flight import WholeFlightFit
from estim.tracks import PointTrack
from tests.fuzz._common import outcome


@contextlib.contextmanager
def within(seconds: float):
    """Fail (not hang) when the body runs longer than `seconds`."""
    def _late(signum, frame):  # noqa: ARG001
        raise TimeoutError(f"took longer than {seconds} s")

    old = signal.signal(signal.SIGALRM, _late)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


# ---------------------------------------------------------------------- flights: priors
def _fit(rng: np.random.Generator, bad: float | None = None) -> WholeFlightFit:
    """A plausible whole-flight fit (or, with `bad`, one holding that value everywhere)."""
    def v(*shape: int, scale: float = 1.0) -> np.ndarray:
        return np.full(shape, bad) if bad is not None else rng.normal(0.0, scale, shape)

    x_in = np.r_[v(3), v(3) + [0.0, 5.0, 1.0], 0.13 + v(1, scale=0.01), v(3, scale=50.0)]
    x_out = np.r_[v(3), v(3) + [0.0, 4.0, 2.0], 0.13 + v(1, scale=0.01), v(3, scale=50.0)]
    p_bounce = np.r_[v(2), 0.02 + v(1, scale=0.001)]
    return WholeFlightFit(0.0, x_in, 0.3, x_out, 0.28, p_bounce, v(3) + [0.0, 5.0, -2.0], v(3) + [0.0, 4.0, 2.0],
                          v(3, scale=50.0), v(3, scale=50.0), v(30, 3, scale=0.002), v(10, 3, scale=0.002))


def _priors() -> FlightPriors:
    rng = np.random.default_rng(1)
    return FlightPriors.learn([_fit(rng) for _ in range(12)], [f"s{i}" for i in range(12)])


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_priors_from_fits_that_all_failed_are_insufficient_data(bad):
    rng = np.random.default_rng(0)
    fits = [_fit(rng, bad) for _ in range(12)]
    with pytest.raises(InsufficientDataError, match="finite whole-flight fits, got 0 of 12"):
        FlightPriors.learn(fits, [f"s{i}" for i in range(12)])


def test_priors_leave_out_failed_fits_and_refuse_too_few_usable_ones():
    rng = np.random.default_rng(0)
    good = [_fit(rng) for _ in range(11)]
    fits = good + [_fit(rng, math.nan)]
    priors = FlightPriors.learn(fits, [f"s{i}" for i in range(12)])
    assert np.isfinite(priors.theta_mean).all() and np.isfinite(priors.sigma_m).all()
    assert priors.shot_ids == tuple(f"s{i}" for i in range(11))
    fits = good[:8] + [_fit(rng, math.nan) for _ in range(4)]
    with pytest.raises(InsufficientDataError, match="got 8 of 12"):
        FlightPriors.learn(fits, [f"s{i}" for i in range(12)])
    with pytest.raises(InvalidInputError, match=r"fits\[3\] must be a WholeFlightFit"):
        FlightPriors.learn(good[:3] + ["x"] + good[3:], [f"s{i}" for i in range(12)])


# ---------------------------------------------------------------------- flights: predictor
def _track(dt: float = 0.008, n: int = 25) -> PointTrack:
    t = 1377.0 + np.arange(n) * dt
    tr = np.arange(n) * 0.008
    return PointTrack(t, np.column_stack([0.1 * tr, -1.4 + 5.0 * tr, 0.4 + 1.0 * tr - 4.9 * tr ** 2]))


@pytest.fixture(scope="module")
def priors():
    return _priors()


@pytest.mark.parametrize("z", [math.nan, math.inf, -math.inf, True, "0.2", None])
def test_predict_crossing_refuses_a_bad_height(priors, z):
    with within(20), pytest.raises(InvalidInputError, match="z_cross_m"):
        predict_crossing(_track(), priors, z_cross_m=z, backend="lm")


@pytest.mark.parametrize("n", [True, False, 20.5, -1, 0, "20", None])
def test_predict_crossing_refuses_a_bad_frame_count(priors, n):
    with within(20), pytest.raises(InvalidInputError, match="n_frames"):
        predict_crossing(_track(), priors, n_frames=n, backend="lm")


def test_predict_crossing_refuses_what_is_not_a_track_or_priors(priors):
    track = _track()
    for bad in (None, np.zeros((20, 3)), "track.csv"):
        with pytest.raises(InvalidInputError, match="track must be an estim.PointTrack"):
            predict_crossing(bad, priors)
    for bad in (None, {"theta_mean": 0}, "priors"):
        with pytest.raises(InvalidInputError, match="priors must be a FlightPriors"):
            predict_crossing(track, bad)
    with pytest.raises(InvalidInputError, match="keep_path"):
        predict_crossing(track, priors, keep_path=1)


@pytest.mark.parametrize("backend", ["lm", "gtsam", "ukf"])
@pytest.mark.parametrize("dt, n", [(8.0, 25), (2.0, 25), (1.5, 4)])
def test_predict_crossing_names_times_in_milliseconds(priors, backend, dt, n):
    """125 Hz frames 8.0 apart: milliseconds, not seconds; refused before any fit."""
    with within(20), pytest.raises(InvalidInputError, match="milliseconds"):
        predict_crossing(_track(dt, n), priors, backend=backend, n_frames=min(n, 20))


def test_predict_crossing_names_a_flight_spanning_minutes(priors):
    t = np.r_[0.0, 0.008, 0.016, 0.024, 61.0]
    track = PointTrack(t, np.column_stack([0 * t, 0 * t, 0.3 + 0 * t]))
    with within(20), pytest.raises(InvalidInputError, match="milliseconds"):
        predict_crossing(track, priors, backend="lm", n_frames=5)


def test_predict_crossing_on_a_plausible_track_runs(priors):
    ok, _ = outcome(predict_crossing, _track(), priors, backend="lm")
    assert isinstance(ok, bool)


# ---------------------------------------------------------------------- camera
K_CAM = np.array([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("name, match", [("", "non-empty"), ("   ", "non-empty"), ("cam\n1", "control"),
                                         ("a\x00b", "control"), ("left\tcam", "control"), ("\x1b[31mred", "control")])
def test_a_camera_name_is_non_empty_text_without_control_characters(name, match):
    import estim

    with pytest.raises(InvalidInputError, match=f"name must .*{match}"):
        estim.Camera(K_CAM, np.eye(4), (320, 240), name=name)
    assert estim.Camera(K_CAM, np.eye(4), (320, 240), name="left cam é").name == "left cam é"


@pytest.mark.parametrize("depth", [-1.0, -1e-9, 0.0, -math.inf, math.nan, np.array([1.0, -2.0]),
                                   np.array([1.0, math.nan])])
def test_back_project_refuses_a_depth_behind_the_camera_or_not_finite(depth):
    import estim

    cam = estim.Camera(K_CAM, np.eye(4), (320, 240))
    with pytest.raises(InvalidInputError, match="depth_m"):
        cam.back_project(np.array([[160.0, 120.0], [10.0, 20.0]]), depth)
    np.testing.assert_allclose(cam.back_project((160.0, 120.0), 2.0), [0.0, 0.0, 2.0])
