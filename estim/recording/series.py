"""Time series: pixels [px] and errors [mm] in separate plots, one `rr.send_columns` call per series."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import rerun as rr

from estim.errors import InvalidInputError
from estim.geometry.camera import Camera, StereoRig
from estim.recording.entities import cameras_of, check_entity, pixel_entity, time_columns
from estim.recording.style import camera_series_color
from estim.tracks import PixelTrack, StereoTrack
from estim.typing import ArrayLike
from estim.validation import as_float_array


def log_scalar_series(
    rec: rr.RecordingStream,
    entity: str,
    frames: ArrayLike,
    t_s: ArrayLike,
    values: ArrayLike,
    *,
    name: str | None = None,
    color: tuple[int, int, int] | None = None,
    throw: int | None = None,
) -> None:
    """One scalar time series in one `rr.send_columns` call, with its line style (static).

    Parameters
    ----------
    entity : str
        E.g. ``plots/crossing_error_mm/isam2``.
    frames : array of int, shape (N,)
        ``frame`` timeline values.
    t_s : array, shape (N,)
        ``time`` timeline values [s].
    values : array, shape (N,)
        The values (NaN: an empty row, which breaks the line; no NaN is written).
    name, color
        Legend name and RGB colour (``SeriesLines``); None leaves Rerun's defaults.
    throw : int, optional
        ``throw`` timeline value of every row.
    """
    check_entity(entity)
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    idx = np.asarray(frames)
    t = as_float_array(t_s, "t_s", (v.shape[0],))
    if idx.shape != v.shape:
        raise InvalidInputError(f"frames must have shape {v.shape} like values, got {idx.shape}")
    if name is not None or color is not None:
        style = rr.SeriesLines(names=name, colors=color) if color is not None else rr.SeriesLines(names=name)
        rec.log(entity, style, static=True)
    if v.shape[0] == 0:
        return
    ok = np.isfinite(v)
    rec.send_columns(entity, indexes=time_columns(idx, t, throw),
                     columns=rr.Scalars.columns(scalars=v[ok]).partition(ok.astype(np.int64)))


def log_pixel_series(
    rec: rr.RecordingStream,
    rig_or_cameras: StereoRig | Iterable[Camera],
    track: StereoTrack,
    *,
    throw: int | None = None,
) -> None:
    """Log the detections of `track` as time series ``plots/pixels/{cam}/u`` and ``.../v`` [px].

    One row per frame and coordinate (a missing detection is an empty row: no value,
    no NaN), sent as columns. Each camera has its own colours (`style.CAMERA_SERIES_COLORS`),
    none of them an estimator's.
    """
    cameras = cameras_of(rig_or_cameras)
    if not isinstance(track, PixelTrack):
        raise InvalidInputError(f"track must be an estim.PixelTrack (a StereoTrack for two cameras), "
                                f"got {type(track).__name__}")
    if len(cameras) != track.uv_px.shape[1]:
        raise InvalidInputError(f"track has {track.uv_px.shape[1]} cameras, the rig {len(cameras)}")
    frames = np.arange(track.n_frames)
    for i, cam in enumerate(cameras):
        for j, coord in enumerate(("u", "v")):
            log_scalar_series(rec, pixel_entity(cam, coord), frames, track.t_s, track.uv_px[:, i, j],
                              name=f"{cam.name} {coord}", color=camera_series_color(i, coord), throw=throw)
