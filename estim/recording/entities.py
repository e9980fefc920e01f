"""Entity paths, timelines and the checks shared by every recording module.

The entity tree mirrors the frame tree (docs/conventions.md, "Frames")::

    world                               ViewCoordinates RIGHT_HAND_Z_UP (static)
    world/ground                        LineStrips3D grid in z = 0, fitted to the workspace (static)
    world/catch_plane                   Mesh3D patch around the crossing + ``/outline`` (static)
    world/catch_plane/capture           LineStrips3D circle: the capture radius around the true crossing
    world/{cam}                         Transform3D camera -> world (static, ParentFromChild)
    world/{cam}/image                   Pinhole K, RDF (static); Image HxWx3 uint8 (per frame)
    world/{cam}/image/bounds            LineStrips2D: the image border [px] (static)
    world/{cam}/image/detection         Points2D [px] (per frame; empty when missing)
    world/{cam}/image/candidates        Points2D [px] of candidate blobs (per frame)
    world/ball/true                     Points3D [m] (per frame)
    world/ball/true_path                LineStrips3D [m] of the whole path (static)
    world/ball/true_crossing            LineStrips3D cross-hair at the true crossing (static)
    world/estimates/{name}/ball         Points3D + ``/cov`` Ellipsoids3D (per frame)
    world/estimates/{name}/crossing     Points3D + ``/cov`` Ellipsoids3D (per frame)
    world/robot/{name}/...              the arm driven by estimator {name} (`estim catch`)
    catch_plane/...                     the 2-D catch-plane view, (y, z) [mm] (`estimates`)
    plots/pixels/{cam}/u, .../v         Scalars [px] (per frame; empty when missing)
    plots/crossing_error_mm/{name}      Scalars [mm] (per frame)
    plots/arm_to_target_mm/{name}       Scalars [mm] (per frame, `estim catch`)
"""

from __future__ import annotations

import re
from collections.abc import Iterable

import numpy as np
import rerun as rr

from estim.errors import InvalidInputError
from estim.geometry.camera import Camera, Rig, StereoRig
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_int

FRAME_TIMELINE = "frame"
TIME_TIMELINE = "time"
THROW_TIMELINE = "throw"
CYCLE_TIMELINE = "cycle"

WORLD = "world"
GROUND_ENTITY = "world/ground"
PLANE_ENTITY = "world/catch_plane"
TRUE_BALL_ENTITY = "world/ball/true"
TRUE_CROSSING_ENTITY = "world/ball/true_crossing"
ESTIMATES_ENTITY = "world/estimates"
ROBOT_ENTITY = "world/robot"
PLANE_VIEW_ENTITY = "catch_plane"
PLOTS_ENTITY = "plots"
PIXELS_ENTITY = "plots/pixels"
CROSSING_ERROR_ENTITY = "plots/crossing_error_mm"
ARM_ERROR_ENTITY = "plots/arm_to_target_mm"
JACNET_ENTITY = "world/jacnet"
JACNET_PLOTS_ENTITY = "plots/jacnet"

