"""Default layouts: what a recording shows when it is opened.

Every 3-D view gets a default eye on the workspace (`workspace_eye`) and hides
Rerun's own grid (the recording's ground grid is fitted to the workspace); the
side panels start collapsed so that the views get the window. Pixels [px] and
millimetres [mm] never share a plot.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import rerun.blueprint as rrb

from estim.geometry.camera import Camera, StereoRig
from estim.recording.entities import (
    ARM_ERROR_ENTITY,
    CROSSING_ERROR_ENTITY,
    JACNET_PLOTS_ENTITY,
    PIXELS_ENTITY,
    PLANE_VIEW_ENTITY,
    PLOTS_ENTITY,
    WORLD,
    cameras_of,
    image_entity,
)
from estim.typing import ArrayLike, FloatArray


def workspace_eye(lo: ArrayLike, hi: ArrayLike, *, azimuth_deg: float = -70.0, elevation_deg: float = 25.0,
                  distance_factor: float = 0.9) -> rrb.EyeControls3D:
    """An orbital eye looking at the centre of the box [lo, hi] [m] from the side (azimuth from +x towards
    +y, elevation above the floor), far enough that the whole box fits."""
    lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
    target = 0.5 * (lo_a + hi_a)
    radius = 0.5 * float(np.linalg.norm(hi_a - lo_a))
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    direction = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    position = target + distance_factor * max(radius, 0.5) / np.tan(np.deg2rad(37.5)) * direction
    return rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=position, look_target=target, eye_up=[0, 0, 1])


def _world_view(name: str, eye: rrb.EyeControls3D | None, contents: Sequence[str] | str = "$origin/**"
                ) -> rrb.Spatial3DView:
    return rrb.Spatial3DView(origin=WORLD, name=name, contents=contents, line_grid=rrb.LineGrid3D(visible=False),
                             eye_controls=eye)


def collapsed_panels() -> list[object]:
    """The side panels of every default layout, collapsed so that the views get the window."""
    return [rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
            rrb.TimePanel(state="collapsed")]




def _eye(bounds: tuple[FloatArray, FloatArray] | None) -> rrb.EyeControls3D | None:
    return None if bounds is None else workspace_eye(*bounds)


def default_blueprint(rig_or_cameras: StereoRig | Iterable[Camera], *,
                      bounds: tuple[FloatArray, FloatArray] | None = None) -> rrb.Blueprint:
    """The layout of a throw (`estim view`, `write_throw_recording`): the 3-D workspace, one 2-D view per
    camera image (``world/{cam}/image``) and the detections [px] (``plots/pixels``).

    Parameters
    ----------
    rig_or_cameras : StereoRig or iterable of Camera
        The cameras; their names give the entity paths.
    bounds : (lo (3,), hi (3,)), optional
        The workspace box [m] the 3-D eye looks at (`scene.workspace_bounds`).
    """
    cameras = cameras_of(rig_or_cameras)
    image_views = [rrb.Spatial2DView(origin=image_entity(cam), name=cam.name) for cam in cameras]
    return rrb.Blueprint(
        rrb.Horizontal(
            # the 3-D view wide (its field of view is vertical), the images under it
            rrb.Vertical(_world_view("workspace", _eye(bounds)), rrb.Horizontal(*image_views), row_shares=[3, 2]),
            rrb.TimeSeriesView(origin=PIXELS_ENTITY, name="detections [px]",
                               plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.LeftTop)),
            column_shares=[3, 2],
        ),
        *collapsed_panels(),
    )


def rig_blueprint(rig_or_cameras: StereoRig | Iterable[Camera], *,
                  bounds: tuple[FloatArray, FloatArray] | None = None) -> rrb.Blueprint:
    """The layout of a rig alone (`estim rig view`): the 3-D workspace and one 2-D view per camera's
    image frame, without the detection plots of a throw (a rig has none)."""
    cameras = cameras_of(rig_or_cameras)
    image_views = [rrb.Spatial2DView(origin=image_entity(cam), name=cam.name) for cam in cameras]
    return rrb.Blueprint(
        rrb.Vertical(_world_view("workspace", _eye(bounds)), rrb.Horizontal(*image_views), row_shares=[3, 2]),
        *collapsed_panels(),
    )


LEGEND_MAX_ROWS = 7
"""Estimators one crossing-error plot holds before its legend covers the lines (`catch_blueprint`)."""


def _has_parameters(name: str) -> bool:
    """Whether an estimator's name says it models drag or spin (``<backend>[_drag][_spin]``, ``gtsam_known_drag``)."""
    return "drag" in name or "spin" in name


