"""The tower task's block vision: rendered windows of both cameras and the blobs in them.

`BlockEyes` renders the workcell's cameras (no supersampling: blobs need no sub-pixel canvas)
and finds the block blobs (`sim.workcell.block_vision.find_blocks`); the functions below pick
and pair blobs, and read where a block's top edges lie [px].
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy import ndimage
from scipy.optimize import linear_sum_assignment

from sim.quiet import c_output_silenced

with c_output_silenced():
    import pybullet

from estim.errors import EstimError
from estim.typing import FloatArray, NDArray
from sim.render import CameraView, opengl_projection_matrix
from sim.workcell.block_vision import BlockBlob, find_blocks
from sim.workcell.cell import Workcell
from sim.workcell.tower.maps import TowerNetwork

__all__ = ["FAILURE_KINDS", "BlockEyes", "TaskFailed", "edge_middle", "nearest_blob", "pair_blobs", "union_bbox"]


#: Why a tower task stopped (`TaskFailed.kind`, `sim.workcell.tower.TowerRun.failure_kind`).
FAILURE_KINDS = {
    "blocks_not_found": "fewer blocks found in both images than the tower needs",
    "leds_not_seen": "the LEDs not seen in both images while positioning",
    "edges_unreadable": "no edge of a block's top read in either image (no heading for the wrist)",
    "no_contact": "the column went down to its limit without the pad (or the held block) touching",
    "grasp_missed": "the pad touched nothing it could hold",
    "blobs_not_apart": "the held block's blob never came apart from the tower's over the sweep",
    "held_not_seen": "the held block's blob not told from another block's (merged with it) over the sweep",
    "tower_not_seen": "the tower's blob not found where it stood",
    "out_of_reach": "a move outside the arm's joint or column limits",
    "tower_toppled": "after a release a block stood more than half a block height from its place (truth)",
}


class TaskFailed(EstimError):
    """The tower task could not go on; `kind` is one of `FAILURE_KINDS`."""

    def __init__(self, message: str, kind: str):
        if kind not in FAILURE_KINDS:
            raise ValueError(f"unknown failure kind {kind!r}")
        super().__init__(message)
        self.kind = kind


_NEAR_M, _FAR_M = 0.02, 5.0


class BlockEyes:
    """Block images of the workcell's cameras.

    `full` and `window` point-sample the lens' image of a pinhole canvas as large as the image (one
    point a pixel: fast, and enough for blobs and their centres; the grey levels of an edge's pixels
    are then only the canvas' staircase, blurred). `fine` renders a block as a pixel-integrating sensor
    sees it: each pixel the mean of `samples` x `samples` points spread evenly over its area, sampled
    from a canvas `samples` times finer; the grey level of an edge's pixel is then how much of it the
    block covers, which `find_blocks` reads to a fraction of a pixel (the edges that turn the wrist).
    """

    def __init__(self, cell: Workcell, samples: int = 6):
        self.cell = cell
        self.samples = int(samples)
        self._views: dict[int, tuple[CameraView, CameraView]] = {}

    def views(self, samples: int = 1) -> tuple[CameraView, CameraView]:
        if samples not in self._views:
            self._views[samples] = tuple(CameraView.for_camera(cam, near_m=_NEAR_M, far_m=_FAR_M, supersample=samples)
                                         for cam in self.cell.cameras)  # type: ignore[assignment]
        return self._views[samples]

    def full(self) -> np.ndarray:
        """Both cameras' full images (one point a pixel), uint8 (2, H, W, 3)."""
        return np.stack([self._render(i, (0, 0, *self.cell.cameras[i].size_px), 1) for i in (0, 1)])

    def window(self, i: int, bbox: tuple[int, int, int, int], margin: int, samples: int = 1
               ) -> tuple[np.ndarray, tuple[int, int]]:
        """Camera `i`'s image of the box (u0, v0, u1, v1) [px] grown by `margin` and clipped to the image,
        `samples` x `samples` points a pixel; returns the window and its top-left corner (u, v) [px]."""
        w, h = self.cell.cameras[i].size_px
        u0, v0 = max(0, bbox[0] - margin), max(0, bbox[1] - margin)
        u1, v1 = min(w, bbox[2] + margin + 1), min(h, bbox[3] + margin + 1)
        return self._render(i, (u0, v0, u1, v1), samples), (u0, v0)

    def fine(self, i: int, blob: BlockBlob, top_rows: int | None = None, margin: int = 12) -> BlockBlob:
        """Blob `blob` of camera `i` with its top edges (`BlockBlob.edge_angles_rad`, the hull) measured again
        in a pixel-integrating window round it (class docstring), to a fraction of a pixel; its centre, top
        and box stay as they were. `blob` itself where that window shows no blob near it."""
        img, off = self.window(i, blob.bbox_px, margin, self.samples)
        found = [b for b in find_blocks(img, offset_uv_px=off, top_rows=top_rows, subpixel=True)
                 if np.linalg.norm(b.target_uv_px - blob.target_uv_px) < 5.0]
        if not found:
            return blob
        b = min(found, key=lambda b: float(np.linalg.norm(b.target_uv_px - blob.target_uv_px)))
        return replace(blob, hull_uv_px=b.hull_uv_px, edge_angles_rad=b.edge_angles_rad, edge_ends_uv_px=b.edge_ends_uv_px,
                       edge_sigma_rad=b.edge_sigma_rad)

    def _render(self, i: int, window: tuple[int, int, int, int], s: int) -> NDArray[np.uint8]:
        """Image pixels ``[u0, u1) x [v0, v1)`` of camera `i`, `s` x `s` points a pixel (class docstring):
        (v1-v0, u1-u0, 3) uint8."""
        view = self.views(s)[i]
        u0, v0, u1, v1 = window
        h, w = v1 - v0, u1 - u0
        offs = (np.arange(s) + 0.5) / s - 0.5  # the sample points across a pixel [px]
        if view.remap_rc is None:  # no lens distortion: the canvas is the image, s times finer
            rc = np.stack(np.mgrid[v0:v1, u0:u1].astype(np.float64)) * s + 0.5 * (s - 1)
            d_v, d_u = np.full_like(rc, 0.0), np.full_like(rc, 0.0)
            d_v[0], d_u[1] = s, s
        else:
            full = view.remap_rc
            H, W = full.shape[1:]
            # the canvas' (row, column) per image pixel step in v and in u, from the neighbours
            ra, rb = max(v0 - 1, 0), min(v1 + 1, H)
            ca, cb = max(u0 - 1, 0), min(u1 + 1, W)
            grid = full[:, ra:rb, ca:cb]
            d_v = np.gradient(grid, axis=1)[:, v0 - ra:v0 - ra + h, u0 - ca:u0 - ca + w]
            d_u = np.gradient(grid, axis=2)[:, v0 - ra:v0 - ra + h, u0 - ca:u0 - ca + w]
            rc = full[:, v0:v1, u0:u1]
        sub = (rc[:, :, None, :, None] + d_v[:, :, None, :, None] * offs[None, None, :, None, None]
               + d_u[:, :, None, :, None] * offs[None, None, None, None, :])
        sub = np.broadcast_to(sub, (2, h, s, w, s)).reshape(2, h * s, w * s)
        wc, hc = view.pinhole.size_px
        r_lo, c_lo = max(0, math.floor(sub[0].min()) - 2), max(0, math.floor(sub[1].min()) - 2)
        r_hi, c_hi = min(hc, math.ceil(sub[0].max()) + 3), min(wc, math.ceil(sub[1].max()) + 3)
        K = view.pinhole.K.copy()
        K[0, 2] -= c_lo
        K[1, 2] -= r_lo
        size = (c_hi - c_lo, r_hi - r_lo)
        proj = opengl_projection_matrix(K, size, _NEAR_M, _FAR_M)
        _, _, rgba, _, _ = self.cell.client.getCameraImage(
            size[0], size[1], view.view_gl, proj.T.ravel().tolist(),
            renderer=pybullet.ER_TINY_RENDERER, flags=pybullet.ER_NO_SEGMENTATION_MASK,
            **self.cell.lighting.camera_image_kwargs())
        canvas = np.asarray(rgba, dtype=np.uint8).reshape(size[1], size[0], 4)
        shifted = sub - np.array([r_lo, c_lo], dtype=np.float64)[:, None, None]
        out = np.empty((h, w, 3), dtype=np.uint8)
        for ch in range(3):
            plane = ndimage.map_coordinates(canvas[:, :, ch].astype(np.float64), shifted, order=1, mode="nearest")
            out[:, :, ch] = np.clip(np.rint(plane.reshape(h, s, w, s).mean(axis=(1, 3))), 0, 255).astype(np.uint8)
        return out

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
        raise TaskFailed("no block blob where one was expected", "tower_not_seen")
    return min(cands, key=lambda b: float(np.linalg.norm(b.centre_uv_px - uv)))


