"""The tower task's block vision: rendered windows of both cameras and the blobs in them.

`BlockEyes` renders the workcell's cameras (no supersampling: blobs need no sub-pixel canvas)
and finds the block blobs (`sim.workcell.block_vision.find_blocks`); the functions below pick
and pair blobs, and read a block's visual target and its top edges off them [px].
"""

from __future__ import annotations

import numpy as np

from estim.errors import EstimError
from estim.typing import FloatArray
from sim.render import CameraView, render
from sim.workcell.block_vision import BlockBlob, find_blocks
from sim.workcell.cell import Workcell
from sim.workcell.tower.maps import TowerNetwork

__all__ = ["BlockEyes", "TaskFailed", "edge_length", "edge_middle", "nearest_blob", "pair_blobs", "union_bbox",
           "visual_target"]


class TaskFailed(EstimError):
    """The tower task could not go on (a block or the LEDs not seen, no contact, ...)."""


class BlockEyes:
    """Block images: the workcell's cameras rendered without supersampling (blobs need no sub-pixel canvas)."""

    def __init__(self, cell: Workcell):
        self.cell = cell
        self.views = tuple(CameraView.for_camera(cam, near_m=0.02, far_m=5.0, supersample=1) for cam in cell.cameras)

    def full(self) -> np.ndarray:
        """Both cameras' full images, uint8 (2, H, W, 3)."""
        c = self.cell.client
        return np.stack([render(c, v, self.cell.lighting) for v in self.views])

    def window(self, i: int, bbox: tuple[int, int, int, int], margin: int) -> tuple[np.ndarray, tuple[int, int]]:
        """Camera `i`'s image of the box (u0, v0, u1, v1) [px] grown by `margin` and clipped to the image;
        returns the window and its top-left corner (u, v) [px]."""
        w, h = self.cell.cameras[i].size_px
        u0, v0 = max(0, bbox[0] - margin), max(0, bbox[1] - margin)
        u1, v1 = min(w, bbox[2] + margin + 1), min(h, bbox[3] + margin + 1)
        return self.cell.render_window(self.views[i], (u0, v0, u1, v1)), (u0, v0)

    def blobs_near(self, i: int, bbox: tuple[int, int, int, int], margin: int = 60) -> tuple[BlockBlob, ...]:
        """The block blobs in a window of camera `i` round `bbox`, widened (x2, x4) while a blob is cut by the
        window's edge rather than the image's."""
        for m in (margin, 2 * margin, 4 * margin):
            img, off = self.window(i, bbox, m)
            found = find_blocks(img, offset_uv_px=off)
            if not any(b.cut and not self.at_image_edge(i, b) for b in found):
                return found
        return found

    def at_image_edge(self, i: int, b: BlockBlob) -> bool:
        """Whether blob `b`'s box touches the edge of camera `i`'s image (a cut there is not the window's)."""
        w, h = self.cell.cameras[i].size_px
        u0, v0, u1, v1 = b.bbox_px
        return u0 == 0 or v0 == 0 or u1 == w - 1 or v1 == h - 1


def nearest_blob(blobs: tuple[BlockBlob, ...], uv: FloatArray, exclude: BlockBlob | None = None) -> BlockBlob:
    """The blob whose centre is nearest to `uv` [px], other than one within 3 px of `exclude`'s;
    raises `TaskFailed` where there is none."""
    cands = [b for b in blobs if exclude is None or np.linalg.norm(b.centre_uv_px - exclude.centre_uv_px) > 3.0]
    if not cands:
        raise TaskFailed("no block blob where one was expected")
    return min(cands, key=lambda b: float(np.linalg.norm(b.centre_uv_px - uv)))


def union_bbox(*boxes: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    """The smallest box (u0, v0, u1, v1) [px] holding every one of `boxes`."""
    b = np.array(boxes)
    return int(b[:, 0].min()), int(b[:, 1].min()), int(b[:, 2].max()), int(b[:, 3].max())


def pair_blobs(tn: TowerNetwork, left: tuple[BlockBlob, ...], right: tuple[BlockBlob, ...]
               ) -> list[tuple[BlockBlob, BlockBlob]]:
    """Match each left blob with the right blob nearest to where the table map predicts it."""
    pairs = []
    used: set[int] = set()
    for b in left:
        pred = tn.table_map(b.centre_uv_px)[0]
        d = [(float(np.linalg.norm(r.centre_uv_px - pred)), k) for k, r in enumerate(right) if k not in used]
        if not d:
            continue
        dist, k = min(d)
        if dist < 40.0:
            used.add(k)
            pairs.append((b, right[k]))
    return pairs


def visual_target(blobs: tuple[BlockBlob, BlockBlob], raise_px: float) -> FloatArray:
    """The visual target (u_axis_l, u_axis_r, mean v_top - raise_px) of a block's blobs [px]."""
    return np.array([blobs[0].centre_uv_px[0], blobs[1].centre_uv_px[0],
                     0.5 * (blobs[0].top_v_px + blobs[1].top_v_px) - raise_px])


def edge_length(blob: BlockBlob, k: int) -> float:
    """Length of the blob's edge k (see `edge_middle`) [px]."""
    hull = blob.hull_uv_px
    a = int(np.argmin(hull[:, 1]))
    return float(np.linalg.norm(hull[(a - 1 if k == 0 else a + 1) % len(hull)] - hull[a]))


def edge_middle(blob: BlockBlob, k: int) -> FloatArray:
    """The middle of the blob's edge k (`BlockBlob.edge_angles_rad`: A to the hull's vertex before, k = 0,
    or after, k = 1, the top vertex A) [px]."""
    hull = blob.hull_uv_px
    a = int(np.argmin(hull[:, 1]))
    return 0.5 * (hull[a] + hull[(a - 1 if k == 0 else a + 1) % len(hull)])
