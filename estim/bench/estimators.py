"""`estim bench estimators`: cost per update of every online estimator, batch growth, and the peers.

Measured here, never asserted in tests. Inputs: the thesis throw on the
lund2002 rig, 30 ms frames, sigma 0.5 px (what the issue's figures use). Rows:

- the median cost of one online update (after initialisation) per estimator,
  the best of three passes over the same tracks (the first pays imports and caches),
  against the targets of docs/results.md (kf <= 60 us, ukf, isam2, fixed_lag
  <= 250 us, drag-estimating <= 1.5 ms);
- the same linear Kalman filter done with filterpy alone on the same
  triangulated points (what our kf adds: the gate, the triangulation, the
  estimate value), pykalman's filter_update and Stone Soup's KalmanPredictor +
  KalmanUpdater on the same points, when installed (the test extras install both);
- batch smoothing of one 20-frame throw (kf/RTS, gtsam; pykalman's smoother),
  and its growth with 20 / 200 / 2000 frames, drag estimated too;
- the efficiency of gtsam and kf on 3-D points (sigma 3 mm): crossing RMSE over
  the Cramér-Rao bound of the same frames;
- the kf against its peers doing the same work, medians of `PEER_PASSES` passes in the same
  run: the point-sensor kf (`PointModel`) on the points filterpy gets, against filterpy's
  predict + update (``kf_points_over_filterpy``); the pixel kf against `cv2.triangulatePoints`
  of the frame plus filterpy's predict + update (``kf_pixels_over_cv2_filterpy``); and the
  batch of one 20-frame throw at the median of 7 runs (``batch_gtsam_one_throw_ms``,
  ``batch_kf_one_throw_ms``).
"""

from __future__ import annotations

import os
import time

import numpy as np
from tqdm import tqdm

import estim
from estim.ballistic.backends.kalman import gravity_state_transition
from estim.ballistic.crossing import crossing_of_state
from estim.ballistic.sensors import Frame
from estim.bench.report import BenchReport, BenchRow, machine_info
from estim.bench.rig import THESIS_X0 as X0
from estim.bench.rig import lund2002_rig
from estim.bench.timing import best_of, median_of

PLANE = estim.Plane.x_equals(-3.0)
ONLINE_TARGETS_US = {"kf": 60.0, "ekf": None, "ukf": 250.0, "isam2": 250.0, "fixed_lag": 250.0,
                     "ukf_drag": 1500.0, "isam2_drag": 1500.0, "fixed_lag_drag": 1500.0}


def _tracks(rig: estim.Rig, n_tracks: int, n_frames: int, duration_s: float, model: estim.BallisticModel,
            rng: np.random.Generator) -> tuple[np.ndarray, list[np.ndarray]]:
    t = np.linspace(0.0, duration_s, n_frames)
    p = np.array([model.propagate(X0, ti)[:3] for ti in t])
    uv = rig.project(p)
    return t, [uv + rng.normal(0.0, 0.5, uv.shape) for _ in range(n_tracks)]


def _online_costs(rig: estim.Rig, method: str, t: np.ndarray, tracks: list[np.ndarray]) -> float:
    costs = []
    for uv in tracks:
        tracker = estim.OnlineTracker(rig, method, sigma_px=0.5)
        started = False
        for ti, z in zip(t, uv):
            t0 = time.perf_counter()
            est = tracker.update(ti, z)
            dt = time.perf_counter() - t0
            if started:
                costs.append(dt)
            started = est is not None      # the first estimate is the initialisation, not an update
    return float(np.median(costs))


def _filterpy_alone(rig: estim.Rig, t: np.ndarray, tracks: list[np.ndarray]) -> float:
    """filterpy's KalmanFilter [p, v, a_z] predict + update on the same points, triangulated beforehand."""
    from filterpy.kalman import KalmanFilter

    sensor = estim.PixelModel(rig, 0.5)
    costs = []
    for uv in tracks:
        pts = [sensor.point(Frame(float(ti), z)) for ti, z in zip(t, uv)]
        kf = KalmanFilter(dim_x=7, dim_z=3)
        kf.x = np.r_[pts[0].p_world, X0[3:], -9.82]
        kf.P = np.diag([1e-4] * 3 + [1e-2] * 3 + [0.0])
        kf.H = np.hstack([np.eye(3), np.zeros((3, 4))])
        Q = np.zeros((7, 7))
        for k in range(1, len(t)):
            t0 = time.perf_counter()
            kf.predict(F=gravity_state_transition(t[k] - t[k - 1]), Q=Q)
            kf.update(pts[k].p_world, R=pts[k].R)
            costs.append(time.perf_counter() - t0)
    return float(np.median(costs))


