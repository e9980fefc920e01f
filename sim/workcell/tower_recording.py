"""Rerun recording of a tower task (``estim jacnet tower --rrd``): the simulator's side.

After every stage of the task (`sim.workcell.tower`, `TowerTask.log`), `TowerRecorder`
gathers what only the simulator has (both cameras rendered, the blobs found in them,
the LED detections, the blocks' poses and the arm's joints from pybullet) into an
`estim.recording.TowerStep`, which `estim.recording.TowerRecording` writes (entities and
layout: `estim.recording.tower`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from estim import recording
from sim.workcell.block_vision import find_blocks

__all__ = ["TowerRecorder", "arm_chain", "tower_step"]

#: The gripper's rod drawn from this high above the LEDs' middle down to this far below it [m].
_ROD_TOP_M = 0.11
_ROD_BOTTOM_M = 0.015


def arm_chain(task: Any) -> np.ndarray:
    """The arm from pybullet's truth (L, 3) [m]: the column's foot, the carriage on it, the shoulder,
    elbow and wrist joints, and the middle of the LEDs (the links after the wrist)."""
    client, body = task.cell.client, task.cell.arm.body_id
    n = client.getNumJoints(body)
    frames = [np.array(client.getLinkState(body, j, computeForwardKinematics=True)[4]) for j in range(n)]
    foot = np.array(client.getBasePositionAndOrientation(body)[0]) * [1.0, 1.0, 0.0]
    return np.array([foot, *frames[:4], np.mean(frames[4:], axis=0)]) if n > 4 else np.array([foot, *frames])


def _camera_view(image: np.ndarray, i: int, target_c: np.ndarray | None, detection: Any) -> recording.TowerCameraView:
    """Camera `i`'s `TowerCameraView`: its image, the uncut blobs found in it, the target, the LEDs."""
    blobs = [b for b in find_blocks(image) if not b.cut]
    hulls = [np.vstack([b.hull_uv_px, b.hull_uv_px[:1]]) for b in blobs]
    axes = [np.array([[b.centre_uv_px[0], b.bbox_px[1]], [b.centre_uv_px[0], b.bbox_px[3]]]) for b in blobs]
    target = None if target_c is None else np.array([target_c[i], target_c[2]])
    seen = detection is not None and detection.visible
    return recording.TowerCameraView(image, hulls, axes, target, detection.spots_uv_px if seen else None,
                                     detection.uv_px if seen else None)


def tower_step(task: Any, what: str, target_c: np.ndarray | None) -> recording.TowerStep:
    """The `estim.recording.TowerStep` of `task` (a `sim.workcell.tower.TowerTask`) now, at stage `what`
    with visual target `target_c` (u_left, u_right, mean v) [px] or None."""
    images = task.eyes.full()
    obs = task.plant.last_observation
    views = tuple(_camera_view(images[i], i, target_c, None if obs is None else obs.detections[i])
                  for i in range(len(recording.TOWER_CAMERAS)))
    poses = task.scene.block_poses()
    quats = np.array([task.cell.client.getQuaternionFromEuler((0.0, 0.0, float(p[3]))) for p in poses])
    leds = task.cell.geometry.led_positions(task.cell.q_achieved)
    middle = leds.mean(axis=0)
    rod = np.array([middle + np.array([0.0, 0.0, _ROD_TOP_M]), middle - np.array([0.0, 0.0, _ROD_BOTTOM_M])])
    return recording.TowerStep(what, (views[0], views[1]), poses[:, :3], np.array(task.scene.spec.half_extents_m),
                               quats.reshape(-1, 4), leds, rod, arm_chain(task))


class TowerRecorder:
    """A recorder callable ``(task, what, target_c)`` that `sim.workcell.tower.build_tower` calls.

    Parameters
    ----------
    path : str or Path
        The ``.rrd`` file (`estim.recording.TowerRecording`).
    """

    def __init__(self, path: str | Path) -> None:
        self.writer = recording.TowerRecording(path)

    def __call__(self, task: Any, what: str, target_c: np.ndarray | None) -> None:
        if not self.writer.started:
            # the 3-D eye frames the cameras, the blocks and the arm
            points = np.vstack([[cam.c_world for cam in task.cell.cameras], task.scene.block_poses()[:, :3],
                                arm_chain(task)])
            self.writer.start(task.cell.cameras, points)
        self.writer.log_step(tower_step(task, what, target_c))

    def finish(self) -> None:
        """Publish the file."""
        self.writer.finish()
