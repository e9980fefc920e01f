"""Estimates: positions and predicted crossings with their 3-sigma ellipsoids, in 3-D and in the
2-D catch-plane view, and the crossing errors [mm]; one fixed colour per estimator (`style`).

The catch-plane view (entity root ``catch_plane``, a 2-D space of its own) shows the
plane's in-plane coordinates (`Plane.basis`: (y, z) for x = const) in millimetres::

    catch_plane/grid                        LineStrips2D, 10 mm grid around the true crossing (static)
    catch_plane/truth                       LineStrips2D cross-hair at the true crossing (static)
    catch_plane/capture                     LineStrips2D circle of the capture radius (static)
    catch_plane/estimates/{name}            Points2D, predicted crossing per frame
    catch_plane/estimates/{name}/ellipse    LineStrips2D, its 3-sigma ellipse per frame

A 2-D view draws its second axis downwards, so points are logged at (y, -z) [mm]:
+z is up on the screen, and the hover read-out shows -z.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import rerun as rr

from estim.errors import InvalidInputError
from estim.geometry.plane import Plane
from estim.recording.entities import (
    CROSSING_ERROR_ENTITY,
    ESTIMATES_ENTITY,
    PLANE_VIEW_ENTITY,
    check_name,
    time_columns,
)
from estim.recording.scene import polyline_segments, set_frame_time
from estim.recording.series import log_scalar_series
from estim.recording.style import (
    CAPTURE_COLOR,
    ESTIMATOR_COLORS,
    PLANE_GRID_COLOR,
    TRUTH_COLOR,
    estimator_color,
)
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float_array, as_int, as_positive, readonly_copy, to_float


def estimate_color(name_or_index: str | int) -> tuple[int, int, int]:
    """The fixed colour of an estimator: by name (`style.estimator_color`), or, for old callers, by
    index into the palette."""
    if isinstance(name_or_index, str):
        return estimator_color(name_or_index)
    colors = list(ESTIMATOR_COLORS.values())
    return colors[as_int(name_or_index, "name_or_index") % len(colors)]


def covariance_ellipsoid(cov: ArrayLike, n_sigma: float = 3.0) -> tuple[FloatArray, FloatArray]:
    """Half-sizes (3,) [m] and rotation quaternion (x, y, z, w) of the n-sigma ellipsoid of a 3x3 covariance."""
    from scipy.spatial.transform import Rotation

    c = as_float_array(cov, "cov", (3, 3))
    n_sigma = as_positive(n_sigma, "n_sigma")
    w, V = np.linalg.eigh(0.5 * (c + c.T))
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    return n_sigma * np.sqrt(np.clip(w, 0.0, None)), Rotation.from_matrix(V).as_quat()


def ellipse_points(center: ArrayLike, cov: ArrayLike, n_sigma: float = 3.0, n: int = 48) -> FloatArray:
    """Closed polyline (n + 1, 2) of the n-sigma ellipse of a 2x2 covariance around `center` (2,)."""
    c = as_float_array(center, "center", (2,))
    P = as_float_array(cov, "cov", (2, 2))
    n_sigma = as_positive(n_sigma, "n_sigma")
    n = polyline_segments(n)
    w, V = np.linalg.eigh(0.5 * (P + P.T))
    a = np.linspace(0.0, 2.0 * np.pi, n + 1)
    unit = np.stack([np.cos(a), np.sin(a)], axis=1) * (n_sigma * np.sqrt(np.clip(w, 0.0, None)))[None]
    return c[None] + unit @ V.T


def _ellipses(centers: FloatArray, covs: FloatArray, n_sigma: float, n: int = 48) -> FloatArray:
    """`ellipse_points` of M centres (M, 2) and covariances (M, 2, 2) at once: (M, n + 1, 2)."""
    w, V = np.linalg.eigh(0.5 * (covs + np.swapaxes(covs, 1, 2)))
    a = np.linspace(0.0, 2.0 * np.pi, n + 1)
    unit = np.stack([np.cos(a), np.sin(a)], axis=1)                     # (n + 1, 2)
    scaled = unit[None] * (n_sigma * np.sqrt(np.clip(w, 0.0, None)))[:, None, :]
    return centers[:, None, :] + np.einsum("mkj,mij->mki", scaled, V)


@dataclass(frozen=True)
class EstimateSeries:
    """One estimator's output after each frame, as plain arrays (NaN where it had nothing yet).

    Attributes
    ----------
    name : str
        Estimator name (entity part; it picks the colour).
    frames : array of int, shape (N,)
    t_s : array, shape (N,)
        Frame times [s].
    crossing_error_m : array, shape (N,)
        Distance of the predicted to the true crossing [m].
    crossing_p_world : array, shape (N, 3), optional
        Predicted crossing [m] (None: only the error is recorded, e.g. a baseline).
    crossing_cov_p : array, shape (N, 3, 3), optional
        Its covariance [m^2].
    p_world, cov_p : arrays (N, 3), (N, 3, 3), optional
        The ball position estimate at the frame time [m] and its covariance [m^2].
    """

    name: str
    frames: np.ndarray
    t_s: FloatArray
    crossing_error_m: FloatArray
    crossing_p_world: FloatArray | None = None
    crossing_cov_p: FloatArray | None = None
    p_world: FloatArray | None = None
    cov_p: FloatArray | None = None

    def __post_init__(self) -> None:
        check_name(self.name, "estimator name")
        t = as_float_array(self.t_s, "t_s", (None,))
        n = t.shape[0]
        frames = np.asarray(self.frames)
        if frames.shape != (n,) or not np.issubdtype(frames.dtype, np.integer):
            raise InvalidInputError(f"frames must be {n} integers, got shape {frames.shape} dtype {frames.dtype}")
        object.__setattr__(self, "frames", readonly_copy(frames.astype(np.int64)))
        object.__setattr__(self, "t_s", readonly_copy(t))
        for field_name, shape in (("crossing_p_world", (n, 3)), ("crossing_cov_p", (n, 3, 3)),
                                  ("crossing_error_m", (n,)), ("p_world", (n, 3)), ("cov_p", (n, 3, 3))):
            value = getattr(self, field_name)
            if value is not None:
                object.__setattr__(self, field_name,
                                   readonly_copy(as_float_array(value, field_name, shape, allow_nan=True)))


def _ellipsoid_columns(p: FloatArray, cov: FloatArray | None, n_sigma: float) -> tuple[FloatArray, ...]:
    """Rows with a finite point and covariance, and their ellipsoids' half sizes (M, 3) and quaternions (M, 4)
    (`covariance_ellipsoid`, all rows at once)."""
    from scipy.spatial.transform import Rotation

    ok = np.isfinite(p).all(axis=1)
    if cov is not None:
        ok &= np.isfinite(cov).all(axis=(1, 2))
    if cov is None or not ok.any():
        return ok, np.zeros((0, 3)), np.zeros((0, 4))
    c = cov[ok]
    w, V = np.linalg.eigh(0.5 * (c + np.swapaxes(c, 1, 2)))
    V[np.linalg.det(V) < 0, :, 0] *= -1.0
    return ok, n_sigma * np.sqrt(np.clip(w, 0.0, None)), Rotation.from_matrix(V).as_quat()


def _log_points_with_ellipsoids(rec: rr.RecordingStream, entity: str, series: EstimateSeries, p: FloatArray,
                                cov: FloatArray | None, radius: rr.components.RadiusLike, n_sigma: float,
                                throw: int | None) -> None:
    color = estimator_color(series.name)
    index = time_columns(series.frames, series.t_s, throw)
    seen = np.isfinite(p).all(axis=1)
    rec.send_columns(entity, indexes=index,
                     columns=rr.Points3D.columns(positions=p[seen]).partition(seen.astype(np.int64)))
    rec.log(entity, rr.Points3D.from_fields(radii=radius, colors=color, labels=series.name, show_labels=False),
            static=True)
    if cov is None:
        return
    ok, halves, quats = _ellipsoid_columns(p, cov, n_sigma)
    rec.send_columns(f"{entity}/cov", indexes=index,
                     columns=rr.Ellipsoids3D.columns(centers=p[ok], half_sizes=halves,
                                                     quaternions=quats).partition(ok.astype(np.int64)))
    rec.log(f"{entity}/cov", rr.Ellipsoids3D.from_fields(colors=color, fill_mode="MajorWireframe",
                                                         line_radii=rr.Radius.ui_points(0.75)), static=True)


def log_estimate_series(
    rec: rr.RecordingStream,
    series: EstimateSeries,
    *,
    plane: Plane | None = None,
    n_sigma: float = 3.0,
    throw: int | None = None,
) -> None:
    """Log one estimator's whole run with `rr.send_columns`: 3-D crossing (and ball) with n-sigma
    ellipsoids, the crossing error [mm] plot, and, given `plane`, the catch-plane view.

    Entities: ``world/estimates/{name}/crossing`` (+ ``/cov``), ``world/estimates/{name}/ball``
    (+ ``/cov``) when `series.p_world` is given, ``plots/crossing_error_mm/{name}``, and
    ``catch_plane/estimates/{name}`` (+ ``/ellipse``). Missing values are empty rows, never NaN.
    """
    if not isinstance(series, EstimateSeries):
        raise InvalidInputError(f"series must be an EstimateSeries, got {type(series).__name__}")
    n_sigma = as_positive(n_sigma, "n_sigma")
    base = f"{ESTIMATES_ENTITY}/{series.name}"
    if series.crossing_p_world is not None:
        _log_points_with_ellipsoids(rec, f"{base}/crossing", series, series.crossing_p_world,
                                    series.crossing_cov_p, rr.Radius.ui_points(4.0), n_sigma, throw)
    if series.p_world is not None:
        _log_points_with_ellipsoids(rec, f"{base}/ball", series, series.p_world, series.cov_p,
                                    rr.Radius.ui_points(3.0), n_sigma, throw)
    log_scalar_series(rec, f"{CROSSING_ERROR_ENTITY}/{series.name}", series.frames, series.t_s,
                      1e3 * series.crossing_error_m, name=series.name, color=estimator_color(series.name),
                      throw=throw)
    if plane is not None and series.crossing_p_world is not None:
        _log_plane_estimates(rec, plane, series, n_sigma, throw)


def plane_axes_label(plane: Plane) -> str:
    """The catch-plane view's axes as world axes, e.g. "(y, z)" for x = const and "(-x, z)" for
    y = const (`Plane.basis`; a basis vector off the world axes is named by its largest part)."""
    names = []
    for b in plane.basis().T:
        i = int(np.argmax(np.abs(b)))
        names.append(("-" if b[i] < 0 else "") + "xyz"[i] + ("" if abs(abs(b[i]) - 1.0) < 1e-6 else "~"))
    return f"({names[0]}, {names[1]})"


def plane_view_mm(plane: Plane, p_world: ArrayLike) -> FloatArray:
    """Catch-plane view coordinates (N, 2) [mm] of world points (N, 3): ``(1e3 a, -1e3 b)`` with
    (a, b) the in-plane coordinates (`Plane.basis`; (y, z) for x = const), so that +z is up."""
    if not isinstance(plane, Plane):
        raise InvalidInputError(f"plane must be an estim.Plane, got {type(plane).__name__}")
    p = np.atleast_2d(to_float(p_world, "p_world"))
    if p.ndim != 2 or p.shape[1] != 3:
        raise InvalidInputError(f"p_world must be (N, 3) or (3,) [m], got shape {np.shape(p_world)}")
    if np.isinf(p).any():
        raise InvalidInputError("p_world holds inf values")
    ab = p @ plane.basis()
    return 1e3 * ab * np.array([1.0, -1.0])


def _plane_cov_mm2(plane: Plane, cov: FloatArray) -> FloatArray:
    B = plane.basis() * np.array([1.0, -1.0])[None]
    return 1e6 * np.einsum("ia,nij,jb->nab", B, cov, B)


def _log_plane_estimates(rec: rr.RecordingStream, plane: Plane, series: EstimateSeries, n_sigma: float,
                         throw: int | None) -> None:
    entity = f"{PLANE_VIEW_ENTITY}/estimates/{series.name}"
    color = estimator_color(series.name)
    index = time_columns(series.frames, series.t_s, throw)
    uv = plane_view_mm(plane, series.crossing_p_world)
    seen = np.isfinite(uv).all(axis=1)
    rec.send_columns(entity, indexes=index,
                     columns=rr.Points2D.columns(positions=uv[seen]).partition(seen.astype(np.int64)))
    rec.log(entity, rr.Points2D.from_fields(radii=rr.Radius.ui_points(4.0), colors=color, labels=series.name,
                                            show_labels=False),
            static=True)
    if series.crossing_cov_p is None:
        return
    cov = _plane_cov_mm2(plane, np.nan_to_num(series.crossing_cov_p, nan=0.0))
    ok = seen & np.isfinite(series.crossing_cov_p).all(axis=(1, 2))
    strips = list(_ellipses(uv[ok], cov[ok], n_sigma))
    rec.send_columns(f"{entity}/ellipse", indexes=index,
                     columns=rr.LineStrips2D.columns(strips=strips).partition(ok.astype(np.int64)))
    rec.log(f"{entity}/ellipse", rr.LineStrips2D.from_fields(radii=rr.Radius.ui_points(1.0), colors=color),
            static=True)


def plane_view_half_width_mm(capture_radius_m: float | None) -> float:
    """Half width [mm] of the catch-plane view: the capture circle with room around it."""
    return max(2.5 * 1e3 * capture_radius_m, 40.0) if capture_radius_m is not None else 50.0


def zoom_half_width_mm(estimates: Sequence[EstimateSeries], first_frame: int = 5) -> float:
    """Half width [mm] of the zoomed catch-plane view: 4 x the best estimator's median crossing error
    from `first_frame` on (the view is for telling the good ones apart; the others are framed by the
    capture-ring view), rounded up to 1, 2 or 5 x 10^k mm, at least 2 mm."""
    typical = []
    for s in estimates:
        e = 1e3 * s.crossing_error_m[s.frames >= first_frame]
        e = e[np.isfinite(e)]
        if e.size:
            typical.append(float(np.median(e)))
    return nice_ceil(max(4.0 * min(typical) if typical else 2.0, 2.0))


def nice_ceil(x: float) -> float:
    """The smallest of 1, 2, 5 x 10^k that is >= x (x > 0)."""
    k = 10.0 ** np.floor(np.log10(x))
    return float(next(m * k for m in (1.0, 2.0, 5.0, 10.0) if m * k >= x * (1 - 1e-12)))


def _grid(rec: rr.RecordingStream, entity: str, centre: FloatArray, reach: float, grid: float) -> None:
    lo = np.floor((centre - reach) / grid) * grid
    hi = np.ceil((centre + reach) / grid) * grid
    strips = [[[x, lo[1]], [x, hi[1]]] for x in np.arange(lo[0], hi[0] + 0.5 * grid, grid)]
    strips += [[[lo[0], y], [hi[0], y]] for y in np.arange(lo[1], hi[1] + 0.5 * grid, grid)]
    rec.log(entity, rr.LineStrips2D(strips, radii=rr.Radius.ui_points(0.5), colors=PLANE_GRID_COLOR), static=True)


def log_plane_view(rec: rr.RecordingStream, plane: Plane, true_crossing_world: ArrayLike, *,
                   capture_radius_m: float | None = None, half_width_mm: float | None = None,
                   grid_mm: float = 10.0, zoom_half_width_mm: float | None = None) -> tuple[FloatArray, float]:
    """The static parts of the catch-plane views: a grid (``catch_plane/grid``; a finer one at
    ``catch_plane/zoom_grid`` for the zoomed view, given its half width), the true crossing (a
    cross-hair that leaves the estimates visible) and the capture circle. Returns the view's
    centre (2,) [mm] and half width [mm] (for `blueprints.catch_blueprint`)."""
    centre = plane_view_mm(plane, as_float_array(true_crossing_world, "true_crossing_world", (3,)))[0]
    radius_mm = None if capture_radius_m is None else 1e3 * as_positive(capture_radius_m, "capture_radius_m")
    half = half_width_mm if half_width_mm is not None else plane_view_half_width_mm(capture_radius_m)
    grid = as_positive(grid_mm, "grid_mm")
    _grid(rec, f"{PLANE_VIEW_ENTITY}/grid", centre, 3.0 * half, grid)
    a, b = centre[0], -centre[1]
    circle = f", ring: capture {radius_mm:.0f} mm" if radius_mm is not None else ""
    rec.log(f"{PLANE_VIEW_ENTITY}/grid/label", rr.Points2D(
        [[centre[0], centre[1] - 0.85 * half], [centre[0], centre[1] + 0.85 * half]], radii=0.0,
        labels=[f"{grid:g} mm grid{circle}", f"truth + ({a:.1f}, {b:.1f})"], colors=(200, 200, 200),
        show_labels=True), static=True)
    if zoom_half_width_mm is not None:
        zoom = as_positive(zoom_half_width_mm, "zoom_half_width_mm")
        fine = nice_ceil(zoom / 5.0)
        _grid(rec, f"{PLANE_VIEW_ENTITY}/zoom_grid", centre, 3.0 * zoom, fine)
        rec.log(f"{PLANE_VIEW_ENTITY}/zoom_grid/label", rr.Points2D(
            [[centre[0], centre[1] - 0.85 * zoom]], radii=0.0,
            labels=[f"{fine:g} mm grid around the truth"], colors=(200, 200, 200), show_labels=True), static=True)
    c = 0.25 * half
    rec.log(f"{PLANE_VIEW_ENTITY}/truth", rr.LineStrips2D(
        [[centre - [c, 0], centre + [c, 0]], [centre - [0, c], centre + [0, c]]],
        radii=rr.Radius.ui_points(1.0), colors=TRUTH_COLOR), static=True)
    if radius_mm is not None:
        ang = np.linspace(0.0, 2.0 * np.pi, 97)
        ring = centre[None] + radius_mm * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        rec.log(f"{PLANE_VIEW_ENTITY}/capture", rr.LineStrips2D(
            [ring], radii=rr.Radius.ui_points(1.0), colors=CAPTURE_COLOR), static=True)
    return centre, float(half)


def log_estimate(
    rec: rr.RecordingStream,
    name: str,
    frame: int,
    t_s: float,
    p_world: ArrayLike | None,
    cov_p: ArrayLike | None,
    *,
    crossing_p_world: ArrayLike | None = None,
    crossing_cov_p: ArrayLike | None = None,
    crossing_error_m: float | None = None,
    color: tuple[int, int, int] | None = None,
    n_sigma: float = 3.0,
    throw: int | None = None,
) -> None:
    """One estimator's state after one frame (row by row; `log_estimate_series` sends a whole run at once):
    position with its n-sigma ellipsoid, predicted crossing with its ellipsoid, and the crossing error.

    Entities as in `log_estimate_series`. Missing values are logged as empty batches (cleared
    views), never NaN. `color` defaults to the estimator's own (`estimate_color(name)`).
    """
    check_name(name, "estimator name")
    color = estimate_color(name) if color is None else color
    set_frame_time(rec, frame, t_s, throw)
    base = f"{ESTIMATES_ENTITY}/{name}"

    def points(entity: str, p: ArrayLike | None, cov: ArrayLike | None, radius: float) -> None:
        ok = p is not None and np.isfinite(np.asarray(p, float)).all()
        rec.log(entity, rr.Points3D([np.asarray(p, float)] if ok else [], radii=radius, colors=color))
        if ok and cov is not None and np.isfinite(np.asarray(cov, float)).all():
            half, quat = covariance_ellipsoid(cov, n_sigma)
            rec.log(f"{entity}/cov", rr.Ellipsoids3D(centers=[np.asarray(p, float)], half_sizes=[half],
                                                     quaternions=[rr.Quaternion(xyzw=quat)], colors=color,
                                                     fill_mode="MajorWireframe"))
        else:
            rec.log(f"{entity}/cov", rr.Ellipsoids3D(centers=[], half_sizes=[]))

    points(f"{base}/ball", p_world, cov_p, 0.02)
    points(f"{base}/crossing", crossing_p_world, crossing_cov_p, 0.015)
    ok = crossing_error_m is not None and np.isfinite(crossing_error_m)
    rec.log(f"{CROSSING_ERROR_ENTITY}/{name}", rr.Scalars([1e3 * float(crossing_error_m)] if ok else []))


def log_estimate_styles(rec: rr.RecordingStream, names: Sequence[str]) -> None:
    """Static line styles of the crossing-error plots, one fixed colour per estimator name."""
    for name in names:
        check_name(name, "estimator name")
        rec.log(f"{CROSSING_ERROR_ENTITY}/{name}", rr.SeriesLines(colors=[estimate_color(name)], names=[name]),
                static=True)