PEER_PASSES = 7


def _kf_points(t: np.ndarray, points: list, sigma_m: float) -> float:
    """Median update of the point-sensor kf (`PointModel`) fed the points (with their covariances)."""
    costs = []
    tracker = estim.OnlineTracker(estim.PointModel(sigma_m), "kf")
    started = False
    for ti, q in zip(t, points):
        t0 = time.perf_counter()
        est = tracker.update(ti, q.p_world, cov=q.R)
        dt = time.perf_counter() - t0
        if started:
            costs.append(dt)
        started = est is not None
    return float(np.median(costs))


def _cv2_filterpy(rig: estim.Rig, t: np.ndarray, uv: np.ndarray, R: np.ndarray) -> float:
    """Median cost per frame of `cv2.triangulatePoints` of the frame's two pixels plus filterpy's
    KalmanFilter [p, v, a_z] predict + update: the pixel kf's work done with the two libraries."""
    import cv2
    from filterpy.kalman import KalmanFilter

    P1, P2 = (np.asarray(c.P, dtype=np.float64) for c in rig.cameras)
    kf = KalmanFilter(dim_x=7, dim_z=3)
    X = cv2.triangulatePoints(P1, P2, uv[0, 0].reshape(2, 1), uv[0, 1].reshape(2, 1))
    kf.x = np.r_[(X[:3] / X[3]).ravel(), X0[3:], -9.82]
    kf.P = np.diag([1e-4] * 3 + [1e-2] * 3 + [0.0])
    kf.H = np.hstack([np.eye(3), np.zeros((3, 4))])
    Q = np.zeros((7, 7))
    costs = []
    for k in range(1, len(t)):
        t0 = time.perf_counter()
        X = cv2.triangulatePoints(P1, P2, uv[k, 0].reshape(2, 1), uv[k, 1].reshape(2, 1))
        kf.predict(F=gravity_state_transition(t[k] - t[k - 1]), Q=Q)
        kf.update((X[:3] / X[3]).ravel(), R=R)
        costs.append(time.perf_counter() - t0)
    return float(np.median(costs))


