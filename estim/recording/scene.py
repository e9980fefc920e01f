"""The scene: rig, ground, catch plane, camera frames (images, detections) and the true ball.

One idea, so one module despite its length: the scene's Rerun entities.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import rerun as rr

from estim.errors import InvalidInputError
from estim.geometry.camera import Camera, Rig, StereoRig
from estim.geometry.plane import Plane
from estim.recording.entities import (
    FRAME_TIMELINE,
    GROUND_ENTITY,
    PLANE_ENTITY,
    THROW_TIMELINE,
    TIME_TIMELINE,
    TRUE_BALL_ENTITY,
    TRUE_CROSSING_ENTITY,
    WORLD,
    cameras_of,
    check_entity,
    check_image,
    finite_segments,
    frame_array,
    frame_index,
    image_entity,
    points2d,
    throw_index,
    time_columns,
    time_s,
)
from estim.recording.style import (
    BALL_GREEN,
    BOUNDS_COLOR,
    CANDIDATE_COLOR,
    CAPTURE_COLOR,
    DETECTION_COLOR,
    GROUND_COLOR,
    PATH_COLOR,
    PLANE_COLOR,
    PLANE_EDGE_COLOR,
    TRUTH_COLOR,
)
from estim.tracks import PixelTrack, StereoTrack
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float, as_float_array, as_int, as_positive, to_float


# ---------------------------------------------------------------------- static scene
def log_rig(
    rec: rr.RecordingStream,
    rig_or_cameras: StereoRig | Iterable[Camera],
    *,
    plane: Plane | None = None,
    plane_size_m: float = 2.0,
    plane_center_m: ArrayLike | None = None,
    ground_size_m: float | None = None,
    image_plane_distance_m: float = 0.3,
) -> None:
    """Log the static scene: world axes, cameras (poses, pinholes, image bounds), ground, catch plane.

    Parameters
    ----------
    rec : rerun.RecordingStream
    rig_or_cameras : StereoRig or iterable of Camera
        Camera names must be unique and made of letters, digits, ``_`` and ``-``.
    plane : Plane, optional
        The catch plane, drawn as a square of side `plane_size_m` [m] at ``world/catch_plane``.
    plane_size_m : float
        Side of the drawn catch plane [m].
    plane_center_m : array, shape (3,), optional
        Centre of the drawn square (projected onto the plane): where the ball crosses it.
        Default: the plane's own point.
    ground_size_m : float or None
        Side of a square ground grid in z = 0 [m] at ``world/ground``; None (default)
        for none here: the writers log one fitted to the workspace (`log_ground_grid`).
    image_plane_distance_m : float
        Distance [m] at which the viewer draws each camera's image plane (frustum depth).

    Notes
    -----
    ``world/{cam}`` gets ``Transform3D(translation=c_world, mat3x3=R_world_cam)``,
    i.e. ``T_world_cam`` (camera -> world, ``TransformRelation.ParentFromChild``);
    ``world/{cam}/image`` gets ``Pinhole(K, resolution=(w, h), camera_xyz=RDF)``, the
    OpenCV camera frame (x right, y down, z forward), and ``world/{cam}/image/bounds``
    the image border, so that the image's extent shows even without an image.
    """
    cameras = cameras_of(rig_or_cameras)
    distance = as_positive(image_plane_distance_m, "image_plane_distance_m")
    rec.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for cam in cameras:
        T = cam.T_world_cam
        rec.log(
            f"{WORLD}/{cam.name}",
            rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3], relation=rr.TransformRelation.ParentFromChild),
            static=True,
        )
        rec.log(
            image_entity(cam),
            rr.Pinhole(
                image_from_camera=cam.K,
                resolution=[cam.width, cam.height],
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=distance,
            ),
            static=True,
        )
        log_image_bounds(rec, cam)
    if ground_size_m is not None:
        log_ground(rec, ground_size_m)
    if plane is not None:
        center = plane.point if plane_center_m is None else as_float_array(plane_center_m, "plane_center_m", (3,))
        center = center - plane.signed_distance(center) * plane.normal
        log_plane(rec, center, plane.normal, plane_size_m)


def log_image_bounds(rec: rr.RecordingStream, cam: Camera) -> None:
    """The image border of `cam` [px] at ``world/{cam}/image/bounds`` (static)."""
    w, h = float(cam.width), float(cam.height)
    border = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h], [0.0, 0.0]])
    rec.log(f"{image_entity(cam)}/bounds", rr.LineStrips2D([border], radii=rr.Radius.ui_points(1.0),
                                                           colors=BOUNDS_COLOR), static=True)


def log_ground(rec: rr.RecordingStream, size_m: float = 10.0, spacing_m: float = 1.0,
               entity: str = GROUND_ENTITY) -> None:
    """Log a static square grid of lines in the ground plane z = 0, centred on the origin.

    Parameters
    ----------
    size_m : float
        Side of the grid [m].
    spacing_m : float
        Distance between grid lines [m].
    """
    half = as_positive(size_m, "size_m") / 2.0
    log_ground_grid(rec, (-half, half), (-half, half), spacing_m, entity=entity)


def log_ground_grid(rec: rr.RecordingStream, x_range_m: tuple[float, float], y_range_m: tuple[float, float],
                    spacing_m: float = 0.5, entity: str = GROUND_ENTITY) -> None:
    """Log a static grid in z = 0 over ``x_range_m`` x ``y_range_m`` [m] (widened to whole spacings).

    The recordings' only grid (the 3-D views hide Rerun's own), fitted to the workspace
    (`workspace_bounds`) so that the default eye frames the throw and not a 10 m floor.
    """
    spacing = as_positive(spacing_m, "spacing_m")
    check_entity(entity)
    (x0, x1), (y0, y1) = (sorted(map(float, x_range_m)), sorted(map(float, y_range_m)))
    if not all(np.isfinite([x0, x1, y0, y1])):
        raise InvalidInputError(f"grid ranges must be finite, got {x_range_m}, {y_range_m}")
    xs = np.arange(np.floor(x0 / spacing), np.ceil(x1 / spacing) + 0.5) * spacing
    ys = np.arange(np.floor(y0 / spacing), np.ceil(y1 / spacing) + 0.5) * spacing
    strips = [[[x, ys[0], 0.0], [x, ys[-1], 0.0]] for x in xs]
    strips += [[[xs[0], y, 0.0], [xs[-1], y, 0.0]] for y in ys]
    rec.log(entity, rr.LineStrips3D(strips, radii=rr.Radius.ui_points(0.75), colors=GROUND_COLOR), static=True)


def workspace_bounds(*points: ArrayLike | None, margin_m: float = 0.4) -> tuple[FloatArray, FloatArray]:
    """Axis-aligned bounds (lo (3,), hi (3,)) [m] of the finite rows of `points` (each (N, 3) or (3,)),
    widened by `margin_m`; the floor z = 0 is always inside."""
    margin_m = as_float(margin_m, "margin_m", min=0.0)
    rows = []
    for i, p in enumerate(points):
        if p is None:
            continue
        r = np.atleast_2d(to_float(p, f"points[{i}]"))
        if r.size and (r.ndim != 2 or r.shape[1] != 3):
            raise InvalidInputError(f"points[{i}] must be (N, 3) or (3,) [m], got shape {np.shape(p)}")
        rows.append(r)
    allp = np.vstack([r for r in rows if r.size] + [np.zeros((1, 3))])
    allp = allp[np.isfinite(allp).all(axis=1)]
    lo, hi = allp.min(axis=0) - margin_m, allp.max(axis=0) + margin_m
    lo[2], hi[2] = min(lo[2], 0.0), max(hi[2], 0.0)
    return lo, hi


def log_plane(rec: rr.RecordingStream, point: ArrayLike, normal: ArrayLike, size_m: float,
              entity: str = PLANE_ENTITY) -> None:
    """Log a static square patch of a plane (e.g. the catch plane x = -3 m).

    Parameters
    ----------
    point : array, shape (3,)
        A point of the plane in world [m]; the square is centred on it.
    normal : array, shape (3,)
        Plane normal in world (any non-zero length).
    size_m : float
        Side of the square [m].
    entity : str
        Entity path; the translucent face is logged there (Mesh3D), its outline at
        ``{entity}/outline`` (LineStrips3D).
    """
    p = as_float_array(point, "point", (3,))
    n = as_float_array(normal, "normal", (3,))
    size = as_positive(size_m, "size_m")
    check_entity(entity)
    if np.linalg.norm(n) < 1e-12:
        raise InvalidInputError("normal must be non-zero")
    e1, e2 = Plane(p, n).basis().T
    h = size / 2.0
    corners = np.array([p + h * (s1 * e1 + s2 * e2) for s1, s2 in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    rec.log(
        entity,
        rr.Mesh3D(vertex_positions=corners, triangle_indices=[[0, 1, 2], [0, 2, 3]], albedo_factor=PLANE_COLOR),
        static=True,
    )
    rec.log(f"{entity}/outline", rr.LineStrips3D([np.vstack([corners, corners[:1]])],
                                                 radii=rr.Radius.ui_points(1.5), colors=PLANE_EDGE_COLOR),
            static=True)


def circle_in_plane(plane: Plane, center: ArrayLike, radius_m: float, n: int = 64) -> FloatArray:
    """Closed polyline (n + 1, 3) [m] of the circle of `radius_m` around `center` in `plane`."""
    if not isinstance(plane, Plane):
        raise InvalidInputError(f"plane must be an estim.Plane, got {type(plane).__name__}")
    c = as_float_array(center, "center", (3,))
    radius_m = as_positive(radius_m, "radius_m")
    n = polyline_segments(n)
    e1, e2 = plane.basis().T
    a = np.linspace(0.0, 2.0 * np.pi, n + 1)
    return c[None] + radius_m * (np.cos(a)[:, None] * e1[None] + np.sin(a)[:, None] * e2[None])


MAX_POLYLINE_SEGMENTS = 100_000


def polyline_segments(n: object, name: str = "n") -> int:
    """The number of segments of a closed polyline (a circle, an ellipse): an integer in [3, 100000]."""
    return as_int(n, name, min=3, max=MAX_POLYLINE_SEGMENTS)


def log_true_crossing(rec: rr.RecordingStream, plane: Plane, p_world: ArrayLike, *,
                      capture_radius_m: float | None = None, size_m: float = 0.04) -> None:
    """The true crossing as a thin white cross-hair in the plane (it never hides an estimate), and the
    capture circle around it at ``world/catch_plane/capture`` (static)."""
    p = as_float_array(p_world, "p_world", (3,))
    e1, e2 = plane.basis().T
    h = size_m / 2.0
    rec.log(TRUE_CROSSING_ENTITY, rr.LineStrips3D([[p - h * e1, p + h * e1], [p - h * e2, p + h * e2]],
                                                  radii=rr.Radius.ui_points(1.5), colors=TRUTH_COLOR,
                                                  labels=["true crossing"], show_labels=False), static=True)
    if capture_radius_m is not None:
        rec.log(f"{PLANE_ENTITY}/capture", rr.LineStrips3D(
            [circle_in_plane(plane, p, as_positive(capture_radius_m, "capture_radius_m"))],
            radii=rr.Radius.ui_points(1.0), colors=CAPTURE_COLOR), static=True)


# ---------------------------------------------------------------------- per frame
def set_frame_time(rec: rr.RecordingStream, frame: int, t_s: float, throw: int | None = None) -> None:
    """Reset the time context and set ``frame`` (sequence), ``time`` (duration [s])
    and, when `throw` is given, ``throw`` (sequence) for the rows logged next."""
    frame, t_s = frame_index(frame), time_s(t_s)
    rec.reset_time()
    rec.set_time(FRAME_TIMELINE, sequence=frame)
    rec.set_time(TIME_TIMELINE, duration=t_s)
    if throw is not None:
        rec.set_time(THROW_TIMELINE, sequence=throw_index(throw))


def log_frame(
    rec: rr.RecordingStream,
    frame: int,
    t_s: float,
    rig_or_cameras: StereoRig | Iterable[Camera],
    uv_px: ArrayLike | None = None,
    images: Sequence[np.ndarray | None] | None = None,
    candidates_px: Sequence[ArrayLike | None] | None = None,
    *,
    detection_radius_px: float = 3.0,
    throw: int | None = None,
) -> None:
    """Log one synchronised frame of every camera.

    Parameters
    ----------
    rec : rerun.RecordingStream
    frame : int
        Frame index (``frame`` timeline, >= 0).
    t_s : float
        Frame time [s] from release (``time`` timeline).
    rig_or_cameras : StereoRig or iterable of Camera
        The cameras, in the order of the rows of `uv_px`, `images` and `candidates_px`.
    uv_px : array, shape (n_cameras, 2), optional
        Detections (u, v) [px]; a NaN row (missing detection) logs an empty
        ``Points2D`` that clears ``world/{cam}/image/detection``. None: nothing logged.
    images : sequence of (H, W, 3) uint8 arrays or None, optional
        One RGB image per camera (None entries skipped), at ``world/{cam}/image``;
        H, W must match the camera's ``size_px``.
    candidates_px : sequence of (M, 2) arrays or None, optional
        Candidate blob centres [px] per camera, at ``world/{cam}/image/candidates``;
        NaN rows are left out, M may be 0.
    detection_radius_px : float
        Drawn radius of a detection [px].
    throw : int, optional
        Throw index (``throw`` timeline), for several throws in one recording.
    """
    cameras = cameras_of(rig_or_cameras)
    n_cam = len(cameras)
    radius = as_positive(detection_radius_px, "detection_radius_px")
    uv = None if uv_px is None else as_float_array(uv_px, "uv_px", (n_cam, 2), allow_nan=True)
    if images is not None and len(images) != n_cam:
        raise InvalidInputError(f"images must hold one entry per camera ({n_cam}), got {len(images)}")
    if candidates_px is not None and len(candidates_px) != n_cam:
        raise InvalidInputError(f"candidates_px must hold one entry per camera ({n_cam}), got {len(candidates_px)}")
    checked_images = None if images is None else [
        None if img is None else check_image(img, cam, f"images[{i}]")
        for i, (img, cam) in enumerate(zip(images, cameras))
    ]
    set_frame_time(rec, frame, t_s, throw)
    for i, cam in enumerate(cameras):
        if checked_images is not None and checked_images[i] is not None:
            rec.log(image_entity(cam), rr.Image(checked_images[i]))
        if uv is not None:
            rec.log(f"{image_entity(cam)}/detection", points2d(uv[i : i + 1], radius, DETECTION_COLOR))
        if candidates_px is not None and candidates_px[i] is not None:
            cand = as_float_array(candidates_px[i], f"candidates_px[{i}]", (None, 2), allow_nan=True)
            rec.log(f"{image_entity(cam)}/candidates", points2d(cand, max(radius * 0.6, 1.0), CANDIDATE_COLOR))


def log_trajectory(
    rec: rr.RecordingStream,
    t_s: ArrayLike,
    p_world: ArrayLike,
    entity: str,
    *,
    frames: ArrayLike | None = None,
    radius_m: float = 0.03,
    color: tuple[int, int, int] = PATH_COLOR,
    path_entity: str | None = None,
    throw: int | None = None,
) -> None:
    """Log a 3-D point per frame at `entity` (one `send_columns` call) and the whole path as a line strip.

    Parameters
    ----------
    t_s : array, shape (N,)
        Frame times [s] from release (``time`` timeline).
    p_world : array, shape (N, 3)
        Positions in world [m]; a NaN row logs an empty ``Points3D`` (and breaks the path).
    entity : str
        Entity path of the per-frame point, e.g. ``world/ball/true``.
    frames : array of int, shape (N,), optional
        ``frame`` timeline values; default 0..N-1.
    radius_m : float
        Drawn point radius [m] (the ball radius for the ball).
    color : (int, int, int)
        RGB colour of the point and path.
    path_entity : str, optional
        Entity of the path; default ``{entity}_path``. Static unless `throw` is given, in
        which case it is logged at the throw's first frame.
    throw : int, optional
        Throw index (``throw`` timeline).
    """
    t = as_float_array(t_s, "t_s", (None,))
    n = t.shape[0]
    p = as_float_array(p_world, "p_world", (n, 3), allow_nan=True)
    idx = np.arange(n) if frames is None else frame_array(frames, n)
    radius = as_positive(radius_m, "radius_m")
    check_entity(entity)
    path_entity = f"{entity}_path" if path_entity is None else path_entity
    check_entity(path_entity)
    ok = np.isfinite(p).all(axis=1)
    if n:
        rec.send_columns(entity, indexes=time_columns(idx, t, throw),
                         columns=rr.Points3D.columns(positions=p[ok]).partition(ok.astype(np.int64)))
        rec.log(entity, rr.Points3D.from_fields(radii=radius, colors=color), static=True)
    strips = finite_segments(p)
    if throw is None:
        rec.reset_time()
        rec.log(path_entity, rr.LineStrips3D(strips, radii=radius / 4.0, colors=color), static=True)
    elif n:
        set_frame_time(rec, int(idx[0]), float(t[0]), throw)
        rec.log(path_entity, rr.LineStrips3D(strips, radii=radius / 4.0, colors=color))


def log_true_trajectory(
    rec: rr.RecordingStream,
    t_s: ArrayLike,
    p_world: ArrayLike,
    entity: str = TRUE_BALL_ENTITY,
    *,
    ball_radius_m: float | None = None,
    frames: ArrayLike | None = None,
    throw: int | None = None,
) -> None:
    """Log the true ball positions per frame and the static path ``{entity}_path``
    (default ``world/ball/true`` and ``world/ball/true_path``).

    Parameters
    ----------
    t_s : array, shape (N,)
        Frame times [s] from release.
    p_world : array, shape (N, 3)
        True ball centres in world [m].
    ball_radius_m : float, optional
        Drawn radius [m]; default 0.03 (the thesis's 6 cm ball).
    frames, throw
        As in `log_trajectory`.
    """
    radius = 0.03 if ball_radius_m is None else as_positive(ball_radius_m, "ball_radius_m")
    # A small dot and a wireframe sphere of the ball's size: estimates inside the ball stay visible.
    log_trajectory(rec, t_s, p_world, entity, frames=frames, radius_m=0.2 * radius, color=BALL_GREEN, throw=throw)
    t = as_float_array(t_s, "t_s", (None,))
    p = as_float_array(p_world, "p_world", (t.shape[0], 3), allow_nan=True)
    ok = np.isfinite(p).all(axis=1)
    if t.shape[0]:
        idx = np.arange(t.shape[0]) if frames is None else frame_array(frames, t.shape[0])
        rec.send_columns(f"{entity}/ball", indexes=time_columns(idx, t, throw),
                         columns=rr.Ellipsoids3D.columns(centers=p[ok]).partition(ok.astype(np.int64)))
        rec.log(f"{entity}/ball", rr.Ellipsoids3D.from_fields(half_sizes=[[radius] * 3], colors=PATH_COLOR,
                                                              fill_mode="MajorWireframe",
                                                              line_radii=rr.Radius.ui_points(0.5)), static=True)


def log_stereo_track(
    rec: rr.RecordingStream,
    rig: StereoRig,
    track: StereoTrack,
    images: Sequence[Sequence[np.ndarray | None] | None] | np.ndarray | None = None,
    p_world_true: ArrayLike | None = None,
    *,
    ball_radius_m: float | None = None,
    candidates_px: Sequence[Sequence[ArrayLike | None] | None] | None = None,
    detection_radius_px: float = 3.0,
    throw: int | None = None,
) -> None:
    """Log a whole throw: images, detections, true positions, pixel plots.

    The static scene is not logged here: call `log_rig` once first.

    Parameters
    ----------
    rec : rerun.RecordingStream
    rig : StereoRig
        The cameras of `track` (camera index 0 = ``rig.cam_a``).
    track : StereoTrack
        N frames of detections [px], NaN where missing; frame k is logged at
        ``frame = k``, ``time = track.t_s[k]``.
    images : sequence of N (sequence of 2 images or None), or array (N, 2, H, W, 3), optional
        RGB uint8 images per frame and camera.
    p_world_true : array, shape (N, 3), optional
        True ball centres [m] at the frame times (``world/ball/true``, ``world/ball/true_path``).
    ball_radius_m : float, optional
        Drawn radius of the true ball [m].
    candidates_px : sequence of N (sequence of 2 arrays (M, 2) or None), optional
        Candidate blob centres [px] per frame and camera.
    detection_radius_px : float
        Drawn radius of a detection [px].
    throw : int, optional
        Throw index (``throw`` timeline) when several throws share one recording.
    """
    from estim.recording.series import log_pixel_series

    if not isinstance(rig, Rig):
        raise InvalidInputError(f"rig must be an estim.Rig (a StereoRig for two cameras), got {type(rig).__name__}")
    if not isinstance(track, PixelTrack) or track.n_cameras != rig.n_cameras:
        raise InvalidInputError(f"track must be an estim.PixelTrack of the rig's {rig.n_cameras} cameras, "
                                f"got {track!r}")
    n = track.n_frames
    for name, value in (("images", images), ("candidates_px", candidates_px)):
        if value is not None and len(value) != n:
            raise InvalidInputError(f"{name} must hold one entry per frame ({n}), got {len(value)}")
    p_true = None if p_world_true is None else as_float_array(p_world_true, "p_world_true", (n, 3), allow_nan=True)
    for k in range(n):
        log_frame(
            rec, k, float(track.t_s[k]), rig, track.uv_px[k],
            images=None if images is None else images[k],
            candidates_px=None if candidates_px is None else candidates_px[k],
            detection_radius_px=detection_radius_px, throw=throw,
        )
    if p_true is not None:
        log_true_trajectory(rec, track.t_s, p_true, ball_radius_m=ball_radius_m, throw=throw)
    log_pixel_series(rec, rig, track, throw=throw)
