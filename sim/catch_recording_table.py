"""The Rerun recording of `estim catch --rrd` on a table-tennis scenario.

What `sim.catch_recording` records for any catch (cameras, images with detections, the true
ball, each estimator's predicted crossing with its 3-sigma ellipsoid, the catch-plane view,
the errors, the arm each estimator drove), and the table tennis:

- ``world/table/top``, ``world/table/net``: the playing surface and the net as boxes, in the
  table's and the net's colours (static);
- ``world/predicted/{estimator}/path``: each frame's predicted path from that frame through
  the bounce to the predicted crossing of the hitting plane (`CatchResult` frames with
  ``record_paths``), in the estimator's colour;
- ``world/predicted/{estimator}/tube``: 3-sigma rings of that path's position covariance
  across the direction of flight, every `RING_EVERY` path samples;
- ``world/predicted/{estimator}/bounce``: the estimate's first bounce (the ball's centre at
  contact) and its 3-sigma ellipse in the table's plane.

World frame, metres, as every 3-D entity of the recordings.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from estim.recording.estimates import (
    EstimateSeries,
    ellipse_points,
    log_estimate_series,
    plane_axes_label,
    plane_view_half_width_mm,
    zoom_half_width_mm,
)
from estim.recording.scene import (
    log_ground_grid,
    log_rig,
    log_stereo_track,
    log_true_crossing,
    set_frame_time,
    workspace_bounds,
)
from estim.recording.streams import recording_to
from estim.recording.style import estimator_color
from estim.recording.writers import ArmSeries, log_arm
from estim.typing import FloatArray
from sim.analytic import pixel_track
from sim.catch import CatchResult
from sim.scenario import Scenario

__all__ = ["record_table_catch"]

N_SIGMA = 3.0
RING_EVERY = 5        # a tube ring every this many path samples
PLANE_PATCH_M = 1.6   # the hitting plane's patch in the 3-D view [m]
NET_THICKNESS_M = 0.01


def _ring(center: FloatArray, cov: FloatArray, direction: FloatArray, n: int = 24) -> FloatArray:
    """(n + 1, 3) N_SIGMA ring of a position covariance (3, 3) [m^2] across `direction`."""
    d = direction / max(float(np.linalg.norm(direction)), 1e-9)
    a = np.cross(d, [0.0, 0.0, 1.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(d, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    basis = np.stack([a, np.cross(d, a)], 1)  # (3, 2)
    ab = ellipse_points(np.zeros(2), basis.T @ cov @ basis, N_SIGMA, n)
    return center[None] + ab @ basis.T


def log_table(rec: rr.RecordingStream, scenario: Scenario) -> None:
    """The playing surface and the net as boxes (static), in the table's colours."""
    t = scenario.table_spec
    length, width = t.size_m
    rec.log("world/table/top", rr.Boxes3D(centers=[[0.0, 0.0, t.height_m - 0.5 * t.top_thickness_m]],
                                          half_sizes=[[0.5 * width, 0.5 * length, 0.5 * t.top_thickness_m]],
                                          colors=[tuple(t.rgb)], fill_mode="solid"), static=True)
    if t.net_height_m > 0.0:
        rec.log("world/table/net", rr.Boxes3D(centers=[[0.0, 0.0, t.height_m + 0.5 * t.net_height_m]],
                                              half_sizes=[[0.5 * width + t.net_overhang_m, 0.5 * NET_THICKNESS_M,
                                                           0.5 * t.net_height_m]],
                                              colors=[tuple(t.net_rgb)], fill_mode="solid"), static=True)


