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


@pytest.mark.parametrize("n", [True, False, 20.5, -1, 0, "20"])   # None: the default count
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


# ---------------------------------------------------------------------- recorded flights: units
def _points_csv(tmp_path, header: str, scale: float, shot: bool = True):
    t = np.arange(30) * 0.008
    rows = [header]
    for sid in ("a", "b"):
        for ti in t:
            xyz = np.array([0.1 * ti, -1.4 + 5.0 * ti, 0.4 + ti - 4.9 * ti ** 2]) * scale
            rows.append(f"{ti:.4f}," + ",".join(f"{c:.6f}" for c in xyz) + (f",{sid}" if shot else ""))
        if not shot:
            break
    path = tmp_path / "points.csv"
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return path


def test_a_points_file_in_millimetres_is_refused(tmp_path):
    from estim.errors import DatasetError
    from estim.io.detections import load_detections

    ok = load_detections(_points_csv(tmp_path, "t_s,x_m,y_m,z_m,shot_id", 1.0))
    assert ok.shot_ids == ("a", "b")
    with pytest.raises(DatasetError, match=r"shot 'a' .*spans .* m.*millimetres"):
        load_detections(_points_csv(tmp_path, "t_s,x_m,y_m,z_m,shot_id", 1000.0))
    with pytest.raises(DatasetError, match=r"the flight .*spans .* m.*millimetres"):
        load_detections(_points_csv(tmp_path, "t_s,x_m,y_m,z_m", 1000.0, shot=False))
    with pytest.raises(DatasetError, match=r"other units: \['x_mm', 'y_mm', 'z_mm'\]"):   # a declared unit
        load_detections(_points_csv(tmp_path, "t_s,x_mm,y_mm,z_mm,shot_id", 1000.0))


def _table_tennis_copy(tmp_path, edit):
    import shutil

    from estim.io.flights import default_root

    root = tmp_path / "data"
    shutil.copytree(default_root(), root)
    path = root / "trajectories.csv"
    lines = path.read_text(encoding="utf-8").splitlines()
    path.write_text("\n".join([edit(lines[0], True)] + [edit(x, False) for x in lines[1:]]) + "\n", encoding="utf-8")
    return root


def _scaled(column: int, factor: float, shot: str = "shot_0000"):
    def edit(line: str, header: bool) -> str:
        if header or not line.startswith(shot + ","):
            return line
        f = line.split(",")
        f[column] = f"{float(f[column]) * factor:.4f}"
        return ",".join(f)
    return edit


@pytest.mark.parametrize("column, factor, match", [
    (3, 1000.0, r"shot_0000 spans .* m .*another unit"),       # micrometres under y_mm
    (1, 1000.0, r"t_s of shot_0000 .*milliseconds"),           # milliseconds under t_s
])
def test_table_tennis_flights_in_another_unit_are_refused(tmp_path, column, factor, match):
    from estim.errors import DatasetError
    from estim.io.flights import load_table_tennis

    with pytest.raises(DatasetError, match=match):
        load_table_tennis(_table_tennis_copy(tmp_path, _scaled(column, factor)))


def test_table_tennis_header_in_metres_names_the_unit(tmp_path):
    from estim.errors import DatasetError
    from estim.io.flights import load_table_tennis

    def to_m(line: str, header: bool) -> str:
        return line.replace("_mm", "_m") if header else line
    with pytest.raises(DatasetError, match=r"x_m, y_m, z_m declare m; this format holds mm"):
        load_table_tennis(_table_tennis_copy(tmp_path, to_m))


# ---------------------------------------------------------------------- estim sweep
def test_a_frame_rate_beyond_the_frame_limit_is_refused_before_simulating():
    from estim.io.dataset import MAX_FRAMES
    from sim.scenario import load_scenario
    from sim.sweep import run_sweep, with_rate

    tennis = load_scenario("tennis")
    with within(20), pytest.raises(InvalidInputError, match=f"rate_hz = 1e.09 makes .* at most {MAX_FRAMES}"):
        run_sweep(tennis, {"rate_hz": [60.0, 1e9]}, 1)
    assert with_rate(tennis, 240.0).n_frames < MAX_FRAMES


def test_cli_sweep_refuses_a_huge_rate_a_repeated_vary_and_bad_counts(capsys):
    from estim_cli import main

    with within(60):
        assert main(["sweep", "tennis", "--vary", "rate_hz=1e9", "--throws", "1", "--quiet"]) != 0
    assert "rate_hz" in capsys.readouterr().err
    assert main(["sweep", "tennis", "--vary", "sigma_px=1", "--vary", "sigma_px=2", "--throws", "1",
                 "--quiet"]) != 0
    assert "--vary sigma_px is given twice" in capsys.readouterr().err
    with within(60):
        assert main(["sweep", "tennis", "--vary", "latency_s=-0.01", "--throws", "1", "--quiet"]) != 0
    assert "latency_s must be >= 0" in capsys.readouterr().err
    for throws in ("2.5", "0", "-1"):
        with within(60):
            try:
                code = main(["sweep", "tennis", "--vary", "sigma_px=1", "--throws", throws, "--quiet"])
            except SystemExit as exc:   # argparse's usage error
                code = exc.code
        assert code != 0
        assert "throws" in capsys.readouterr().err
