"""Rerun recording of a tower task (``estim jacnet tower --rrd``).

On the ``step`` timeline, after every stage of the task (`sim.workcell.tower`):
both camera images (the workcell's distorted cameras, rendered), and on them
the blobs' hulls and axes, the visual target, the end point and the LED line as
detected; in 3-D the cameras, the arm (its links as a chain), its LEDs and pad,
and every block as a box (the tower growing). The 3-D part is the simulator's truth, for the viewer only.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from estim import recording
from sim.workcell.block_vision import find_blocks

__all__ = ["TowerRecorder"]

_CAMS = ("left", "right")


class TowerRecorder:
    """A recorder callable ``(task, what, target_c)`` that `sim.workcell.tower.build_tower` calls."""

    def __init__(self, path: str | Path) -> None:
        self.rec = recording.new_recording("estim", "jacnet-tower")
        recording.save_recording(self.rec, path)
        self._static_done = False
        self.step = 0

    def _static(self, task: Any) -> None:
        recording.log_rig(self.rec, task.cell.cameras, ground_size_m=1.5, image_plane_distance_m=0.08)
        # The layout once the cell is known: the 3-D eye frames the cameras and the table, Rerun's own
        # grid is hidden (the rig's ground grid is drawn), the side panels start collapsed.
        points = np.vstack([[cam.c_world for cam in task.cell.cameras], task.scene.block_poses()[:, :3],
                            self._arm_chain(task)])
        eye = recording.workspace_eye(points.min(axis=0), points.max(axis=0), azimuth_deg=-120.0,
                                      elevation_deg=35.0, distance_factor=1.6)
        views = [rrb.Spatial2DView(origin=f"images/{c}", name=f"{c} camera") for c in _CAMS]
        cell = rrb.Spatial3DView(origin="world", name="cell (simulator truth, for the viewer only)",
                                 line_grid=rrb.LineGrid3D(visible=False), eye_controls=eye)
        self.rec.send_blueprint(rrb.Blueprint(
            rrb.Horizontal(rrb.Vertical(*views), cell, column_shares=[2, 3]),
            rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
            rrb.TimePanel(state="collapsed")))
        self._static_done = True

    @staticmethod
    def _arm_chain(task: Any) -> np.ndarray:
        """The arm from pybullet's truth: the column's foot, the carriage on it, the shoulder,
        elbow and wrist joints, and the middle of the LEDs (the links after the wrist) [m]."""
        client, body = task.cell.client, task.cell.arm.body_id
        n = client.getNumJoints(body)
        frames = [np.array(client.getLinkState(body, j, computeForwardKinematics=True)[4]) for j in range(n)]
        foot = np.array(client.getBasePositionAndOrientation(body)[0]) * [1.0, 1.0, 0.0]
        return np.array([foot, *frames[:4], np.mean(frames[4:], axis=0)]) if n > 4 else np.array([foot, *frames])

    def __call__(self, task: Any, what: str, target_c: np.ndarray | None) -> None:
        if not self._static_done:
            self._static(task)
        rec = self.rec
        rec.set_time("step", sequence=self.step)
        self.step += 1
        images = task.eyes.full()
        obs = task.plant.last_observation
        for i, cam in enumerate(_CAMS):
            base = f"images/{cam}"
            rec.log(f"{base}/image", rr.Image(images[i]))
            blobs = find_blocks(images[i])
            strips = [np.vstack([b.hull_uv_px, b.hull_uv_px[:1]]) for b in blobs if not b.cut]
            rec.log(f"{base}/blobs", rr.LineStrips2D(strips, colors=(0, 200, 255)))
            axes = [np.array([[b.centre_uv_px[0], b.bbox_px[1]], [b.centre_uv_px[0], b.bbox_px[3]]])
                    for b in blobs if not b.cut]
            rec.log(f"{base}/axes", rr.LineStrips2D(axes, colors=(255, 200, 0)))
            if target_c is not None:
                rec.log(f"{base}/target", rr.Points2D([[target_c[i], target_c[2]]], radii=4.0, colors=(0, 255, 0)))
            if obs is not None and obs.detections[i].visible:
                d = obs.detections[i]
                rec.log(f"{base}/led_line", rr.LineStrips2D([d.spots_uv_px], colors=(255, 0, 0), radii=1.0))
                rec.log(f"{base}/end_point", rr.Points2D([d.uv_px], radii=3.0, colors=(255, 60, 60)))
        poses = task.scene.block_poses()
        half = np.array(task.scene.spec.half_extents_m)
        quats = [rr.Quaternion(xyzw=task.cell.client.getQuaternionFromEuler((0.0, 0.0, float(p[3]))))
                 for p in poses]
        rec.log("world/blocks", rr.Boxes3D(centers=poses[:, :3], half_sizes=np.tile(half, (len(poses), 1)),
                                           quaternions=quats, colors=(240, 240, 240), fill_mode="solid"))
        leds = task.cell.geometry.led_positions(task.cell.q_achieved)
        rec.log("world/arm/leds", rr.Points3D(leds, radii=0.006, colors=(255, 0, 0)))
        wrist = leds.mean(axis=0) + np.array([0.0, 0.0, 0.11])
        rec.log("world/arm/rod", rr.LineStrips3D([[wrist, leds.mean(axis=0) - np.array([0, 0, 0.015])]],
                                                 radii=0.006, colors=(60, 60, 60)))
        chain = self._arm_chain(task)
        rec.log("world/arm/column", rr.LineStrips3D([chain[:2]], radii=0.02, colors=(150, 150, 150)))
        rec.log("world/arm/links", rr.LineStrips3D([chain[1:]], radii=0.008, colors=(255, 140, 0)))
        rec.log("world/stage", rr.TextLog(what))

    def finish(self) -> None:
        recording.finish(self.rec)