def log_predicted_paths(rec: rr.RecordingStream, result: CatchResult) -> None:
    """Per frame: the estimator's predicted path, its 3-sigma tube and its first bounce with its
    3-sigma ellipse in the table's plane through it (module docstring)."""
    base = f"world/predicted/{result.estimator}"
    color = estimator_color(result.estimator)
    for f in result.frames:
        set_frame_time(rec, f.frame, f.t_s)
        if f.path_world is None or not np.isfinite(f.path_world).all(axis=1).any():
            rec.log(base, rr.Clear(recursive=True))
            continue
        ok = np.isfinite(f.path_world).all(axis=1)
        path, cov = f.path_world[ok], f.path_cov[ok]
        rec.log(f"{base}/path", rr.LineStrips3D([path], colors=[color], radii=rr.Radius.ui_points(1.5)))
        rings = [_ring(path[j], cov[j], path[min(j + 1, len(path) - 1)] - path[max(j - 1, 0)])
                 for j in range(RING_EVERY, len(path), RING_EVERY) if np.isfinite(cov[j]).all()]
        rec.log(f"{base}/tube", rr.LineStrips3D(rings, colors=[color], radii=rr.Radius.ui_points(0.7)))
        if f.bounce_world is not None and np.isfinite(f.bounce_world).all():
            p = f.bounce_world
            ring = ellipse_points(p[:2], f.bounce_cov[:2, :2], N_SIGMA, 48)
            rec.log(f"{base}/bounce", rr.Points3D([p], colors=[color], radii=0.01))
            rec.log(f"{base}/bounce_3sigma", rr.LineStrips3D([np.c_[ring, np.full(len(ring), p[2])]],
                                                             colors=[color], radii=rr.Radius.ui_points(1.5)))
        else:
            rec.log(f"{base}/bounce", rr.Clear(recursive=False))
            rec.log(f"{base}/bounce_3sigma", rr.Clear(recursive=False))


def record_table_catch(path: Path | None, scenario: Scenario, results: list[CatchResult], *,
                       overwrite: bool = False, spawn: bool = False) -> Path | None:
    """`out/catch.rrd` of one table-tennis throw caught by each estimator of `results` (the same
    throw; each run with ``record_paths``): module docstring."""
    from estim.recording.blueprints import catch_blueprint
    from estim.recording.estimates import log_plane_view, plane_view_mm

    first = results[0]
    n = sum(1 for f in first.frames if f.frame < scenario.n_frames)
    frames = first.frames[:n]
    track = pixel_track(np.array([f.t_s for f in frames]), np.array([f.uv_px for f in frames]))
    p_true = np.array([f.ball_world for f in frames])
    plane, crossing = scenario.catch_plane, first.true_crossing

    def column(result: CatchResult, key: str) -> np.ndarray:
        return np.array([getattr(f, key) for f in result.frames])

    series, arms = [], {}
    for r in results:
        fr, t = column(r, "frame"), column(r, "t_s")
        series.append(EstimateSeries(r.estimator, fr, t, column(r, "crossing_error_m"),
                                     column(r, "predicted_crossing"), column(r, "predicted_cov")))
        arms[r.estimator] = ArmSeries(fr, t, column(r, "link_world"), column(r, "capture_world"),
                                      column(r, "target_world"), column(r, "arm_to_target_m"))
    t = scenario.table_spec
    table_corners = np.array([[sx * 0.5 * t.size_m[1], sy * 0.5 * t.size_m[0], 0.0]
                              for sx in (-1, 1) for sy in (-1, 1)])
    links = [a.links_world.reshape(-1, 3) for a in arms.values()]
    bounds = workspace_bounds(p_true, crossing if np.isfinite(crossing).all() else None, table_corners, *links)
    zoom = zoom_half_width_mm(series)
    radius = first.capture_radius_m
    centre = plane_view_mm(plane, crossing)[0]
    blueprint = catch_blueprint(scenario.rig, bounds=bounds, plane_view=(centre, plane_view_half_width_mm(radius)),
                                zoom_half_width_mm=zoom, error_range_mm=2.0 * zoom, arm=True,
                                estimators=[s.name for s in series],
                                plane_axes=plane_axes_label(scenario.catch_plane))
    names = "-".join(r.estimator for r in results)
    with recording_to(path, spawn=spawn, overwrite=overwrite, recording_id=f"catch-{scenario.name}-seed{first.seed}-"
                      f"{names}", blueprint=blueprint) as rec:
        log_rig(rec, scenario.rig, plane=plane, plane_size_m=PLANE_PATCH_M, plane_center_m=crossing)
        lo, hi = bounds
        log_ground_grid(rec, (lo[0], hi[0]), (lo[1], hi[1]), 0.5)
        log_table(rec, scenario)
        log_true_crossing(rec, plane, crossing, capture_radius_m=radius)
        log_plane_view(rec, plane, crossing, capture_radius_m=radius, zoom_half_width_mm=zoom)
        images = first.images if first.images is not None and len(first.images) == n else None
        log_stereo_track(rec, scenario.rig, track, images=images, p_world_true=p_true,
                         ball_radius_m=scenario.ball.radius_m)
        for s in series:
            log_estimate_series(rec, s, plane=plane)
        for name, arm in arms.items():
            log_arm(rec, name, arm)
        for r in results:
            log_predicted_paths(rec, r)
    return None if path is None else Path(path)
