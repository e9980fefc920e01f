"""Rerun recordings of rigs, detections, estimates and the network of Jacobians: all of estim's Rerun logging.

Every function takes an explicit `rerun.RecordingStream` (never the global one). A
recording goes to an ``.rrd`` file, to a viewer, or both::

    with recording_to("throw.rrd", blueprint=default_blueprint(rig)) as rec:  # file published at the end
        log_rig(rec, rig, plane=Plane.x_equals(-3.0))                          # static scene
        log_stereo_track(rec, rig, track, images=images, p_world_true=p)       # per frame

or step by step: `new_recording`, `save_recording` / `open_outputs` (before logging:
Rerun streams only what is logged afterwards), the ``log_*`` functions, `finish`
(flush, footer, publish; `abort` on error). The writers (`write_throw_recording`,
`write_dataset_recording`, `write_catch_recording`) do all of it from plain values.

Modules, one subject each: `streams` (files, viewer, spawning), `entities` (entity
paths and timelines; the entity tree is listed there), `style` (one colour per
estimator, fit and motor axis), `scene` (rig, ground, planes, frames, true ball),
`series` (time series in columns), `estimates` (estimates, ellipsoids, the 2-D
catch-plane view), `flights` (the table-tennis benchmark),
`jacnet`, `tower` (the tower of blocks), `blueprints` (default layouts), `writers`, `readback`,
`sweep` (a design sweep's curves, table and figure).

Timelines: ``frame`` (sequence: frame index from release) and ``time`` (duration [s]
from release) on every per-frame row; ``cycle`` for the network of Jacobians.
Wall-clock ``log_time``/``log_tick`` and the recording start-time property are
switched off so that the file content depends only on what is logged.

Several throws in one recording: pass ``throw=k`` to the per-frame functions. Every
row then also carries the ``throw`` sequence timeline, ``frame`` and ``time`` restart at
0 for each throw, and the path of the throw is logged on the ``throw``/``frame``/``time``
timelines at the throw's first frame instead of statically.

A missing detection (NaN, docs/conventions.md) is logged as an empty batch (``Points2D``
with no positions, ``Scalars`` with no value): the row exists, it clears what the views
show, and no NaN is ever written. Series of many rows go in one `rr.send_columns` call.
"""

from estim.recording.blueprints import catch_blueprint, default_blueprint, jacnet_blueprint, workspace_eye
from estim.recording.entities import (
    ARM_ERROR_ENTITY,
    CROSSING_ERROR_ENTITY,
    CYCLE_TIMELINE,
    ESTIMATES_ENTITY,
    FRAME_TIMELINE,
    GROUND_ENTITY,
    JACNET_ENTITY,
    JACNET_PLOTS_ENTITY,
    PIXELS_ENTITY,
    PLANE_ENTITY,
    PLANE_VIEW_ENTITY,
    PLOTS_ENTITY,
    ROBOT_ENTITY,
    THROW_TIMELINE,
    TIME_TIMELINE,
    TRUE_BALL_ENTITY,
    TRUE_CROSSING_ENTITY,
    WORLD,
)
from estim.recording.estimates import (
    EstimateSeries,
    covariance_ellipsoid,
    ellipse_points,
    estimate_color,
    log_estimate,
    log_estimate_series,
    log_estimate_styles,
    log_plane_view,
    plane_view_mm,
)
from estim.recording.flights import (flight_tube, flights_blueprint, log_flight_shot, log_flights_table,
                                     write_flights_recording)
from estim.recording.jacnet import (
    JacnetRecorder,
    jacnet_image_points,
    log_jacnet_errors,
    log_jacnet_jacobians,
    log_jacnet_nodes,
    log_jacnet_positioning,
)
from estim.recording.readback import ViewInfo, blueprint_views, entity_data_rows, view_entities
from estim.recording.scene import (
    circle_in_plane,
    log_frame,
    log_ground,
    log_ground_grid,
    log_image_bounds,
    log_plane,
    log_rig,
    log_stereo_track,
    log_trajectory,
    log_true_crossing,
    log_true_trajectory,
    set_frame_time,
    workspace_bounds,
)
from estim.recording.series import log_pixel_series, log_scalar_series
from estim.recording.streams import (
    DEFAULT_VIEWER_PORT,
    abort,
    check_recording_path,
    finish,
    new_recording,
    open_outputs,
    recording_to,
    save_recording,
    viewer_executable,
    viewer_hint,
)
from estim.recording.style import BALL_GREEN, estimator_color, fit_color
from estim.recording.sweep import log_sweep, sweep_blueprint, write_sweep_recording
from estim.recording.tower import (
    STEP_TIMELINE,
    TOWER_CAMERAS,
    TOWER_IMAGES_ENTITY,
    TowerCameraView,
    TowerRecording,
    TowerStep,
    log_tower_step,
    tower_blueprint,
)
from estim.recording.writers import (
    ArmSeries,
    log_arm,
    write_catch_recording,
    write_dataset_recording,
    write_throw_recording,
)

__all__ = [
    "ARM_ERROR_ENTITY", "BALL_GREEN", "CROSSING_ERROR_ENTITY", "CYCLE_TIMELINE", "DEFAULT_VIEWER_PORT",
    "ESTIMATES_ENTITY", "FRAME_TIMELINE", "GROUND_ENTITY", "JACNET_ENTITY", "JACNET_PLOTS_ENTITY", "PIXELS_ENTITY",
    "PLANE_ENTITY", "PLANE_VIEW_ENTITY", "PLOTS_ENTITY", "ROBOT_ENTITY", "THROW_TIMELINE", "TIME_TIMELINE",
    "TRUE_BALL_ENTITY", "TRUE_CROSSING_ENTITY", "WORLD",
    "ArmSeries", "EstimateSeries", "JacnetRecorder", "ViewInfo",
    "abort", "blueprint_views", "catch_blueprint", "check_recording_path", "circle_in_plane", "covariance_ellipsoid",
    "default_blueprint", "ellipse_points", "entity_data_rows", "estimate_color", "estimator_color", "finish",
    "fit_color", "jacnet_blueprint", "jacnet_image_points", "log_arm", "log_estimate", "log_estimate_series",
    "log_estimate_styles", "log_frame", "log_ground", "log_ground_grid", "log_image_bounds", "log_jacnet_errors",
    "log_jacnet_jacobians", "log_jacnet_nodes", "log_jacnet_positioning", "log_pixel_series", "log_plane",
    "log_plane_view", "log_rig", "log_scalar_series", "log_stereo_track", "log_trajectory", "log_true_crossing",
    "log_true_trajectory", "new_recording", "open_outputs", "plane_view_mm", "recording_to", "save_recording",
    "set_frame_time", "view_entities", "viewer_executable", "viewer_hint", "workspace_bounds",
    "workspace_eye", "write_catch_recording", "write_dataset_recording", "write_throw_recording",
    "log_sweep", "sweep_blueprint", "write_sweep_recording",
    "STEP_TIMELINE", "TOWER_CAMERAS", "TOWER_IMAGES_ENTITY", "TowerCameraView", "TowerRecording", "TowerStep",
    "log_tower_step", "tower_blueprint",
    "flight_tube", "flights_blueprint", "log_flight_shot", "log_flights_table", "write_flights_recording",
]
