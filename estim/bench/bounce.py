"""``estim bench bounce``: the cost of tracking through a bounce on a table, from estim alone.

The flight: a 40 mm, 2.7 g table-tennis ball (drag 0.14 1/m, Magnus constant rho A r / 2m) struck
at 5.2 m/s with 48 rev/s of topspin from 1.0 m over the near end of an ITTF table (playing
surface 0.76 m), bouncing on the far half; seen by two cameras (150 Hz, sigma 0.5 px) beside
the table, or by one (250 Hz, 150 frames: 0.6 s from the strike past the far end line, sigma 1 px). Its truth is the model's own flight
(`BallisticModel` with the table), so the benchmark needs no simulator.

Rows (medians of repeated runs; the online rows the median update once started):

- ``online_update_<backend>_drag_spin_bounce_ms``: one `OnlineTracker.update` through the
  flight, bounce included (ukf, ekf, isam2, fixed_lag);
- ``batch_one_flight_1cam_ms``: `estimate_ballistic` "gtsam" of the whole 150-frame flight from
  one camera (the start through the bounce of `init_bounce` included);
- ``batch_one_flight_2cam_ms``: the same from two cameras.
"""

from __future__ import annotations

import time

import numpy as np

from estim.ballistic import OnlineTracker, ParamPrior, estimate_ballistic
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.motion.table import Table
from estim.bench.report import BenchReport, BenchRow, machine_info
from estim.bench.timing import median_of
from estim.geometry import Camera, Rig
from estim.tracks import PixelTrack

TABLE = Table.level(0.76)
MAGNUS_K = 1.2 * np.pi * 0.02**2 * 0.02 / (2 * 0.0027)          # rho A r / (2 m) [-]
K_DRAG = 0.14                                                     # [1/m]
X0 = np.array([0.05, -1.5, 1.0, 0.2, 5.0, 1.0, K_DRAG, -300.0, 20.0, 30.0])   # [p, v, k, omega] at release
PRIOR = ParamPrior(K_DRAG, 0.035, (0.0, 0.0, 0.0), 300.0)
_K = np.array([[900.0, 0.0, 640.0], [0.0, 900.0, 360.0], [0.0, 0.0, 1.0]])
CAMERAS = (Camera.look_at(_K, (2.0, 0.0, 2.0), (0.0, 0.0, 0.8), (1280, 720), name="side"),
           Camera.look_at(_K, (-2.0, 0.5, 2.2), (0.0, 0.3, 0.8), (1280, 720), name="other"))
ONLINE = ("ukf", "ekf", "isam2", "fixed_lag")


def flight(rate_hz: float, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(t_s (N,), true positions (N, 3)) of the benchmark flight at `rate_hz`."""
    model = BallisticModel(drag_k_per_m=K_DRAG, magnus_k=MAGNUS_K, table=TABLE)
    t = np.arange(n_frames) / rate_hz
    return t, model.trajectory(X0, t, ParamLayout(True, True), jacobian=False)[0][:, :3]


def _track(cams: tuple[Camera, ...], rate_hz: float, n_frames: int, sigma_px: float, seed: int = 0) -> PixelTrack:
    t, p = flight(rate_hz, n_frames)
    uv = np.stack([c.project(p) for c in cams], axis=1)
    return PixelTrack(t, uv + sigma_px * np.random.default_rng(seed).standard_normal(uv.shape))


def _options(sigma_px: float) -> dict:
    return {"sigma_px": sigma_px, "drag": "estimate", "spin": "estimate", "magnus_k": MAGNUS_K, "bounce": TABLE,
            "prior": PRIOR}


def _online_update_s(backend: str, rig: Rig, track: PixelTrack, sigma_px: float) -> float:
    tracker = OnlineTracker(rig, backend, **_options(sigma_px))
    costs = []
    for t, z in zip(track.t_s, track.uv_px):
        t0 = time.perf_counter()
        est = tracker.update(t, z)
        if est is not None:
            costs.append(time.perf_counter() - t0)
    return float(np.median(costs))


def run_bounce_bench(quick: bool = False) -> BenchReport:
    """The rows of the module docstring (`quick`: fewer repetitions)."""
    repeats = 3 if quick else 7
    rows = []
    two = Rig(list(CAMERAS))
    one = Rig([CAMERAS[0]])
    track2 = _track(CAMERAS, 150.0, 113, 0.5)
    track1 = _track(CAMERAS[:1], 250.0, 150, 1.0)
    for backend in ONLINE:
        runs = [_online_update_s(backend, two, track2, 0.5) for _ in range(1 if quick else 3)]
        rows.append(BenchRow(f"online_update_{backend}_drag_spin_bounce_ms", 1e3 * float(np.median(runs)), "ms",
                             "median update, 2 cameras at 150 Hz, through the bounce (target <= 1.5 ms)"))
    t1 = median_of(lambda: estimate_ballistic(one, track1, "gtsam", **_options(1.0)), repeats)
    rows.append(BenchRow("batch_one_flight_1cam_ms", 1e3 * t1, "ms",
                         f"gtsam of {len(track1.t_s)} frames from one camera through the bounce (target <= 50 ms)"))
    t2 = median_of(lambda: estimate_ballistic(two, track2, "gtsam", **_options(0.5)), repeats)
    rows.append(BenchRow("batch_one_flight_2cam_ms", 1e3 * t2, "ms",
                         f"gtsam of {len(track2.t_s)} frames from two cameras through the bounce"))
    return BenchReport(tuple(rows), machine_info(), "estim bench bounce")