def catch_blueprint(
    rig_or_cameras: StereoRig | Iterable[Camera],
    *,
    bounds: tuple[FloatArray, FloatArray] | None = None,
    plane_view: tuple[ArrayLike, float] | None = None,
    zoom_half_width_mm: float | None = None,
    error_range_mm: float | None = 100.0,
    arm: bool = False,
    estimators: Sequence[str] = (),
    plane_axes: str = "(y, z)",
) -> rrb.Blueprint:
    """The layout of `estim catch` and `estim compare`: the 3-D workspace with the cameras' images under
    it; the catch-plane view (y, z) [mm], the crossing error [mm] (and the arm's distance to its target,
    in a tab) and the detections [px] on the right.

    Parameters
    ----------
    bounds : (lo (3,), hi (3,)), optional
        The workspace box [m] of the default 3-D eye.
    plane_view : (centre (2,) [mm], half width [mm]), optional
        What the catch-plane view frames (`estimates.log_plane_view` returns it).
    zoom_half_width_mm : float, optional
        Half width of a second, zoomed catch-plane view beside it [mm] (needs `plane_view`).
    error_range_mm : float or None
        Upper end of the crossing-error axis [mm] (early frames are metres off); None: automatic.
    arm : bool
        Add the tab with the arm's distance to its target [mm] (``plots/arm_to_target_mm``).
    plane_axes : str
        The catch-plane view's axes in world terms (`estimates.plane_axes_label`; "(y, z)" for x = const).
    estimators : names of the estimators recorded
        More than `LEGEND_MAX_ROWS` of them: the crossing error is split in one plot for the
        gravity-only estimators and one for those with drag or spin, each taller, with its
        legend over the early frames (whose errors run off the axis) instead of over the
        converged ones; a legend of 14 names covered most of one plot.
    """
    cameras = cameras_of(rig_or_cameras)
    image_views = [rrb.Spatial2DView(origin=image_entity(cam), name=cam.name) for cam in cameras]
    def framed(half: float) -> rrb.VisualBounds2D | None:
        if plane_view is None:
            return None
        centre = np.asarray(plane_view[0], float)
        return rrb.VisualBounds2D(x_range=[centre[0] - half, centre[0] + half],
                                  y_range=[centre[1] - half, centre[1] + half])

    grid, zoom_grid = f"- /{PLANE_VIEW_ENTITY}/grid/**", f"- /{PLANE_VIEW_ENTITY}/zoom_grid/**"
    plane: rrb.View | rrb.Horizontal = rrb.Spatial2DView(
        origin=PLANE_VIEW_ENTITY, name=f"catch plane {plane_axes} mm, 3σ", contents=["$origin/**", zoom_grid],
        visual_bounds=framed(float(plane_view[1]) if plane_view is not None else 0.0))
    if plane_view is not None and zoom_half_width_mm is not None:
        zoom = rrb.Spatial2DView(origin=PLANE_VIEW_ENTITY, name=f"zoom ±{zoom_half_width_mm:g} mm",
                                 contents=["$origin/**", grid], visual_bounds=framed(float(zoom_half_width_mm)))
        plane = rrb.Horizontal(plane, zoom)
    axis = None if error_range_mm is None else rrb.ScalarAxis(range=(0.0, float(error_range_mm)))
    names = list(estimators)
    shares = [4, 3, 3]
    errors: rrb.View | rrb.Vertical
    if len(names) > LEGEND_MAX_ROWS:
        groups = {"gravity only": [n for n in names if not _has_parameters(n)],
                  "drag or spin": [n for n in names if _has_parameters(n)]}
        views = [rrb.TimeSeriesView(origin=CROSSING_ERROR_ENTITY, name=f"crossing error [mm]: {label}",
                                    contents=[f"$origin/{n}" for n in group], axis_y=axis,
                                    plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.LeftTop))
                 for label, group in groups.items() if group]
        errors = rrb.Vertical(*views) if len(views) > 1 else views[0]
        shares = [3, 5, 2]
    else:
        errors = rrb.TimeSeriesView(origin=CROSSING_ERROR_ENTITY, name="crossing error [mm]", axis_y=axis,
                                    plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightTop))
    mm_plots: rrb.View | rrb.Vertical | rrb.Tabs = errors
    if arm:
        mm_plots = rrb.Tabs(errors, rrb.TimeSeriesView(origin=ARM_ERROR_ENTITY, name="arm to target [mm]",
                                                       plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightTop)),
                            active_tab=0)
    pixels = rrb.TimeSeriesView(origin=PIXELS_ENTITY, name="detections [px]",
                                plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.LeftTop))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(_world_view("workspace", _eye(bounds)), rrb.Horizontal(*image_views), row_shares=[3, 2]),
            rrb.Vertical(plane, mm_plots, pixels, row_shares=shares),
            column_shares=[3, 2],
        ),
        *collapsed_panels(),
    )


