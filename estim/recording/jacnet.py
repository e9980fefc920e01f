"""The network of Jacobians (Valencia 1996; `sim.jacnet_experiments`) in Rerun.

Entities::

    world/jacnet/nodes                          Points3D [m], true node positions (static)
    world/{cam}/image/jacnet/nodes              Points2D [px], the nodes' c in each image (static)
    world/{cam}/image/jacnet/J_{fit}/{motor}    Arrows2D [px]: per node, the image direction of
                                                one motor axis (a column of J^+ = dc/dq) (static)
    world/{cam}/image/jacnet/legend             the motor axes' colours, labelled (static)
    world/jacnet/{run}/{k}/target               Points3D [m], the k-th target point (static)
    world/jacnet/{run}/{k}/tool                 Points3D [m], the tool after each cycle (``cycle``)
    world/jacnet/{run}/{k}/tool_path            LineStrips3D [m] of the whole tool path (static)
    world/{cam}/image/jacnet/{run}/{k}/target   Points2D [px] (static)
    world/{cam}/image/jacnet/{run}/{k}/c        Points2D [px], c measured after each cycle (``cycle``)
    world/{cam}/image/jacnet/{run}/{k}/c_path   LineStrips2D [px] of the visual path (static)
    plots/jacnet/{experiment}/{fit}/{stat}      Scalars, log10(|c* - c| / 1 px) per cycle over the
                                                logged targets: ``median`` and ``worst`` (``cycle``)

``run`` is ``{experiment}_{fit}`` (e.g. ``table1_factor_graph``). ``cycle`` (sequence)
counts measurements: 0 is the open-loop move, k the k-th feedback correction
(docs/architecture.md, "Jacobian network"). The errors are drawn as log10 because the
open-loop error (~100 px) would otherwise hide the sub-pixel convergence (Rerun 0.41's
plots have no log axis). Image points of the 3-coordinate visual space
``(x_left, x_right, mean y)`` are drawn at ``(x_left, mean y)`` and ``(x_right, mean y)``
(`jacnet_image_points`): what the network knows, not each camera's own v.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import rerun as rr

from estim.errors import InvalidInputError
from estim.geometry.camera import Camera, StereoRig
from estim.recording.entities import (
    CYCLE_TIMELINE,
    JACNET_ENTITY,
    JACNET_PLOTS_ENTITY,
    cameras_of,
    check_entity,
    check_name,
    finite_segments,
    image_entity,
    points2d,
    throw_index,
)
from estim.recording.style import MOTOR_COLORS, NODE_COLOR, TARGET_COLOR, TOOL_COLOR, fit_color
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float_array, as_positive


def jacnet_image_points(c_px: ArrayLike, n_cameras: int = 2) -> FloatArray:
    """Image points (N, n_cameras, 2) [px] of visual coordinates (N, dv) (or (dv,) -> (n_cameras, 2)).

    dv = 3 with two cameras: ``(x_left, x_right, mean y)`` -> ``(x_left, mean y)``,
    ``(x_right, mean y)``; dv = 2 n_cameras: ``(u_0, v_0, u_1, v_1, ...)`` reshaped.
    """
    c = np.asarray(c_px, dtype=np.float64)
    single = c.ndim == 1
    c = np.atleast_2d(c)
    if c.ndim != 2:
        raise InvalidInputError(f"c_px must have shape (N, dv) or (dv,), got {np.shape(c_px)}")
    dv = c.shape[1]
    if dv == 2 * n_cameras:
        uv = c.reshape(-1, n_cameras, 2)
    elif dv == 3 and n_cameras == 2:
        uv = np.stack([c[:, [0, 2]], c[:, [1, 2]]], axis=1)
    else:
        raise InvalidInputError(f"cannot draw dv = {dv} visual coordinates in {n_cameras} images "
                                "(need dv = 3 with 2 cameras, or dv = 2 per camera)")
    return uv[0] if single else uv


def log_jacnet_nodes(
    rec: rr.RecordingStream,
    rig_or_cameras: StereoRig | Iterable[Camera],
    node_c_px: ArrayLike,
    node_p_world: ArrayLike | None = None,
    *,
    radius_m: float = 0.004,
    radius_px: float = 1.5,
) -> None:
    """Log the network's nodes, static: in 3-D at ``world/jacnet/nodes`` (true positions,
    when given) and in each image at ``world/{cam}/image/jacnet/nodes`` (their c).

    Parameters
    ----------
    node_c_px : array, shape (N, dv)
        Visual coordinates of the nodes [px] (see `jacnet_image_points`).
    node_p_world : array, shape (N, 3), optional
        True node positions [m] (evaluation only; the network never has them).
    """
    cameras = cameras_of(rig_or_cameras)
    c = as_float_array(node_c_px, "node_c_px", (None, None))
    uv = jacnet_image_points(c, len(cameras))
    rec.reset_time()
    if node_p_world is not None:
        p = as_float_array(node_p_world, "node_p_world", (c.shape[0], 3))
        rec.log(f"{JACNET_ENTITY}/nodes", rr.Points3D(p, radii=as_positive(radius_m, "radius_m"), colors=NODE_COLOR),
                static=True)
    for i, cam in enumerate(cameras):
        rec.log(f"{image_entity(cam)}/jacnet/nodes",
                points2d(uv[:, i], as_positive(radius_px, "radius_px"), NODE_COLOR), static=True)


def log_jacnet_jacobians(
    rec: rr.RecordingStream,
    rig_or_cameras: StereoRig | Iterable[Camera],
    node_c_px: ArrayLike,
    node_J: ArrayLike,
    fit: str,
    *,
    motor_step: ArrayLike | None = None,
    motor_names: Sequence[str] | None = None,
) -> None:
    """Log each node's Jacobian as image arrows, static, one entity and one colour per motor axis.

    For node i the arrow of motor axis a starts at the node's image point and is the
    visual displacement of a motor step along a: column a of ``J_i^+ diag(motor_step)``
    (``J^+ = dc/dq``, dv x dm, the pseudoinverse of the stored ``J = dq/dc``), drawn in
    each image as `jacnet_image_points` draws c. Entity:
    ``world/{cam}/image/jacnet/J_{fit}/{motor_names[a]}``; a legend of the axes' colours at
    ``world/{cam}/image/jacnet/legend``.

    Parameters
    ----------
    node_c_px : array, shape (N, dv)
    node_J : array, shape (N, dm, dv)
        Jacobians dq/dc [motor units / px].
    fit : str
        Name of the fit (entity part, e.g. ``"factor_graph"``).
    motor_step : array, shape (dm,), optional
        Motor step per axis [motor units] (default ones).
    motor_names : sequence of dm str, optional
        Entity names of the axes (default ``q0``, ``q1``, ...).
    """
    cameras = cameras_of(rig_or_cameras)
    c = as_float_array(node_c_px, "node_c_px", (None, None))
    n, dv = c.shape
    J = as_float_array(node_J, "node_J", (n, None, dv))
    dm = J.shape[1]
    step = np.ones(dm) if motor_step is None else as_float_array(motor_step, "motor_step", (dm,))
    names = [f"q{a}" for a in range(dm)] if motor_names is None else list(motor_names)
    if len(names) != dm:
        raise InvalidInputError(f"motor_names must hold {dm} names, got {len(names)}")
    check_entity(fit, "fit")
    for name in names:
        check_entity(name, "motor name")
    origins = jacnet_image_points(c, len(cameras))  # (N, n_cam, 2)
    dc = np.linalg.pinv(J) * step[None, None, :]  # (N, dv, dm): dc/dq, one column per motor step
    rec.reset_time()
    for a, name in enumerate(names):
        tips = jacnet_image_points(c + dc[:, :, a], len(cameras))
        for i, cam in enumerate(cameras):
            rec.log(f"{image_entity(cam)}/jacnet/J_{fit}/{name}",
                    rr.Arrows2D(origins=origins[:, i], vectors=tips[:, i] - origins[:, i],
                                colors=MOTOR_COLORS[a % len(MOTOR_COLORS)], radii=rr.Radius.ui_points(0.75)),
                    static=True)
    for cam in cameras:  # below the image, one row per axis
        anchor = np.array([[0.05 * cam.width, cam.height * (1.08 + 0.09 * a)] for a in range(dm)])
        rec.log(f"{image_entity(cam)}/jacnet/legend",
                rr.Points2D(anchor, radii=rr.Radius.ui_points(4.0),
                            colors=[MOTOR_COLORS[a % len(MOTOR_COLORS)] for a in range(dm)],
                            labels=[f"motor {name}" for name in names], show_labels=True), static=True)


def log_jacnet_positioning(
    rec: rr.RecordingStream,
    rig_or_cameras: StereoRig | Iterable[Camera],
    index: int,
    target_c_px: ArrayLike,
    c_px: ArrayLike,
    *,
    p_world: ArrayLike | None = None,
    target_p_world: ArrayLike | None = None,
    run: str = "positioning",
    color: tuple[int, int, int] = TOOL_COLOR,
) -> FloatArray:
    """Log one positioning run on the ``cycle`` timeline (one `rr.send_columns` call per entity).

    Parameters
    ----------
    index : int
        Target number k (entity part).
    target_c_px : array, shape (dv,)
        Visual target c* [px].
    c_px : array, shape (M, dv)
        Measured c after the open-loop move (row 0) and each feedback cycle [px]; NaN
        rows are logged as empty batches.
    p_world : array, shape (M, 3), optional
        True tool positions after each measurement [m].
    target_p_world : array, shape (3,), optional
        The true target point [m].
    run : str
        Entity part grouping the runs (e.g. ``"table1_factor_graph"``).
    color : (int, int, int)
        Colour of the tool and its paths (the fit's, `style.fit_color`).

    Returns
    -------
    array, shape (M,)
        The visual error |c* - c| [px] per cycle (NaN where c is missing).
    """
    cameras = cameras_of(rig_or_cameras)
    k = throw_index(index, "index")
    check_entity(run, "run")
    target = as_float_array(target_c_px, "target_c_px", (None,))
    dv = target.shape[0]
    c = as_float_array(c_px, "c_px", (None, dv), allow_nan=True)
    m = c.shape[0]
    p = None if p_world is None else as_float_array(p_world, "p_world", (m, 3), allow_nan=True)
    base3, n_cam = f"{JACNET_ENTITY}/{run}/{k}", len(cameras)
    uv_target = jacnet_image_points(target, n_cam)
    uv = jacnet_image_points(c, n_cam)
    cycles = [rr.TimeColumn(CYCLE_TIMELINE, sequence=np.arange(m))]
    rec.reset_time()
    if target_p_world is not None:
        rec.log(f"{base3}/target", rr.Points3D([as_float_array(target_p_world, "target_p_world", (3,))],
                                               radii=0.006, colors=TARGET_COLOR), static=True)
    if p is not None:
        rec.log(f"{base3}/tool_path", rr.LineStrips3D(finite_segments(p), radii=0.0015, colors=color), static=True)
        ok = np.isfinite(p).all(axis=1)
        rec.send_columns(f"{base3}/tool", indexes=cycles,
                         columns=rr.Points3D.columns(positions=p[ok]).partition(ok.astype(np.int64)))
        rec.log(f"{base3}/tool", rr.Points3D.from_fields(radii=0.004, colors=color), static=True)
    for i, cam in enumerate(cameras):
        base2 = f"{image_entity(cam)}/jacnet/{run}/{k}"
        rec.log(f"{base2}/target", points2d(uv_target[i : i + 1], 3.0, TARGET_COLOR), static=True)
        rec.log(f"{base2}/c_path", rr.LineStrips2D(finite_segments(uv[:, i]), radii=0.5, colors=color), static=True)
        ok = np.isfinite(uv[:, i]).all(axis=1)
        rec.send_columns(f"{base2}/c", indexes=cycles,
                         columns=rr.Points2D.columns(positions=uv[ok, i]).partition(ok.astype(np.int64)))
        rec.log(f"{base2}/c", rr.Points2D.from_fields(radii=2.5, colors=color), static=True)
    return np.linalg.norm(c - target[None], axis=1)


def log_jacnet_errors(rec: rr.RecordingStream, experiment: str, fit: str, errors_px: ArrayLike) -> None:
    """The per-cycle visual errors of one experiment and fit as two log10 series in the fit's colour:
    ``plots/jacnet/{experiment}/{fit}/median`` and ``.../worst`` over the targets (rows of `errors_px`,
    (T, M) [px], NaN where missing; runs of different length padded with NaN)."""
    check_name(experiment, "experiment")
    check_name(fit, "fit")
    e = as_float_array(errors_px, "errors_px", (None, None), allow_nan=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        logs = np.log10(np.where(e > 0, e, np.nan))
    columns = [col[np.isfinite(col)] for col in logs.T]
    median = np.array([np.median(col) if col.size else np.nan for col in columns])
    worst = np.array([col.max() if col.size else np.nan for col in columns])
    color = fit_color(fit)
    label = fit.replace("_", " ")
    lighter = tuple(int(0.55 * v + 0.45 * 255) for v in color)
    cycles = [rr.TimeColumn(CYCLE_TIMELINE, sequence=np.arange(e.shape[1]))]
    for stat, values, shade, width in (("median", median, color, 2.5), ("worst", worst, lighter, 1.0)):
        entity = f"{JACNET_PLOTS_ENTITY}/{experiment}/{fit}/{stat}"
        rec.log(entity, rr.SeriesLines(colors=shade, names=f"{label}, {stat} of {e.shape[0]}", widths=width),
                static=True)
        ok = np.isfinite(values)
        rec.send_columns(entity, indexes=cycles,
                         columns=rr.Scalars.columns(scalars=values[ok]).partition(ok.astype(np.int64)))


class JacnetRecorder:
    """A Jacobian-network recording: collects the positioning runs of each (experiment, fit) and logs
    them; `close` logs the error plots, `finish` also publishes the file (`abort` removes it).

    >>> recorder = JacnetRecorder.open("jacnet.rrd", cameras, shown, node_c, node_p,
    ...                                fits=("factor_graph",), experiments=("table1", "bump"))  # doctest: +SKIP
    >>> recorder.log_jacobians(shown, node_c, node_J, "factor_graph")
    >>> log = recorder.positioning_logger(shown, "table1", "factor_graph")
    >>> log(i, target_c, c, p, point)   # once per logged target
    >>> recorder.finish()               # the log10-error series, then the file
    """

    def __init__(self, rec: rr.RecordingStream) -> None:
        self.rec = rec
        self._errors: dict[tuple[str, str], list[FloatArray]] = defaultdict(list)
        self._done = False

    @classmethod
    def open(
        cls,
        path: str | Path | None,
        cameras: StereoRig | Iterable[Camera],
        node_cameras: StereoRig | Iterable[Camera],
        node_c_px: ArrayLike,
        node_p_world: ArrayLike | None = None,
        *,
        fits: Sequence[str] = (),
        experiments: Sequence[str] = (),
        recording_id: str | None = None,
        overwrite: bool = False,
        spawn: bool = False,
    ) -> JacnetRecorder:
        """Open the outputs with `blueprints.jacnet_blueprint` (one tab per fit) and log the static scene:
        every camera of `cameras` (with their image bounds), a ground grid fitted to the nodes, and
        the nodes (in 3-D and in the images of `node_cameras`)."""
        from estim.recording.blueprints import jacnet_blueprint
        from estim.recording.scene import log_ground_grid, log_rig, workspace_bounds
        from estim.recording.streams import new_recording, open_outputs

        all_cams = cameras_of(cameras)
        p = None if node_p_world is None else as_float_array(node_p_world, "node_p_world", (None, 3))
        bounds = workspace_bounds(p, margin_m=0.15) if p is not None else None
        rec = new_recording("estim", recording_id)
        open_outputs(rec, path, spawn=spawn, overwrite=overwrite,
                     blueprint=jacnet_blueprint(all_cams, fits=fits, runs=experiments, bounds=bounds))
        recorder = cls(rec)
        try:
            log_rig(rec, all_cams, image_plane_distance_m=0.1)
            if bounds is not None:
                log_ground_grid(rec, (bounds[0][0], bounds[1][0]), (bounds[0][1], bounds[1][1]), 0.1)
            log_jacnet_nodes(rec, node_cameras, node_c_px, p)
        except BaseException:
            recorder.abort()
            raise
        return recorder

    def log_jacobians(self, rig_or_cameras: StereoRig | Iterable[Camera], node_c_px: ArrayLike, node_J: ArrayLike,
                      fit: str, **kw: object) -> None:
        """`log_jacnet_jacobians` on this recording."""
        log_jacnet_jacobians(self.rec, rig_or_cameras, node_c_px, node_J, fit, **kw)  # type: ignore[arg-type]

    def finish(self) -> None:
        """Log the error series, then flush and publish the file (once; nothing after `abort`)."""
        from estim.recording.streams import finish

        if self._done:
            return
        self._done = True
        self.close()
        finish(self.rec)

    def abort(self) -> None:
        """Stop after an error: nothing is published."""
        from estim.recording.streams import abort

        if not self._done:
            self._done = True
            abort(self.rec)

    def positioning_logger(self, rig_or_cameras: StereoRig | Iterable[Camera], experiment: str, fit: str):  # noqa: ANN201
        """A function ``log(i, target_c_px, c_px, p_world, target_p_world)`` for one experiment and fit."""
        cameras = cameras_of(rig_or_cameras)
        check_name(experiment, "experiment")
        check_name(fit, "fit")

        def log(i: int, target: FloatArray, c: FloatArray, p: FloatArray, point: FloatArray) -> None:
            err = log_jacnet_positioning(self.rec, cameras, i, target, c, p_world=p, target_p_world=point,
                                         run=f"{experiment}_{fit}", color=fit_color(fit))
            self._errors[(experiment, fit)].append(err)

        return log

    def close(self) -> None:
        """Log the error series of everything collected (once)."""
        for (experiment, fit), runs in self._errors.items():
            m = max(len(r) for r in runs)
            padded = np.full((len(runs), m), np.nan)
            for j, r in enumerate(runs):
                padded[j, : len(r)] = r
            log_jacnet_errors(self.rec, experiment, fit, padded)
        self._errors.clear()
