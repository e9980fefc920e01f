"""Whole recordings from plain values: a throw, a dataset, a catch, a comparison of estimators.

Each writer opens the outputs (file and/or viewer, `streams.recording_to`), logs the
static scene (rig with image bounds, a ground grid fitted to the workspace, the catch
plane where the ball crosses it), the frames and the estimates, and finishes the file
(published only when complete). The callers in `sim` only turn their results into
arrays.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr

from estim.errors import InvalidInputError
from estim.geometry.camera import StereoRig
from estim.geometry.plane import Plane
from estim.io.dataset import Dataset
from estim.recording.blueprints import catch_blueprint, default_blueprint
from estim.recording.entities import ARM_ERROR_ENTITY, ROBOT_ENTITY, check_name, time_columns
from estim.recording.estimates import (
    EstimateSeries,
    log_estimate_series,
    log_plane_view,
    plane_axes_label,
    plane_view_half_width_mm,
    plane_view_mm,
    zoom_half_width_mm,
)
from estim.recording.scene import log_ground_grid, log_rig, log_stereo_track, log_true_crossing, workspace_bounds
from estim.recording.series import log_scalar_series
from estim.recording.streams import recording_to
from estim.recording.style import ARM_COLOR, estimator_color
from estim.tracks import PixelTrack, StereoTrack
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float_array, readonly_copy

_PLANE_PATCH_M = 0.8  # side of the drawn catch-plane patch around the crossing


@dataclass(frozen=True)
class ArmSeries:
    """The arm driven by one estimator, per frame (`estim catch`).

    Attributes
    ----------
    frames : array of int (N,); t_s : array (N,) [s]
    links_world : array (N, L, 3)
        Link origins, base first [m].
    capture_world : array (N, 3)
        The cup's capture point [m].
    target_world : array (N, 3)
        Where the arm is sent [m] (NaN before the first prediction).
    arm_to_target_m : array (N,)
        Distance of the capture point to the target [m].
    """

    frames: np.ndarray
    t_s: FloatArray
    links_world: FloatArray
    capture_world: FloatArray
    target_world: FloatArray
    arm_to_target_m: FloatArray

    def __post_init__(self) -> None:
        t = as_float_array(self.t_s, "t_s", (None,))
        n = t.shape[0]
        object.__setattr__(self, "t_s", readonly_copy(t))
        object.__setattr__(self, "frames", readonly_copy(np.asarray(self.frames, dtype=np.int64).reshape(n)))
        object.__setattr__(self, "links_world", readonly_copy(as_float_array(self.links_world, "links_world",
                                                                             (n, None, 3), allow_nan=True)))
        for name, shape in (("capture_world", (n, 3)), ("target_world", (n, 3)), ("arm_to_target_m", (n,))):
            object.__setattr__(self, name, readonly_copy(as_float_array(getattr(self, name), name, shape,
                                                                        allow_nan=True)))


def _images_or_none(images: object, n: int) -> object:
    if images is None:
        return None
    if len(images) < n:  # type: ignore[arg-type]
        raise InvalidInputError(f"images must hold at least one entry per frame ({n}), got {len(images)}")  # type: ignore[arg-type]
    return images[:n]  # type: ignore[index]


def _log_scene(rec: rr.RecordingStream, rig: StereoRig, plane: Plane | None, crossing: FloatArray | None,
               bounds: tuple[FloatArray, FloatArray]) -> None:
    log_rig(rec, rig, plane=plane, plane_size_m=_PLANE_PATCH_M, plane_center_m=crossing)
    lo, hi = bounds
    log_ground_grid(rec, (lo[0], hi[0]), (lo[1], hi[1]), 0.5)


def write_throw_recording(
    path: str | Path | None,
    rig: StereoRig,
    track: StereoTrack,
    images: Sequence[Sequence[np.ndarray | None] | None] | np.ndarray | None = None,
    p_world_true: ArrayLike | None = None,
    *,
    plane: Plane | None = None,
    application_id: str = "estim",
    recording_id: str | None = None,
    ball_radius_m: float | None = None,
    overwrite: bool = False,
    spawn: bool = False,
) -> Path | None:
    """Write one throw (rig, images, detections, truth) with `default_blueprint`; returns the path written."""
    if not isinstance(rig, StereoRig):
        raise InvalidInputError(f"rig must be an estim.StereoRig, got {type(rig).__name__}")
    if not isinstance(track, PixelTrack) or track.n_cameras != 2:
        raise InvalidInputError(f"track must be a two-camera estim.PixelTrack (StereoTrack), got "
                                f"{type(track).__name__}")
    p = None if p_world_true is None else as_float_array(p_world_true, "p_world_true", (track.n_frames, 3),
                                                         allow_nan=True)
    bounds = workspace_bounds(rig.cam_a.c_world, rig.cam_b.c_world, p)
    with recording_to(path, spawn=spawn, blueprint=default_blueprint(rig, bounds=bounds), overwrite=overwrite,
                      application_id=application_id, recording_id=recording_id) as rec:
        _log_scene(rec, rig, plane, None if p is None else _crossing_of_path(plane, p), bounds)
        log_stereo_track(rec, rig, track, images=images, p_world_true=p, ball_radius_m=ball_radius_m)
    return None if path is None else Path(path)


def _crossing_of_path(plane: Plane | None, p: FloatArray) -> FloatArray | None:
    """Where a sampled path comes closest to the plane (the drawn patch's centre)."""
    if plane is None:
        return None
    ok = np.isfinite(p).all(axis=1)
    if not ok.any():
        return None
    d = np.abs(plane.signed_distance(p[ok]))
    return p[ok][int(np.argmin(d))]


def write_dataset_recording(
    dataset: Dataset,
    path: str | Path | None,
    *,
    overwrite: bool = False,
    spawn: bool = False,
    application_id: str = "estim",
) -> Path | None:
    """A recording of every throw of a dataset (`estim view`).

    The rig, a ground grid fitted to the throws and the scenario's catch plane (when the
    metadata names one) are static; each throw is logged with ``throw=k`` (see
    `estim.recording`). The recording id is ``{scenario}-seed{seed}``, so recordings of
    the same dataset line up in the viewer.

    Parameters
    ----------
    dataset : estim.io.Dataset
    path : str or Path or None
        ``.rrd`` file to write; None with `spawn` only opens the viewer.
    overwrite : bool
        Replace an existing `path`.
    spawn : bool
        Also stream to a Rerun viewer (started if none is listening).

    Returns
    -------
    Path or None
        The file written, if any.
    """
    if not isinstance(dataset, Dataset):
        raise InvalidInputError(f"dataset must be an estim.io.Dataset, got {type(dataset).__name__}")
    content = dataset.metadata.get("scenario", {}).get("content", {})
    catch = content.get("catch", {})
    plane = Plane.x_equals(float(catch["plane_x_m"])) if isinstance(catch.get("plane_x_m"), (int, float)) else None
    diameter = content.get("ball", {}).get("diameter_m")
    paths = np.vstack([t.p_world_true for t in dataset.throws])
    bounds = workspace_bounds(*(cam.c_world for cam in dataset.rig.cameras), paths)
    several = len(dataset.throws) > 1
    with recording_to(path, spawn=spawn, blueprint=default_blueprint(dataset.rig, bounds=bounds),
                      overwrite=overwrite, application_id=application_id,
                      recording_id=f"{dataset.scenario_name}-seed{dataset.seed}") as rec:
        _log_scene(rec, dataset.rig, plane, _crossing_of_path(plane, dataset.throws[0].p_world_true), bounds)
        for k, throw in enumerate(dataset.throws):
            log_stereo_track(rec, dataset.rig, throw.track, images=throw.images, p_world_true=throw.p_world_true,
                             ball_radius_m=None if diameter is None else 0.5 * float(diameter),
                             throw=k if several else None)
    return None if path is None else Path(path)


def log_arm(rec: rr.RecordingStream, name: str, arm: ArmSeries) -> None:
    """The arm driven by estimator `name`: links, capture point and target per frame at
    ``world/robot/{name}/...``, and its distance to the target [mm] at ``plots/arm_to_target_mm/{name}``."""
    check_name(name, "estimator name")
    base = f"{ROBOT_ENTITY}/{name}"
    index = time_columns(arm.frames, arm.t_s)
    color = estimator_color(name)
    rec.send_columns(f"{base}/links", indexes=index,
                     columns=rr.LineStrips3D.columns(strips=list(arm.links_world)))
    rec.log(f"{base}/links", rr.LineStrips3D.from_fields(colors=ARM_COLOR, radii=0.03), static=True)
    for entity, p, style in (
        ("capture_point", arm.capture_world, rr.Points3D.from_fields(radii=rr.Radius.ui_points(5.0), colors=color)),
        ("target", arm.target_world, rr.Points3D.from_fields(radii=rr.Radius.ui_points(3.0), colors=(255, 0, 255))),
    ):
        ok = np.isfinite(p).all(axis=1)
        rec.send_columns(f"{base}/{entity}", indexes=index,
                         columns=rr.Points3D.columns(positions=p[ok]).partition(ok.astype(np.int64)))
        rec.log(f"{base}/{entity}", style, static=True)
    log_scalar_series(rec, f"{ARM_ERROR_ENTITY}/{name}", arm.frames, arm.t_s, 1e3 * arm.arm_to_target_m,
                      name=name, color=color)


def write_catch_recording(
    path: str | Path | None,
    rig: StereoRig,
    plane: Plane,
    track: StereoTrack,
    p_world_true: ArrayLike,
    true_crossing_world: ArrayLike,
    estimates: Sequence[EstimateSeries],
    *,
    images: object = None,
    capture_radius_m: float | None = None,
    ball_radius_m: float | None = None,
    arms: Mapping[str, ArmSeries] | None = None,
    application_id: str = "estim",
    recording_id: str | None = None,
    overwrite: bool = False,
    spawn: bool = False,
) -> Path | None:
    """A throw with the estimates of several estimators (`estim catch`, `estim compare`), with `catch_blueprint`.

    Parameters
    ----------
    path : str or Path or None
        ``.rrd`` file (None with `spawn`: only the viewer).
    rig, plane : the cameras and the catch plane
    track : StereoTrack
        The detections of the N camera frames.
    p_world_true : array, shape (N, 3)
        True ball centres at the frame times [m].
    true_crossing_world : array, shape (3,)
        Where the ball really crosses the plane [m].
    estimates : sequence of EstimateSeries
        One per estimator asked for (each in its own colour; a name at most once).
    images : array (N, 2, H, W, 3) uint8 or sequence, optional
        The rendered frames, whenever there were any.
    capture_radius_m : float, optional
        The catch criterion's radius [m], drawn around the true crossing.
    ball_radius_m : float, optional
    arms : mapping name -> ArmSeries, optional
        The arm each estimator drove (`estim catch`).
    spawn : bool
        Also stream to a viewer (started if none is listening).
    """
    names = [s.name for s in estimates]
    if len(set(names)) != len(names):
        raise InvalidInputError(f"estimator names must be unique, got {names}")
    n = track.n_frames
    p_true = as_float_array(p_world_true, "p_world_true", (n, 3), allow_nan=True)
    crossing = as_float_array(true_crossing_world, "true_crossing_world", (3,))
    links = [] if not arms else [a.links_world.reshape(-1, 3) for a in arms.values()]
    bounds = workspace_bounds(*(cam.c_world for cam in rig.cameras), p_true, crossing, *links)
    with recording_to(path, spawn=spawn, overwrite=overwrite, application_id=application_id,
                      recording_id=recording_id, blueprint=_catch_layout(rig, plane, crossing, capture_radius_m,
                                                                         bounds, estimates, arm=bool(arms))) as rec:
        _log_scene(rec, rig, plane, crossing, bounds)
        log_true_crossing(rec, plane, crossing, capture_radius_m=capture_radius_m)
        log_plane_view(rec, plane, crossing, capture_radius_m=capture_radius_m,
                       zoom_half_width_mm=zoom_half_width_mm(estimates))
        log_stereo_track(rec, rig, track, images=_images_or_none(images, n), p_world_true=p_true,
                         ball_radius_m=ball_radius_m)
        for series in estimates:
            log_estimate_series(rec, series, plane=plane)
        for name, arm in (arms or {}).items():
            log_arm(rec, name, arm)
    return None if path is None else Path(path)


def _catch_layout(rig: StereoRig, plane: Plane, crossing: FloatArray, capture_radius_m: float | None,
                  bounds: tuple[FloatArray, FloatArray], estimates: Sequence[EstimateSeries], *,
                  arm: bool) -> object:
    centre = plane_view_mm(plane, crossing)[0]
    zoom = zoom_half_width_mm(estimates)
    # the error axis: the zoom's scale, so that the converged estimators are told apart (early frames run off)
    return catch_blueprint(rig, bounds=bounds, plane_view=(centre, plane_view_half_width_mm(capture_radius_m)),
                           zoom_half_width_mm=zoom, error_range_mm=2.0 * zoom, arm=arm,
                           estimators=[s.name for s in estimates], plane_axes=plane_axes_label(plane))