def jacnet_blueprint(
    rig_or_cameras: StereoRig | Iterable[Camera],
    *,
    fits: Sequence[str] = (),
    runs: Sequence[str] = (),
    bounds: tuple[FloatArray, FloatArray] | None = None,
) -> rrb.Blueprint:
    """Layout of a Jacobian-network recording: one tab per fit (the 3-D workcell and the two
    images with that fit's Jacobian arrows and its positioning runs) and the log10 errors per
    cycle, one plot per experiment.

    Parameters
    ----------
    rig_or_cameras : the cameras whose images are shown (the unbumped pair)
    fits : names of the fits (``finite_difference``, ``factor_graph``); one tab each
    runs : experiment names (``table1``, ``bump``); one error plot each, every fit in its colour
    bounds : the workcell box [m] of the default 3-D eye
    """
    cameras = cameras_of(rig_or_cameras)
    tabs = []
    for fit in fits or ("",):
        hidden = [f"- {image_entity(cam)}/jacnet/J_{other}/**" for cam in cameras for other in fits if other != fit]
        hidden += [f"- /world/jacnet/{run}_{other}/**" for run in runs for other in fits if other != fit]
        hidden += [f"- {image_entity(cam)}/jacnet/{run}_{other}/**" for cam in cameras for run in runs
                   for other in fits if other != fit]
        images = [rrb.Spatial2DView(origin=image_entity(cam), name=f"{cam.name}: J columns, targets, c",
                                    contents=["$origin/**", *hidden]) for cam in cameras]
        name = fit.replace("_", " ") if fit else "network"
        tabs.append(rrb.Horizontal(
            _world_view(f"workcell ({name})", _eye(bounds), contents=["$origin/**", *hidden,
                                                                       *[f"- /world/{c}_bumped/**"
                                                                         for c in (cam.name for cam in cameras)]]),
            rrb.Grid(*images, grid_columns=2),
            column_shares=[1, 1], name=name))
    plots = [rrb.TimeSeriesView(origin=f"{JACNET_PLOTS_ENTITY}/{run}", name=f"{run}: log10(error / px) per cycle",
                                plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightTop))
             for run in runs] or [rrb.TimeSeriesView(origin=JACNET_PLOTS_ENTITY, name="log10(error / px) per cycle")]
    return rrb.Blueprint(
        rrb.Vertical(rrb.Tabs(*tabs, active_tab=0), rrb.Horizontal(*plots), row_shares=[3, 1]),
        *collapsed_panels(),
    )


__all__ = ["catch_blueprint", "default_blueprint", "jacnet_blueprint", "workspace_eye", "PLOTS_ENTITY"]
