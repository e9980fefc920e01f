"""The tower of blocks built from vision alone (Valencia 1996, section 5; `sim.workcell.tower`) in Rerun.

One row per stage of the task on the ``step`` timeline (sequence). What each camera
sees is logged under ``images/{cam}`` (a plain 2-D space: the blocks are found in the
image, not projected), the cell in 3-D under ``world``::

    world/{cam}, world/{cam}/image      the rig (`log_rig`) and a ground grid (static)
    images/{cam}/image                  Image HxWx3 uint8: the camera's rendered view
    images/{cam}/blobs                  LineStrips2D [px]: each block blob's hull, closed
    images/{cam}/axes                   LineStrips2D [px]: each blob's vertical axis
    images/{cam}/target                 Points2D [px]: the visual target in this image (when there is one)
    images/{cam}/led_line               LineStrips2D [px]: the two LED spots (when both are seen)
    images/{cam}/end_point              Points2D [px]: the detected end point (when seen)
    world/blocks                        Boxes3D [m]: every block (the tower growing)
    world/arm/leds, world/arm/rod       Points3D, LineStrips3D [m]: the LEDs and the gripper's rod
    world/arm/column, world/arm/links   LineStrips3D [m]: the arm as a chain of joints
    world/stage                         TextLog: the stage's name

The 3-D part is what the simulator knows (for the viewer only: the task never sees it).
The values come in plain arrays (`TowerStep`, one `TowerCameraView` per camera); the
simulator side that gathers them is `sim.workcell.tower_recording`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from estim.errors import InvalidInputError
from estim.geometry.camera import Camera
from estim.recording.blueprints import workspace_eye
from estim.recording.entities import WORLD
from estim.recording.scene import log_rig
from estim.recording.streams import abort, finish, new_recording, save_recording
from estim.typing import ArrayLike, FloatArray, NDArray

__all__ = ["STEP_TIMELINE", "TOWER_CAMERAS", "TOWER_IMAGES_ENTITY", "TowerCameraView", "TowerRecording", "TowerStep",
           "log_tower_step", "tower_blueprint"]

STEP_TIMELINE = "step"
TOWER_IMAGES_ENTITY = "images"
#: The two cameras' names, (left, right): the image entities ``images/left`` and ``images/right``.
TOWER_CAMERAS = ("left", "right")

_BLOB_COLOR = (0, 200, 255)
_AXIS_COLOR = (255, 200, 0)
_TARGET_COLOR = (0, 255, 0)
_LED_LINE_COLOR = (255, 0, 0)
_END_POINT_COLOR = (255, 60, 60)
_BLOCK_COLOR = (240, 240, 240)
_ROD_COLOR = (60, 60, 60)
_COLUMN_COLOR = (150, 150, 150)
_LINK_COLOR = (255, 140, 0)


@dataclass(frozen=True, eq=False)
class TowerCameraView:
    """What one camera shows at one step of the task.

    Attributes
    ----------
    image : uint8 array, shape (H, W, 3)
    blob_hulls_px : sequence of arrays, each shape (K, 2)
        The blobs' hulls [px], each closed (last point = first).
    blob_axes_px : sequence of arrays, each shape (2, 2)
        Each blob's vertical axis, top and bottom [px].
    target_uv_px : array, shape (2,), or None
        The visual target in this image [px].
    led_spots_uv_px : array, shape (2, 2), or None
        The two LED spots [px], None where the camera did not see both.
    end_point_uv_px : array, shape (2,), or None
        The end point (the spots' middle) [px].
    """

    image: NDArray[np.uint8]
    blob_hulls_px: Sequence[FloatArray]
    blob_axes_px: Sequence[FloatArray]
    target_uv_px: FloatArray | None = None
    led_spots_uv_px: FloatArray | None = None
    end_point_uv_px: FloatArray | None = None


@dataclass(frozen=True, eq=False)
class TowerStep:
    """One stage of the tower task: both cameras' views and the cell in 3-D (world frame [m]).

    Attributes
    ----------
    stage : str
        The stage's name ("scene", "goto", "align", "centre", "placed", ...).
    views : tuple of TowerCameraView
        (left, right).
    block_centres_world : array, shape (B, 3)
    block_half_sizes_m : array, shape (3,)
        Every block's half extents [m].
    block_quaternions_xyzw : array, shape (B, 4)
        Each block's orientation (block -> world).
    leds_world : array, shape (2, 3)
    rod_world : array, shape (2, 3)
        The gripper's rod, wrist to pad.
    arm_chain_world : array, shape (L, 3)
        The column's foot, the carriage, the joints and the LEDs' middle, in order.
    """

    stage: str
    views: tuple[TowerCameraView, TowerCameraView]
    block_centres_world: FloatArray
    block_half_sizes_m: FloatArray
    block_quaternions_xyzw: FloatArray
    leds_world: FloatArray
    rod_world: FloatArray
    arm_chain_world: FloatArray


def tower_blueprint(points_world: ArrayLike) -> rrb.Blueprint:
    """The layout: both camera images stacked on the left, the cell in 3-D on the right.

    The 3-D eye frames `points_world` (N, 3) [m] (the cameras, the blocks, the arm); Rerun's
    own grid is hidden (the rig's ground grid is drawn); the side panels start collapsed.
    """
    points = np.asarray(points_world, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 1:
        raise InvalidInputError(f"points_world must have shape (N, 3) with N >= 1, got {np.shape(points_world)}")
    eye = workspace_eye(points.min(axis=0), points.max(axis=0), azimuth_deg=-120.0, elevation_deg=35.0,
                        distance_factor=1.6)
    views = [rrb.Spatial2DView(origin=f"{TOWER_IMAGES_ENTITY}/{c}", name=f"{c} camera") for c in TOWER_CAMERAS]
    cell = rrb.Spatial3DView(origin=WORLD, name="cell (simulator truth, for the viewer only)",
                             line_grid=rrb.LineGrid3D(visible=False), eye_controls=eye)
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*views), cell, column_shares=[2, 3]),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"))


def log_tower_step(rec: rr.RecordingStream, step_index: int, step: TowerStep) -> None:
    """Log one stage at ``step = step_index`` (module docstring for the entities)."""
    if len(step.views) != len(TOWER_CAMERAS):
        raise InvalidInputError(f"a tower step needs {len(TOWER_CAMERAS)} camera views, got {len(step.views)}")
    rec.set_time(STEP_TIMELINE, sequence=int(step_index))
    for cam, view in zip(TOWER_CAMERAS, step.views):
        base = f"{TOWER_IMAGES_ENTITY}/{cam}"
        rec.log(f"{base}/image", rr.Image(view.image))
        rec.log(f"{base}/blobs", rr.LineStrips2D(list(view.blob_hulls_px), colors=_BLOB_COLOR))
        rec.log(f"{base}/axes", rr.LineStrips2D(list(view.blob_axes_px), colors=_AXIS_COLOR))
        if view.target_uv_px is not None:
            rec.log(f"{base}/target", rr.Points2D([view.target_uv_px], radii=4.0, colors=_TARGET_COLOR))
        if view.led_spots_uv_px is not None:
            rec.log(f"{base}/led_line", rr.LineStrips2D([view.led_spots_uv_px], colors=_LED_LINE_COLOR, radii=1.0))
        if view.end_point_uv_px is not None:
            rec.log(f"{base}/end_point", rr.Points2D([view.end_point_uv_px], radii=3.0, colors=_END_POINT_COLOR))
    centres = np.asarray(step.block_centres_world, dtype=np.float64).reshape(-1, 3)
    quats = [rr.Quaternion(xyzw=q) for q in np.asarray(step.block_quaternions_xyzw, dtype=np.float64).reshape(-1, 4)]
    half_sizes = np.tile(step.block_half_sizes_m, (len(centres), 1))
    rec.log(f"{WORLD}/blocks", rr.Boxes3D(centers=centres, half_sizes=half_sizes, quaternions=quats,
                                          colors=_BLOCK_COLOR, fill_mode="solid"))
    rec.log(f"{WORLD}/arm/leds", rr.Points3D(step.leds_world, radii=0.006, colors=_LED_LINE_COLOR))
    rec.log(f"{WORLD}/arm/rod", rr.LineStrips3D([step.rod_world], radii=0.006, colors=_ROD_COLOR))
    chain = np.asarray(step.arm_chain_world, dtype=np.float64)
    rec.log(f"{WORLD}/arm/column", rr.LineStrips3D([chain[:2]], radii=0.02, colors=_COLUMN_COLOR))
    rec.log(f"{WORLD}/arm/links", rr.LineStrips3D([chain[1:]], radii=0.008, colors=_LINK_COLOR))
    rec.log(f"{WORLD}/stage", rr.TextLog(step.stage))


class TowerRecording:
    """A tower task's ``.rrd`` file: `start` once (rig and layout), `log_step` per stage, then `finish`.

    Parameters
    ----------
    path : str or Path
        The ``.rrd`` file (published complete by `finish`; removed by `abort`).
    recording_id : str
        Rerun's recording id.
    """

    def __init__(self, path: str | Path, recording_id: str = "jacnet-tower") -> None:
        self.rec = new_recording("estim", recording_id)
        save_recording(self.rec, path)
        self.started = False
        self.step = 0

    def start(self, cameras: Iterable[Camera], points_world: ArrayLike) -> None:
        """The static scene: the (left, right) cameras and a ground grid, and `tower_blueprint(points_world)`."""
        log_rig(self.rec, list(cameras), ground_size_m=1.5, image_plane_distance_m=0.08)
        self.rec.send_blueprint(tower_blueprint(points_world))
        self.started = True

    def log_step(self, step: TowerStep) -> None:
        """Log the next stage (`log_tower_step` at the next ``step``)."""
        if not self.started:
            raise InvalidInputError("TowerRecording.start must come before the first log_step")
        log_tower_step(self.rec, self.step, step)
        self.step += 1

    def finish(self) -> None:
        """Flush and publish the file (`estim.recording.finish`)."""
        finish(self.rec)

    def abort(self) -> None:
        """Drop the unpublished file after an error (`estim.recording.abort`)."""
        abort(self.rec)
