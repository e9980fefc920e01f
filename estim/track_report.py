"""One flight tracked from detection files: frames from per-camera stamps, the estimator run, a JSON-safe report.

`estim track` is a thin shell over this module:

- `pixel_frames` puts the pixel detections of cameras that share a clock on common
  frames: stamps of different cameras closer than half the frame period (the smallest
  median stamp step of any camera) are one frame, stamped with the earliest of them;
- `track_flight` runs one estimator over a track: a batch one once over the whole
  track (its states are the smoothed trajectory at every frame time), a causal one
  frame by frame (its states are the filtered estimate after each frame, from that
  frame and the ones before it only; its final estimate is the one after the last frame);
- `report` turns the result into the JSON object `estim track --json` writes
  (docs/architecture.md, "What the commands write").

Cameras on clocks of their own (``time_offsets=`` in the options: "estimate" with gtsam or
isam2, or known offsets): the track holds each camera's detections at its own stamps
(`PixelDetections.pixel_track` at 1 ns), the estimator puts them on the reference clock, and
the states are at the frames' reference-clock times; the report's offsets are the estimate's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from estim.ballistic.crossing import Crossing
from estim.ballistic.estimate import BallisticEstimate
from estim.errors import InsufficientDataError, InvalidInputError
from estim.geometry.camera import Rig
from estim.geometry.plane import Plane
from estim.io.detections import PixelDetections
from estim.tracks import PixelTrack, PointTrack
from estim.typing import FloatArray

__all__ = ["FlightTrack", "TrackedState", "frame_period_s", "json_safe", "pixel_frames", "report", "track_flight"]

SAME_FRAME_FRACTION = 0.5
"""Stamps of different cameras closer than this fraction of the frame period are one frame."""


def frame_period_s(detections: PixelDetections) -> float | None:
    """The frame period [s]: the smallest median stamp step of any camera with two or more
    detections (None when no camera has two)."""
    steps = [float(np.median(np.diff(c.t_s))) for c in detections.cameras if len(c) >= 2]
    return min(steps) if steps else None


def pixel_frames(detections: PixelDetections, rig: Rig) -> PixelTrack:
    """The detections on common frames (`PixelDetections.pixel_track`), stamps closer than half the
    frame period being one frame (`frame_period_s`; 1 ns for a file of single detections).

    Columns follow the rig's cameras; a camera without a detection at a frame is NaN there.
    """
    period = frame_period_s(detections)
    tol_s = 1e-9 if period is None else SAME_FRAME_FRACTION * period * (1.0 - 1e-9)
    return detections.pixel_track(rig, tol_s=max(tol_s, 1e-9))


@dataclass(frozen=True, eq=False)
class TrackedState:
    """The estimated ball at one frame time: [p_world [m], v_world [m/s]] `mean` (6,) and `cov` (6, 6)."""

    t_s: float
    mean: FloatArray
    cov: FloatArray


@dataclass(frozen=True, eq=False)
class FlightTrack:
    """What `track_flight` found.

    Attributes
    ----------
    estimate : BallisticEstimate
        The batch estimate, or a causal estimator's estimate after the last frame.
    states : tuple of TrackedState
        Per frame time: the smoothed state (batch), or the filtered one after that frame
        (causal; frames before the estimator initialised have none).
    causal : bool
        Whether a causal estimator made it.
    n_frames : int
        Frames of the track (with or without detections).
    crossing : Crossing or None
        The first crossing of the plane asked for, after the first frame used (None when
        none was asked for, or the estimated flight never crosses it: `crossing_note` says so).
    crossing_note : str or None
        Why there is no crossing when one was asked for.
    """

    estimate: BallisticEstimate
    states: tuple[TrackedState, ...]
    causal: bool
    n_frames: int
    crossing: Crossing | None = None
    crossing_note: str | None = None


def _track_arrays(track: PixelTrack | PointTrack) -> tuple[FloatArray, FloatArray]:
    if isinstance(track, PixelTrack):
        return np.asarray(track.t_s), np.asarray(track.uv_px)
    if isinstance(track, PointTrack):
        return np.asarray(track.t_s), np.asarray(track.p_world)
    raise InvalidInputError(f"track must be an estim.PixelTrack or PointTrack, got {type(track).__name__}")


def track_flight(spec: Any, sensor: Any, track: PixelTrack | PointTrack, *, plane: Plane | None = None,
                 **options: Any) -> FlightTrack:
    """Run the estimator `spec` (an `estim.ballistic.registry.EstimatorSpec`) over `track`.

    Parameters
    ----------
    spec : EstimatorSpec
        Batch (``spec.online`` False: one solve over the whole track) or causal
        (an `OnlineTracker` fed the frames in order).
    sensor : Rig or sensor model
        The first argument of `estim.estimate_ballistic`.
    track : PixelTrack or PointTrack
    plane : Plane, optional
        The plane whose crossing is wanted.
    **options
        The keyword arguments of `EstimatorSpec.estimate` (sigma_px, magnus_k, bounce, ...).

    Raises
    ------
    InsufficientDataError
        Too few frames; a causal estimator that never initialised.
    """
    t_s, z = _track_arrays(track)
    clocked = options.get("time_offsets") is not None
    if spec.online:
        tracker = spec.make_tracker(sensor, **options)
        states = []
        est = None

        def keep(out: BallisticEstimate | None) -> None:
            nonlocal est
            if out is not None and (est is None or out.t_s != est.t_s):
                states.append(TrackedState(float(out.t_s), np.array(out.mean), np.array(out.cov)))
            est = out if out is not None else est

        for t, zk in zip(t_s, z):
            keep(tracker.update(float(t), zk))
        if clocked:
            keep(tracker.flush())            # the frames the clock alignment still held
        if est is None:
            raise InsufficientDataError(f"{spec.name!r} could not initialise from the {len(t_s)} frame(s) of the track")
    else:
        est = spec.estimate(sensor, track, **options)
        states = []
        if est.time_offsets is not None and isinstance(track, PixelTrack):
            from estim.ballistic.clock import shifted_track

            t_s = shifted_track(track, est.time_offsets.offsets_s).t_s      # the frames on the reference clock
        for t in t_s:
            mean, cov = est.state_at(float(t))
            states.append(TrackedState(float(t), mean, cov))
    crossing, note = None, None
    if plane is not None:
        from estim.errors import GeometryError

        try:
            crossing = est.crossing(plane)
        except GeometryError as exc:
            note = str(exc)
    return FlightTrack(est, tuple(states), bool(spec.online), len(t_s), crossing, note)


# ------------------------------------------------------------------------------------------- the report
def json_safe(value: Any) -> Any:
    """`value` with numpy scalars and arrays as plain numbers and lists, tuples as lists, mappings with
    string keys, non-finite floats as None and anything else as its ``str``."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        x = float(value)
        return x if math.isfinite(x) else None
    if isinstance(value, str) or value is None:
        return value
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, dict) or hasattr(value, "items"):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return str(value)