def union_bbox(*boxes: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    """The smallest box (u0, v0, u1, v1) [px] holding every one of `boxes`."""
    b = np.array(boxes)
    return int(b[:, 0].min()), int(b[:, 1].min()), int(b[:, 2].max()), int(b[:, 3].max())


def pair_blobs(tn: TowerNetwork, left: tuple[BlockBlob, ...], right: tuple[BlockBlob, ...],
               max_px: float = 12.0) -> list[tuple[BlockBlob, BlockBlob]]:
    """Pair left and right blobs: the one assignment (`scipy.optimize.linear_sum_assignment`) that makes the
    summed distances from each right blob to where the table map predicts it least, pairs further than
    `max_px` left out. (Each left blob taking its nearest right blob in turn could take another block's.)"""
    if not left or not right:
        return []
    pred = tn.table_map(np.array([b.centre_uv_px for b in left]))
    d = np.linalg.norm(pred[:, None, :] - np.array([r.centre_uv_px for r in right])[None], axis=2)
    rows, cols = linear_sum_assignment(np.minimum(d, 10.0 * max_px))
    return [(left[i], right[j]) for i, j in zip(rows, cols) if d[i, j] < max_px]


def edge_middle(blob: BlockBlob, k: int) -> FloatArray:
    """The middle of the blob's edge k (`BlockBlob.edge_angles_rad`: from the top vertex A to its end
    `BlockBlob.edge_ends_uv_px` before, k = 0, or after, k = 1, A on the hull) [px]."""
    hull = blob.hull_uv_px
    return 0.5 * (hull[int(np.argmin(hull[:, 1]))] + blob.edge_ends_uv_px[k])
