"""A Rerun recording of a rig design: both rigs, the sampled flights and each rig's crossing ellipses.

Entities (static)::

    world/{rig}_{cam}              the cameras of each rig (``scenario_`` and ``design_`` names), `log_rig`
    world/catch_plane              the catch plane
    world/flights                  LineStrips3D: every sampled flight [m]
    design/{rig}/ellipses          LineStrips2D: each throw's 1-sigma crossing-bound ellipse in the
                                   catch-plane view [mm] (`estim.recording.plane_view_mm` axes)
    design/{rig}/crossings         Points2D: the true crossings [mm]

The blueprint puts the 3-D world beside the two catch-plane views.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from estim.design.objective import bound_covariances, cameras_arrays, rig_geometry
from estim.design.problem import DesignProblem, intrinsics_of
from estim.geometry.camera import Camera
from estim.geometry.plane import Plane
from estim.recording import ellipse_points, log_rig, plane_view_mm, recording_to
from estim.recording.blueprints import collapsed_panels, workspace_eye

__all__ = ["DESIGN_VIEW_ENTITY", "write_design_recording"]

DESIGN_VIEW_ENTITY = "design"
_COLORS = {"scenario": (230, 120, 40), "design": (40, 160, 230)}


def _renamed(cameras: Sequence[Camera], prefix: str) -> list[Camera]:
    return [Camera(c.K, c.T_world_cam, c.size_px, c.dist, name=f"{prefix}_{c.name}") for c in cameras]


def write_design_recording(path: str | Path, problem: DesignProblem, scenario_cameras: Sequence[Camera],
                           design_cameras: Sequence[Camera], *, plane: Plane, objective: str = "decision",
                           overwrite: bool = False) -> None:
    """Write the recording of a design to `path` (``.rrd``).

    Parameters
    ----------
    problem : DesignProblem
        The design's throws (of the designed rig's cameras).
    scenario_cameras, design_cameras : sequence of Camera
        The two rigs (any numbers of cameras).
    plane : Plane
        The catch plane.
    objective : str
        Which frames the ellipses use: those of the decision (default) or, for ``final``, all.
    """
    rigs = {"scenario": tuple(scenario_cameras), "design": tuple(design_cameras)}
    crossings_mm = plane_view_mm(plane, problem.crossing_p_world)
    frames = np.ones_like(problem.decision_frames) if objective == "final" else problem.decision_frames
    flip = np.diag([1.0, -1.0])
    strips, sd_mm = {}, {}
    for name, rig in rigs.items():
        p = problem if len(rig) == problem.n_cameras else DesignProblem(
            intrinsics_of(rig, len(rig)), problem.t_s, problem.states, plane, sigma_px=problem.sigma_px,
            g=problem.model.g, drag_k_per_m=problem.model.drag_k_per_m,
            reaction_s=problem.reaction_s, ball_radius_m=problem.ball_radius_m)
        R, c = cameras_arrays(rig)
        C = bound_covariances(p, rig_geometry(p, R, c), frames)[0]        # (T, 2, 2) [m^2], plane basis
        strips[name] = [ellipse_points(centre, 1e6 * flip @ Ci @ flip) for centre, Ci in zip(crossings_mm, C)]
        sd_mm[name] = float(np.mean(np.sqrt(np.trace(C, axis1=1, axis2=2)))) * 1e3
    # One scale for both rigs' views, so that the ellipses compare by eye: the larger rig's, with a margin.
    every = np.concatenate([np.concatenate(s) for s in strips.values()])
    centre, half = 0.5 * (every.min(axis=0) + every.max(axis=0)), 0.6 * float(np.ptp(every, axis=0).max())
    bounds = rrb.VisualBounds2D(x_range=[centre[0] - half, centre[0] + half],
                                y_range=[centre[1] - half, centre[1] + half])
    cams_c = np.array([cam.c_world for rig in rigs.values() for cam in rig])
    pts = np.concatenate([cams_c, problem.flight_samples.reshape(-1, 3)])
    blueprint = rrb.Blueprint(rrb.Horizontal(
        rrb.Spatial3DView(origin="world", name="rigs and flights", line_grid=rrb.LineGrid3D(visible=False),
                          eye_controls=workspace_eye(pts.min(axis=0), pts.max(axis=0), elevation_deg=35.0,
                                                    distance_factor=1.8)),
        rrb.Vertical(*(rrb.Spatial2DView(origin=f"{DESIGN_VIEW_ENTITY}/{name}", visual_bounds=bounds,
                                         name=f"{name} rig: crossing bound [mm], mean 1σ {sd_mm[name]:.2f} mm")
                       for name in rigs)),
        column_shares=[2, 1]), *collapsed_panels())
    with recording_to(path, blueprint=blueprint, overwrite=overwrite) as rec:
        cams = [c for name, rig in rigs.items() for c in _renamed(rig, name)]
        log_rig(rec, cams, plane=plane, plane_center_m=problem.crossing_p_world.mean(axis=0))
        n_t = problem.n_throws
        rec.log("world/flights", rr.LineStrips3D(list(problem.flight_samples[:-n_t].reshape(n_t, -1, 3)),
                                                 radii=0.004, colors=(120, 120, 120)), static=True)
        for name in rigs:
            rec.log(f"{DESIGN_VIEW_ENTITY}/{name}/ellipses", rr.LineStrips2D(strips[name], colors=_COLORS[name]),
                    static=True)
            rec.log(f"{DESIGN_VIEW_ENTITY}/{name}/crossings", rr.Points2D(crossings_mm, radii=rr.Radius.ui_points(2.5),
                                                                           colors=(255, 255, 255)), static=True)