_NAME_RE = re.compile(r"^[A-Za-z0-9_\-]+$")
_ENTITY_RE = re.compile(r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")


def cameras_of(rig_or_cameras: StereoRig | Iterable[Camera]) -> tuple[Camera, ...]:
    """The cameras of a rig or an iterable of cameras, checked for entity-safe, unique names."""
    if isinstance(rig_or_cameras, Rig):  # a StereoRig or a rig of n cameras
        cameras = rig_or_cameras.cameras
    elif isinstance(rig_or_cameras, Camera):
        cameras = (rig_or_cameras,)
    else:
        try:
            cameras = tuple(rig_or_cameras)
        except TypeError:
            raise InvalidInputError(
                f"rig_or_cameras must be a StereoRig or an iterable of Camera, got {type(rig_or_cameras).__name__}"
            ) from None
    if not cameras:
        raise InvalidInputError("rig_or_cameras holds no camera")
    for i, cam in enumerate(cameras):
        if not isinstance(cam, Camera):
            raise InvalidInputError(f"rig_or_cameras[{i}] must be an estim.Camera, got {type(cam).__name__}")
        if not _NAME_RE.match(cam.name):
            raise InvalidInputError(
                f"camera name {cam.name!r} is not a valid entity path part (letters, digits, _ and -)"
            )
    names = [cam.name for cam in cameras]
    if len(set(names)) != len(names):
        raise InvalidInputError(f"camera names must be unique to get distinct entity paths, got {names}")
    return tuple(cameras)


def image_entity(cam: Camera) -> str:
    """``world/{cam}/image``: the camera's pinhole and image space."""
    return f"{WORLD}/{cam.name}/image"


def pixel_entity(cam: Camera, coord: str) -> str:
    """``plots/pixels/{cam}/{coord}`` (coord ``u`` or ``v``)."""
    return f"{PIXELS_ENTITY}/{cam.name}/{coord}"


def check_entity(entity: str, what: str = "entity") -> str:
    """`entity` if it is a path like ``world/ball/true`` (letters, digits, ``_``, ``-``), else raise."""
    if not isinstance(entity, str) or not _ENTITY_RE.match(entity):
        raise InvalidInputError(f"{what} must be a path like 'world/ball/true', got {entity!r}")
    return entity


def check_name(name: str, what: str = "name") -> str:
    """`name` if it is one entity path part (letters, digits, ``_``, ``-``), else raise."""
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise InvalidInputError(f"{what} must be made of letters, digits, _ and - (one entity path part), "
                                f"got {name!r}")
    return name


def check_image(img: np.ndarray, cam: Camera, name: str) -> np.ndarray:
    arr = np.asarray(img)
    want = (cam.height, cam.width, 3)
    if arr.shape != want:
        raise InvalidInputError(f"{name} for camera {cam.name!r} must have shape {want} (H, W, RGB), got {arr.shape}")
    if arr.dtype != np.uint8:
        raise InvalidInputError(f"{name} for camera {cam.name!r} must be uint8, got {arr.dtype}")
    return arr


def points2d(uv: FloatArray, radius_px: float, color: tuple[int, ...], **kw: object) -> rr.Points2D:
    """Points2D of the finite rows of `uv` (N, 2) [px]; an all-NaN `uv` gives an empty batch."""
    finite = uv[np.isfinite(uv).all(axis=1)]
    return rr.Points2D(finite, radii=radius_px, colors=color, **kw)  # type: ignore[arg-type]


def finite_segments(p: FloatArray) -> list[FloatArray]:
    """Runs of consecutive finite rows of `p` (N, D) with at least 2 points."""
    ok = np.isfinite(p).all(axis=1)
    segments, start = [], None
    for k, good in enumerate(np.append(ok, False)):
        if good and start is None:
            start = k
        elif not good and start is not None:
            if k - start >= 2:
                segments.append(p[start:k])
            start = None
    return segments


def frame_index(frame: int) -> int:
    return as_int(frame, "frame", min=0)


def throw_index(throw: int, what: str = "throw") -> int:
    return as_int(throw, what, min=0)


def time_s(t_s: float) -> float:
    try:
        t = float(t_s)
    except (TypeError, ValueError):
        raise InvalidInputError(f"t_s must be a number, got {t_s!r}") from None
    if not np.isfinite(t):
        raise InvalidInputError(f"t_s must be finite, got {t_s!r}")
    return t


def frame_array(frames: ArrayLike, n: int) -> np.ndarray:
    idx = np.asarray(frames)
    if idx.shape != (n,) or not np.issubdtype(idx.dtype, np.integer) or (idx < 0).any():
        raise InvalidInputError(f"frames must be {n} integers >= 0, got shape {idx.shape} dtype {idx.dtype}")
    return idx


def time_columns(frames: ArrayLike, t_s: ArrayLike, throw: int | None = None) -> list[rr.TimeColumn]:
    """The ``frame``/``time`` (and ``throw``) index columns of `rr.send_columns` for N rows."""
    idx = np.asarray(frames, dtype=np.int64)
    cols = [rr.TimeColumn(FRAME_TIMELINE, sequence=idx),
            rr.TimeColumn(TIME_TIMELINE, duration=np.asarray(t_s, dtype=np.float64))]
    if throw is not None:
        cols.append(rr.TimeColumn(THROW_TIMELINE, sequence=np.full(idx.shape[0], throw_index(throw), np.int64)))
    return cols
