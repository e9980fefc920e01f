"""Rerun recording of the flights benchmark (`estim.flights`): one step of the ``shot`` timeline per test shot.

Entities (world = the data's frame, metres):

- ``world/table``: the table outline from ``table_corners.csv`` and the net line (static), or,
  for any other file, the outline of the region of its measured bounces on the table's plane;
- ``world/measured``: the shot's whole measured flight (grey);
- ``world/window``: the frames the prediction saw (blue);
- ``world/predicted/path``: the predicted mean flight through the bounce to the crossing (orange);
- ``world/predicted/tube``: 3-sigma rings of the sigma points' spread along it (the unscented
  propagation of `estim.flights.predictor`), across the flight direction;
- ``world/predicted/bounce`` and ``world/measured_bounce``: first-bounce points;
- ``world/predicted/crossing`` with its 3-sigma ellipse in the crossing plane (z = 250 mm for the data set), and
  ``world/measured_crossing`` (green);
- ``errors/crossing_mm``, ``errors/bounce_mm``: the shot's errors as time series over shots.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from estim.ballistic.motion.table import Table
from estim.flights.benchmark import BenchmarkResult, FlightData, ShotResult
from estim.flights.events import CROSSING_Z_M
from estim.flights.predictor import CrossingPrediction, propagate_crossings
from estim.flights.priors import FlightPriors
from estim.io.flights import TableTennisFlights
from estim.recording.estimates import ellipse_points
from estim.recording.streams import recording_to
from estim.typing import FloatArray

SHOT_TIMELINE = "shot"
MEASURED_COLOR = (150, 150, 150)
WINDOW_COLOR = (40, 120, 255)
PREDICTED_COLOR = (255, 140, 0)
TUBE_COLOR = (255, 190, 90)
MEASURED_EVENT_COLOR = (40, 200, 80)
N_SIGMA = 3.0
N_RINGS = 24


def flights_blueprint(center_m: FloatArray = (0.0, 0.0, 0.0)) -> rrb.Blueprint:
    """The 3-D table view (around the table's centre `center_m` [m]) beside the per-shot errors."""
    c = np.asarray(center_m, dtype=np.float64)
    eye = rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=(c + [2.3, -2.0, 1.3]).tolist(),
                            look_target=(c + [0.0, 0.0, 0.15]).tolist(), eye_up=[0, 0, 1])
    view = rrb.Spatial3DView(origin="world", name="flight, prediction and 3-sigma tube (data frame, m)",
                             line_grid=rrb.LineGrid3D(visible=False), eye_controls=eye)
    errors = rrb.TimeSeriesView(origin="errors", name="errors per shot (mm)")
    return rrb.Blueprint(rrb.Horizontal(view, errors, column_shares=[3, 1]), rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"), rrb.TimePanel(state="collapsed"))


def _ring(center: FloatArray, cov: FloatArray, direction: FloatArray, n: int = 32) -> FloatArray:
    """(n + 1, 3) 3-sigma ring of a position covariance across `direction`."""
    norm = float(np.linalg.norm(direction))
    # a path that stands still between two samples (a repeated point) has no direction: any ring will do
    d = direction / norm if norm > 1e-12 else np.array([1.0, 0.0, 0.0])
    a = np.cross(d, [0.0, 0.0, 1.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(d, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(d, a)
    basis = np.stack([a, b], 1)  # (3, 2)
    c2 = basis.T @ cov @ basis
    w, v = np.linalg.eigh(0.5 * (c2 + c2.T))
    ang = np.linspace(0.0, 2.0 * np.pi, n + 1)
    unit = np.stack([np.cos(ang), np.sin(ang)], 1) * (N_SIGMA * np.sqrt(np.clip(w, 0.0, None)))[None]
    return center[None] + (unit @ v.T) @ basis.T


def flight_tube(pred: CrossingPrediction, priors: FlightPriors,
                z_cross_m: float = CROSSING_Z_M) -> tuple[FloatArray, list[FloatArray]]:
    """The mean path (S, 3) up to the crossing of z = `z_cross_m` [m] and 3-sigma rings along it, from
    the sigma points' paths."""
    ro = propagate_crossings([pred.t_ref_s], pred.x[None], pred.cov_x[None], priors, keep_path=True,
                             n_frames=pred.n_frames, backend=pred.backend, z_cross_m=z_cross_m)[0].rollout
    t_end = ro.t_cross_s[0] if np.isfinite(ro.t_cross_s[0]) else ro.path_t_s[-1]
    keep = ro.path_t_s <= t_end
    path = ro.path[0, keep]
    rings = []
    idx = np.unique(np.linspace(1, keep.sum() - 1, N_RINGS).astype(int))
    for j in idx:
        pts = ro.path[1:, j]
        pts = pts[np.isfinite(pts).all(axis=1)]
        dev = pts - pts.mean(0)
        cov = dev.T @ dev / max(pts.shape[0], 1)
        rings.append(_ring(path[j], cov, path[min(j + 1, path.shape[0] - 1)] - path[j - 1]))
    return np.vstack([path, pred.p_world[None]]) if pred.status == "ok" else path, rings


def _crossing_ellipse(p: FloatArray, cov: FloatArray, n: int = 48) -> FloatArray:
    """(n + 1, 3) 3-sigma ellipse of the crossing's (x, y) covariance in its plane z = p[2]."""
    xy = ellipse_points(p[:2], cov[:2, :2], N_SIGMA, n)
    return np.c_[xy, np.full(n + 1, p[2])]


def bounce_region(table: Table, p_bounce: FloatArray, margin_m: float = 0.1) -> FloatArray:
    """(5, 3) closed outline on the playing surface of `table` of the rectangle (in the table's axes)
    holding the bounce points (N, 3) [m], grown by `margin_m`."""
    q = table.to_table(np.asarray(p_bounce, dtype=np.float64).reshape(-1, 3))
    lo, hi = q[:, :2].min(axis=0) - margin_m, q[:, :2].max(axis=0) + margin_m
    corners = np.array([[lo[0], lo[1], 0.0], [hi[0], lo[1], 0.0], [hi[0], hi[1], 0.0], [lo[0], hi[1], 0.0]])
    w = table.to_world(corners)
    return np.vstack([w, w[:1]])


def log_flights_table(rec: rr.RecordingStream, data: FlightData, table: Table | None = None,
                      p_bounce: FloatArray | None = None) -> None:
    """The table outline and the net line of the table-tennis data (static); for other data, the
    outline of its bounces' region (`bounce_region`) on `table`."""
    if isinstance(data, TableTennisFlights):
        c = np.asarray(data.corners_m)
        rec.log("world/table", rr.LineStrips3D([np.vstack([c, c[:1]])], colors=[(90, 90, 200)],
                                               radii=rr.Radius.ui_points(1.5)), static=True)
        rec.log("world/net", rr.LineStrips3D([[[-0.9, 0.0, 0.0], [0.9, 0.0, 0.0]],
                                              [[-0.9, 0.0, 0.15], [0.9, 0.0, 0.15]]],
                                             colors=[(120, 120, 120)], radii=rr.Radius.ui_points(1.0)), static=True)
        return
    if table is None or p_bounce is None or len(p_bounce) == 0:
        return
    rec.log("world/table", rr.LineStrips3D([bounce_region(table, p_bounce)], colors=[(90, 90, 200)],
                                           radii=rr.Radius.ui_points(1.5)), static=True)


def log_flight_shot(rec: rr.RecordingStream, step: int, data: FlightData, shot: ShotResult,
                    priors: FlightPriors, z_cross_m: float = CROSSING_Z_M) -> None:
    """One test shot at step `step` of the ``shot`` timeline (its prediction to the crossing of z = `z_cross_m` [m])."""
    rec.set_time(SHOT_TIMELINE, sequence=step)
    track = data.shot(shot.shot_id).track
    pred = shot.prediction
    rec.log("world/measured", rr.Points3D(track.p_world, colors=[MEASURED_COLOR], radii=rr.Radius.ui_points(3.0)))
    n_used = pred.n_frames if pred is not None else 0
    rec.log("world/window", rr.Points3D(track.p_world[:n_used], colors=[WINDOW_COLOR], radii=rr.Radius.ui_points(4.5)))
    if shot.events.bounce_index >= 0:
        rec.log("world/measured_bounce", rr.Points3D([track.p_world[shot.events.bounce_index]],
                                                     colors=[MEASURED_EVENT_COLOR], radii=0.014))
    else:
        rec.log("world/measured_bounce", rr.Clear(recursive=False))
    if shot.events.status == "ok":
        rec.log("world/measured_crossing", rr.Points3D([shot.events.crossing_p_world], colors=[MEASURED_EVENT_COLOR],
                                                       radii=0.016, labels=["measured crossing"]))
    else:
        rec.log("world/measured_crossing", rr.Clear(recursive=False))
    if pred is None:
        rec.log("world/predicted", rr.Clear(recursive=True))
        return
    path, rings = flight_tube(pred, priors, z_cross_m)
    rec.log("world/predicted/path", rr.LineStrips3D([path], colors=[PREDICTED_COLOR], radii=rr.Radius.ui_points(2.0)))
    rec.log("world/predicted/tube", rr.LineStrips3D(rings, colors=[TUBE_COLOR], radii=rr.Radius.ui_points(0.8)))
    if np.isfinite(pred.p_bounce).all():
        rec.log("world/predicted/bounce", rr.Points3D([pred.p_bounce], colors=[PREDICTED_COLOR], radii=0.014))
    if pred.status == "ok":
        label = f"{shot.shot_id}: {shot.error_mm:.0f} mm" if np.isfinite(shot.error_mm) else shot.shot_id
        rec.log("world/predicted/crossing", rr.Points3D([pred.p_world], colors=[PREDICTED_COLOR], radii=0.016,
                                                        labels=[label]))
        rec.log("world/predicted/crossing_3sigma", rr.LineStrips3D([_crossing_ellipse(pred.p_world, pred.cov_p)],
                                                                   colors=[PREDICTED_COLOR],
                                                                   radii=rr.Radius.ui_points(1.5)))
    else:
        rec.log("world/predicted/crossing", rr.Clear(recursive=False))
        rec.log("world/predicted/crossing_3sigma", rr.Clear(recursive=False))
    if np.isfinite(shot.error_mm):
        rec.log("errors/crossing_mm", rr.Scalars([shot.error_mm]))
    if np.isfinite(shot.bounce_error_mm):
        rec.log("errors/bounce_mm", rr.Scalars([shot.bounce_error_mm]))


def write_flights_recording(path: str | Path, data: FlightData, result: BenchmarkResult, *,
                            overwrite: bool = False, shot_ids: Sequence[str] | None = None,
                            table: Table | None = None) -> Path:
    """Write every test shot of `result` (or those in `shot_ids`) to an ``.rrd`` file; returns its path.
    `table`: the table of data other than the table-tennis data's (its outline is drawn)."""
    if result.folds:
        fold_priors = dict(zip(result.folds, result.priors, strict=True))
    else:  # predicted with one set of priors
        fold_priors = {r.cv_fold: result.priors[0] for r in result.shots}
    wanted = None if shot_ids is None else set(shot_ids)
    bounces = np.array([data.shot(r.shot_id).track.p_world[r.events.bounce_index] for r in result.shots
                        if r.events.bounce_index >= 0]).reshape(-1, 3)
    center = np.zeros(3) if table is None or isinstance(data, TableTennisFlights) else table.point_m
    with recording_to(path, blueprint=flights_blueprint(center), overwrite=overwrite,
                      application_id="estim_flights") as rec:
        log_flights_table(rec, data, table, bounces)
        rec.log("errors/crossing_mm", rr.SeriesLines(colors=[PREDICTED_COLOR], names=["crossing error"]), static=True)
        rec.log("errors/bounce_mm", rr.SeriesLines(colors=[WINDOW_COLOR], names=["first-bounce error"]), static=True)
        step = 0
        for shot in result.shots:
            if wanted is not None and shot.shot_id not in wanted:
                continue
            log_flight_shot(rec, step, data, shot, fold_priors[shot.cv_fold],
                            float(result.summary.get("z_cross_m", CROSSING_Z_M)))
            step += 1
    return Path(path)