def _peer_rows(rig: estim.Rig, t: np.ndarray, tracks: list[np.ndarray], passes: int) -> list[BenchRow]:
    """The kf against its peers doing the same work (module docstring), medians over `passes`."""
    sensor = estim.PixelModel(rig, 0.5)
    uv = tracks[0]
    points = [sensor.point(Frame(float(ti), z)) for ti, z in zip(t, uv)]
    R = points[len(points) // 2].R
    sigma_m = float(np.sqrt(np.trace(R) / 3.0))
    ours_pts = float(np.median([_kf_points(t, points, sigma_m) for _ in range(passes)]))
    alone = float(np.median([_filterpy_alone(rig, t, [uv]) for _ in range(passes)]))
    ours_px = float(np.median([_online_costs(rig, "kf", t, [uv]) for _ in range(passes)]))
    peers_px = float(np.median([_cv2_filterpy(rig, t, uv, R) for _ in range(passes)]))
    p_world = np.array([q.p_world for q in points])
    others = []
    for name, measure in (("pykalman", lambda: (_pykalman(t, p_world, R) or (None,))[0]),
                          ("stonesoup", lambda: _stonesoup(t, p_world, R))):
        first = measure()
        if first is None:
            continue                                  # not installed
        per_step = float(np.median([first] + [measure() for _ in range(passes - 1)]))
        others.append(BenchRow(f"kf_points_over_{name}", ours_pts / per_step, "x",
                               f"PointModel kf {1e6 * ours_pts:.0f} us vs {name} predict + update "
                               f"{1e6 * per_step:.0f} us on the same points, medians of {passes} passes"))
    return others + [
        BenchRow("kf_points_over_filterpy", ours_pts / alone, "x",
                 f"PointModel kf {1e6 * ours_pts:.0f} us vs filterpy predict + update {1e6 * alone:.0f} us on the "
                 f"same points, medians of {passes} passes (target <= 1.5)"),
        BenchRow("kf_pixels_over_cv2_filterpy", ours_px / peers_px, "x",
                 f"pixel kf {1e6 * ours_px:.0f} us vs cv2.triangulatePoints + filterpy {1e6 * peers_px:.0f} us per "
                 f"frame, medians of {passes} passes (target <= 1.5)"),
    ]


def _pykalman(t: np.ndarray, points: np.ndarray, R: np.ndarray) -> tuple[float, float] | None:
    """pykalman: (filter_update per step [s], smooth of the whole throw [s]), or None if not installed."""
    try:
        from pykalman import KalmanFilter
    except ImportError:
        return None
    F = gravity_state_transition(float(t[1] - t[0]))
    H = np.hstack([np.eye(3), np.zeros((3, 4))])
    kf = KalmanFilter(transition_matrices=F, observation_matrices=H, transition_covariance=np.eye(7) * 1e-12,
                      observation_covariance=R, initial_state_mean=np.r_[points[0], X0[3:], -9.82],
                      initial_state_covariance=np.diag([1e-4] * 3 + [1e-2] * 3 + [1e-12]))
    mean, cov = kf.initial_state_mean, kf.initial_state_covariance
    costs = []
    for z in points[1:]:
        t0 = time.perf_counter()
        mean, cov = kf.filter_update(mean, cov, z)
        costs.append(time.perf_counter() - t0)
    smooth = best_of(lambda: kf.smooth(points), 3)
    return float(np.median(costs)), smooth


def _stonesoup(t: np.ndarray, points: np.ndarray, R: np.ndarray) -> float | None:
    """Stone Soup's KalmanPredictor + KalmanUpdater of the same [p, v, a_z] filter on the same points:
    the median per step [s] (the Detection made outside the timing), or None if not installed."""
    try:
        import datetime

        from stonesoup.models.base import TimeVariantModel
        from stonesoup.models.measurement.linear import LinearGaussian
        from stonesoup.models.transition.linear import LinearGaussianTransitionModel
        from stonesoup.predictor.kalman import KalmanPredictor
        from stonesoup.types.detection import Detection
        from stonesoup.types.hypothesis import SingleHypothesis
        from stonesoup.types.state import GaussianState
        from stonesoup.updater.kalman import KalmanUpdater
    except ImportError:
        return None

    class Gravity(LinearGaussianTransitionModel, TimeVariantModel):
        """The exact gravity step of the [p, v, a_z] state (a Stone Soup transition model)."""

        @property
        def ndim_state(self) -> int:
            return 7

        def matrix(self, time_interval: datetime.timedelta, **kwargs: object) -> np.ndarray:
            return gravity_state_transition(time_interval.total_seconds())

        def covar(self, time_interval: datetime.timedelta, **kwargs: object) -> np.ndarray:
            return np.zeros((7, 7))

    measurement = LinearGaussian(ndim_state=7, mapping=(0, 1, 2), noise_covar=R)
    predictor, updater = KalmanPredictor(Gravity()), KalmanUpdater(measurement)
    start = datetime.datetime(2026, 1, 1)
    state = GaussianState(np.r_[points[0], X0[3:], -9.82].reshape(-1, 1),
                          np.diag([1e-4] * 3 + [1e-2] * 3 + [0.0]), timestamp=start)
    costs = []
    for ti, z in zip(t[1:], points[1:]):
        stamp = start + datetime.timedelta(seconds=float(ti - t[0]))
        detection = Detection(z.reshape(-1, 1), timestamp=stamp, measurement_model=measurement)
        t0 = time.perf_counter()
        state = updater.update(SingleHypothesis(predictor.predict(state, timestamp=stamp), detection))
        costs.append(time.perf_counter() - t0)
    return float(np.median(costs))


def _point_efficiency(methods: tuple[str, ...], n_throws: int, rng: np.random.Generator) -> dict[str, float]:
    """Crossing RMSE / Cramér-Rao bound on 3-D points with sigma 3 mm (20 frames)."""
    model = estim.BallisticModel()
    t = np.arange(20) * 0.03
    sensor = estim.PointModel(0.003)
    truth = crossing_of_state(model, 0.0, X0, np.zeros((6, 6)), PLANE)
    bound = estim.crlb_crossing(sensor, t, X0, None, PLANE, t_state_s=0.0)
    p = np.array([model.propagate(X0, ti)[:3] for ti in t])
    err = {m: [] for m in methods}
    for _ in range(n_throws):
        track = estim.PointTrack(t, p + rng.normal(0.0, 0.003, p.shape))
        for m in methods:
            c = estim.estimate_ballistic(sensor, track, m).crossing(PLANE)
            err[m].append(np.sum((c.p_world - truth.p_world)[1:] ** 2))
    return {m: float(np.sqrt(np.mean(e)) / np.sqrt(np.trace(bound.cov_p))) for m, e in err.items()}


def run_estimator_bench(quick: bool = False) -> BenchReport:
    """The rows of the module docstring (`quick`: fewer tracks, no 2000-frame solves)."""
    rig = lund2002_rig()
    rng = np.random.default_rng(0)
    gravity = estim.BallisticModel()
    t, tracks = _tracks(rig, 3 if quick else 10, 20, 0.57, gravity, rng)
    rows = []
    steps = list(ONLINE_TARGETS_US.items())
    repeats = 1 if quick else 3    # the best of the medians: the first pass pays imports and caches
    for method, target in tqdm(steps, desc="bench estimators: online updates", unit="estimator"):
        c = min(_online_costs(rig, method, t, tracks) for _ in range(repeats))
        note = f"= {c / 0.03:.4f} of the 30 ms frame" + (f"; target <= {target:g} us" if target else "")
        rows.append(BenchRow(f"online update {method!r}", 1e6 * c, "us/update", note))
    kf_us = next(r.value for r in rows if r.name == "online update 'kf'")
    alone = min(_filterpy_alone(rig, t, tracks) for _ in range(repeats))
    rows.append(BenchRow("filterpy KalmanFilter alone (same points)", 1e6 * alone, "us/update",
                         f"ours / filterpy alone = {kf_us / (1e6 * alone):.2f} (target <= 1.5)"))
    sensor = estim.PixelModel(rig, 0.5)
    pts = [sensor.point(Frame(float(ti), z)) for ti, z in zip(t, tracks[0])]
    pyk = _pykalman(t, np.array([q.p_world for q in pts]), pts[len(pts) // 2].R)
    if pyk is None:
        rows.append(BenchRow("pykalman filter_update", float("nan"), "us/update",
                             "not installed (pip install pykalman)"))
    else:
        rows.append(BenchRow("pykalman filter_update (same points)", 1e6 * pyk[0], "us/update"))
        rows.append(BenchRow("pykalman smooth, one 20-frame throw", 1e3 * pyk[1], "ms"))
    soup = _stonesoup(t, np.array([q.p_world for q in pts]), pts[len(pts) // 2].R)
    rows.append(BenchRow("Stone Soup predict + update (same points)", float("nan") if soup is None else 1e6 * soup,
                         "us/update", "not installed (pip install stonesoup)" if soup is None else
                         "KalmanPredictor + KalmanUpdater, the same [p, v, a_z] filter"))
    track = estim.StereoTrack(t, tracks[0])
    for method in ("kf", "gtsam"):
        c = best_of(lambda m=method: estim.estimate_ballistic(rig, track, m), 3 if quick else 7)
        rows.append(BenchRow(f"batch {method!r}, one 20-frame throw", 1e3 * c, "ms", "target <= 1.5 ms"))
    rows += _peer_rows(rig, t, tracks, 3 if quick else PEER_PASSES)
    for method in ("gtsam", "kf"):
        c = median_of(lambda m=method: estim.estimate_ballistic(rig, track, m), 7)
        rows.append(BenchRow(f"batch_{method}_one_throw_ms", 1e3 * c, "ms",
                             "one 20-frame throw, the median of 7 runs (target <= 1.5 ms)"))
    sizes = (20, 200) if quick else (20, 200, 2000)
    drag_model = estim.BallisticModel(9.82, 0.0204)
    for method, model in (("kf", gravity), ("gtsam", gravity), ("gtsam_drag", drag_model)):
        per_frame = []
        for n in tqdm(sizes, desc=f"bench estimators: batch {method}", unit="size"):
            tn, (uv,) = _tracks(rig, 1, n, 0.57, model, np.random.default_rng(n))
            tr = estim.StereoTrack(tn, uv)
            c = best_of(lambda m=method, tr=tr: estim.estimate_ballistic(rig, tr, m), 1 if n >= 200 else 3)
            per_frame.append(c / n)
            target = " (target <= 3 s)" if method == "gtsam_drag" and n == 2000 else ""
            rows.append(BenchRow(f"batch {method!r}, {n} frames", c, "s", f"{1e6 * c / n:.0f} us per frame{target}"))
        rows.append(BenchRow(f"batch {method!r} cost per frame, {sizes[-1]} vs {sizes[0]} frames",
                             per_frame[-1] / per_frame[0], "x", "1.0 = linear growth"))
    eff = _point_efficiency(("gtsam", "kf"), 30 if quick else 200, np.random.default_rng(7))
    for m, e in eff.items():
        rows.append(BenchRow(f"3-D points sigma 3 mm: {m!r} crossing RMSE / bound", e, "x", "target <= 1.05"))
    machine = {**machine_info(), "load_1min": f"{os.getloadavg()[0]:.2f}"}
    return BenchReport(tuple(rows), machine, title="estim bench estimators")