def report(flight: FlightTrack, *, camera_names: tuple[str, ...] | list[str]) -> dict[str, Any]:
    """The JSON object of `estim track --json` (docs/architecture.md, "What the commands write").

    ``time_offsets_s`` maps each camera to the seconds added to its stamps to put them on
    the reference clock (the first camera's), ``time_offsets_sd_s`` their standard deviations:
    the estimate's when it has offsets, else 0 (the stamps as they are).
    """
    est = flight.estimate
    names = [str(n) for n in camera_names]
    states = [{"t_s": s.t_s, "p_world": s.mean[:3], "v_world": s.mean[3:6], "cov": s.cov} for s in flight.states]
    bounces = [{"t_s": b.t_s, "p_world": b.p_world, "cov_p": b.cov_p, "predicted": bool(b.predicted)}
               for b in est.bounces]
    c = flight.crossing
    crossing = None if c is None else {"t_s": c.t_s, "p_world": c.p_world, "cov_p": c.cov_p, "var_t_s": c.var_t_s}
    out = {
        "estimator": est.method,
        "causal": flight.causal,
        "rig": names,
        "n_frames": flight.n_frames,
        "states": states,
        "bounces": bounces,
        "crossing": crossing,
        "crossing_note": flight.crossing_note,
        "time_offsets_s": est.time_offsets.as_dict() if est.time_offsets is not None else {n: 0.0 for n in names},
        "time_offsets_sd_s": est.time_offsets.sd_dict() if est.time_offsets is not None else {n: 0.0 for n in names},
        "flags": list(est.flags),
        "info": est.info,
    }
    return json_safe(out)
