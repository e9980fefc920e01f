"""The tower of blocks built from vision alone (Valencia 1996, section 5, Figs 4-6; `docs/sources.md`).

Only pixels and motor counts go in. The arm (`sim/assets/rt100/rt100_gripper.urdf`)
carries its two LEDs across the wrist axis, so the end point does not move when
the wrist turns. Its network of Jacobians is measured once in a block-free cell
(`measure_network`: the paper's 5 x 17 x 8 grid, analytic LED detection, fitted
by the factor graph); the same measurement, kept per camera, gives a map from a
point's left-image position to its right-image position on the grid's lowest
layer (`TableMap`: a quadratic fit through the lowest nodes' image pairs), which
pairs each block's blobs in the two images, and where each camera images a
vertical line (`VerticalField`). No Cartesian coordinate of a block,
no camera calibration, is ever used: the simulator's truth only scores the result.

Each block (`build_tower`):

1. The arm is parked at fixed motor counts and both cameras are imaged
   (`sim.workcell.block_vision.find_blocks`: a fixed threshold, blobs, the hull's
   centre as the vertical axis, the blob's top, the edges A-B). The first block
   (the blob nearest the left image's centre) is the tower's base.
2. Pick: the end point is positioned (`estim.jacnet.position`, LED on/off
   differencing in rendered images) at the block's visual target
   ``(u_axis_left, u_axis_right, mean v_top)`` raised by `hover_px`; the wrist is
   turned until the LED line's slope equals the slope of the block's edge A-B in
   both images (`_Task.align_wrist`: a secant iteration on the wrist's motor count,
   first in one image, then on both images' errors each divided by how fast that
   image's LED line turns with the wrist, i.e. in wrist terms; an edge within 30 deg
   of the image's vertical, which runs into the box's vertical edge, is left to the
   other image); the column goes down in 0.5 mm steps until the pad touches
   (`sim.workcell.blocks`), up 5 mm, the column is moved up and down a few steps to
   measure the LED line's vanishing point in each image (`_VanishingPoint`) and the
   wrist aligned again with each image's LED angle carried to the edge's middle
   (perspective: parallel lines at other places have other image slopes), the
   column goes down, the grasp is made, and the column goes up.
3. Place (`_Task.place`): the end point goes to the tower's visual target raised
   by `place_hover_px`; the wrist is turned roughly (one image); the column (only)
   is moved up and down over the tower (`_Task.sweep`) while the held block's blob
   and the tower's top block's blob (the hull of its top rows) are found in both
   images, down to the last height where the two blobs are still apart; this gives
   the LED line's vanishing points, and the wrist is aligned with the tower's top
   edge, the LED angle carried down to the edge. Then the held block's blob is
   centred over the tower's: in each image the image of the vertical through the
   tower's top block (`VerticalField`, learned from the measured grid: nodes whose
   motor counts differ only in the column) is followed up to the held blob's row,
   and the u difference there, in both images, is turned into motor counts by the
   network's Jacobian (a visual servo on the blobs, `centre_tol_px`); the column
   (vertical) goes down until the block touches the tower, and the block is
   released. (The cameras are pitched and their lenses bend lines, so "the same u
   in both images" is not a vertical line.)

Reported per placed block (truth): the horizontal offset of its centre from the
block below [mm] and the yaw difference modulo the top's symmetry
(`BlockSpec.yaw_symmetry_rad`: 90 deg, square tops) [deg]; the tower is complete
when every block stands on the one below (within half a block height of its place).
Also: feedback cycles per positioning, and the wall time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from estim.errors import EstimError, GeometryError
from estim.jacnet import GridSamples, JacobianNetwork, position
from estim.typing import FloatArray
from estim.validation import as_int
from sim.render import CameraView, render
from sim.workcell.block_vision import BlockBlob, find_blocks, wrap_line_angle
from sim.workcell.blocks import GRIPPER_URDF, BlockScene, BlockSpec
from sim.workcell.leds import LedDetection
from sim.workcell.cell import Workcell
from sim.workcell.measure import GridSpec, WorkcellPlant, measure_grid

__all__ = ["TableMap", "TowerNetwork", "TowerReport", "TowerRun", "build_tower", "measure_network", "run_towers"]

_S3 = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, 0.5, 0, 0.5]])  # (u_l, v_l, u_r, v_r) -> (u_l, u_r, mean v)
#: Fixed motor counts where the arm hides no block from either camera (column [m], shoulder, elbow [rad]).
PARK_Q = np.array([0.45, -1.9, 1.2])


#: Black image rows that must part the held block's blob from the tower's for the two to be told apart
#: (a row of anti-aliasing on each side and one of black).
_MIN_GAP_ROWS = 3
#: Column steps of the sweep over the tower [m] and how many go up: about 30 px of image height, over
#: which the track of the held block's blob and the turn of the LED line's image are fitted.
_SWEEP_STEP_M = 0.006
_SWEEP_STEPS = 8
#: Most blob-centring corrections over the tower, and the largest step of one [px] (the hover over the
#: tower's visual target leaves the held block within about 10 px of it).
_CENTRE_STEPS = 6
_CENTRE_MAX_STEP_PX = 20.0
#: Image angle beyond which an edge from the top vertex is not trusted for the wrist [rad].
_STEEP_EDGE_RAD = math.radians(60.0)
#: Wrist turn that measures how fast each image's LED line turns with the wrist [rad].
_WRIST_PROBE_RAD = 0.05


def yaw_difference_rad(a_rad: float, b_rad: float, spec: BlockSpec) -> float:
    """Yaw `a` - `b` of two blocks modulo the top's symmetry (`BlockSpec.yaw_symmetry_rad`), in [-half, half)."""
    p = spec.yaw_symmetry_rad
    return float((a_rad - b_rad + p / 2) % p - p / 2)


def _edge_length(blob: BlockBlob, k: int) -> float:
    """Length of the blob's edge k (see `_edge_middle`) [px]."""
    hull = blob.hull_uv_px
    a = int(np.argmin(hull[:, 1]))
    return float(np.linalg.norm(hull[(a - 1 if k == 0 else a + 1) % len(hull)] - hull[a]))


def _edge_middle(blob: BlockBlob, k: int) -> FloatArray:
    """The middle of the blob's edge k (`BlockBlob.edge_angles_rad`: A to the hull's vertex before, k = 0,
    or after, k = 1, the top vertex A) [px]."""
    hull = blob.hull_uv_px
    a = int(np.argmin(hull[:, 1]))
    return 0.5 * (hull[a] + hull[(a - 1 if k == 0 else a + 1) % len(hull)])


@dataclass(frozen=True, eq=False)
class _VanishingPoint:
    """Where the images of one horizontal direction meet (homogeneous, in coordinates centred at `origin`
    and divided by `scale`): the LED line seen at several column heights, a fixed wrist."""

    h: FloatArray
    origin: FloatArray
    scale: float

    @classmethod
    def fit(cls, uv_px: FloatArray, angle_rad: FloatArray) -> _VanishingPoint:
        m = uv_px.mean(axis=0)
        x = (uv_px - m) / 100.0
        s, c = np.sin(angle_rad), np.cos(angle_rad)
        lines = np.column_stack([s, -c, c * x[:, 1] - s * x[:, 0]])  # n . (p - x) = 0, n = (sin, -cos)
        return cls(np.linalg.svd(lines)[2][-1], m, 100.0)

    def angle_at(self, uv_px: FloatArray) -> float:
        """Image angle [rad] of the direction's line through `uv_px`."""
        x = (np.asarray(uv_px) - self.origin) / self.scale
        d = self.h[:2] - self.h[2] * x
        return float(wrap_line_angle(math.atan2(d[1], d[0])))


def _line_turn(vp: _VanishingPoint, from_uv: FloatArray, to_uv: FloatArray) -> float:
    """How much the image of a line of the vanishing point's direction turns from one point to another [rad]."""
    return float(wrap_line_angle(vp.angle_at(to_uv) - vp.angle_at(from_uv)))


@dataclass(frozen=True, eq=False)
class _Look:
    """The held block's blob and the tower's top block's blob (top rows), both images."""

    held: tuple[BlockBlob, BlockBlob]
    top: tuple[BlockBlob, BlockBlob]
    gap_rows: tuple[int, int]

    @property
    def apart(self) -> bool:
        return min(self.gap_rows) >= _MIN_GAP_ROWS


@dataclass(eq=False)
class _Sweep:
    """What the column sweep over the tower saw (`_Task.sweep`)."""

    looks: list[_Look]
    leds: list[list[LedDetection | None]]

    def vanishing_point(self, i: int) -> _VanishingPoint | None:
        d = [ds[i] for ds in self.leds if ds[i] is not None]
        if len(d) < 3:
            return None
        return _VanishingPoint.fit(np.array([x.uv_px for x in d]), np.array([x.angle_rad for x in d]))


def _quad(uv: FloatArray) -> FloatArray:
    u, v = uv[:, 0] / 640.0, uv[:, 1] / 480.0
    return np.column_stack([np.ones_like(u), u, v, u * u, u * v, v * v])


@dataclass(frozen=True, eq=False)
class TableMap:
    """Left-image point -> right-image point on the grid's lowest layer (quadratic fit, module docstring)."""

    coef: FloatArray  # (6, 2)
    rms_px: float

    @classmethod
    def fit(cls, uv_left: FloatArray, uv_right: FloatArray) -> TableMap:
        A = _quad(uv_left)
        coef, *_ = np.linalg.lstsq(A, uv_right, rcond=None)
        rms = float(np.sqrt(np.mean((A @ coef - uv_right) ** 2)))
        return cls(coef, rms)

    def __call__(self, uv_left: FloatArray) -> FloatArray:
        return _quad(np.atleast_2d(uv_left)) @ self.coef


def _cubic(uv: FloatArray) -> FloatArray:
    u, v = (uv[:, 0] - 320.0) / 320.0, (uv[:, 1] - 240.0) / 240.0
    return np.column_stack([u**i * v**j for i in range(4) for j in range(4 - i)])


@dataclass(frozen=True, eq=False)
class VerticalField:
    """Where one camera images a vertical line: its slope du/dv [-] over the image, a cubic in (u, v).

    Fitted (`fit`) to the measured grid: nodes whose motor counts differ only in the column lie on one
    vertical line (the column is the arm's vertical axis), so each such stack of nodes is the image of a
    vertical, and its consecutive nodes give the slope between them. The cameras look down and their lenses
    bend lines: a vertical's image is tilted, and curved, and a local measurement of its slope higher up
    (at the held block) does not carry down to the tower (measured: 0.02-0.07 too small); the fit over all
    stacks does (against the simulated cameras, rms 0.004 over the tower region).
    """

    coef: FloatArray  # (10,)
    rms: float

    @classmethod
    def fit(cls, node_uv_px: FloatArray, node_q: FloatArray) -> VerticalField:
        """From node image points (N, 2) [px] and their motor counts (N, 3) (column first)."""
        keys = np.round(node_q[:, 1:], 9)
        mids, slopes = [], []
        for key in np.unique(keys, axis=0):
            idx = np.where((keys == key).all(axis=1))[0]
            idx = idx[np.argsort(node_q[idx, 0])]
            for a, b in zip(idx[:-1], idx[1:]):
                d = node_uv_px[b] - node_uv_px[a]
                if abs(d[1]) > 1.0:
                    mids.append(0.5 * (node_uv_px[a] + node_uv_px[b]))
                    slopes.append(d[0] / d[1])
        if len(slopes) < 20:
            raise GeometryError(f"{len(slopes)} vertical node pairs measured: too few to fit the verticals' images")
        A = _cubic(np.array(mids))
        coef, *_ = np.linalg.lstsq(A, np.array(slopes), rcond=None)
        return cls(coef, float(np.sqrt(np.mean((A @ coef - np.array(slopes)) ** 2))))

    def slope(self, uv_px: FloatArray) -> float:
        return float((_cubic(np.atleast_2d(uv_px)) @ self.coef)[0])

    def u_at(self, uv_px: FloatArray, v_px: float, steps: int = 4) -> float:
        """u [px] at row `v_px` of the vertical's image through `uv_px` (midpoint-rule integration)."""
        u, v = float(uv_px[0]), float(uv_px[1])
        dv = (float(v_px) - v) / steps
        for _ in range(steps):
            um = u + 0.5 * dv * self.slope(np.array([u, v]))
            u += dv * self.slope(np.array([um, v + 0.5 * dv]))
            v += dv
        return u


@dataclass(frozen=True, eq=False)
class TowerNetwork:
    """The gripper arm's network (3 visual coordinates), its `TableMap` and each camera's `VerticalField`."""

    network: JacobianNetwork
    table_map: TableMap
    measure_s: float
    vertical: tuple[VerticalField, VerticalField]


def measure_network(seed: int = 0, grid: GridSpec | None = None) -> TowerNetwork:
    """Measure the gripper arm's grid once (block-free cell, analytic mode, 4 visual coordinates kept)."""
    t0 = time.perf_counter()
    grid = GridSpec() if grid is None else grid
    with Workcell(urdf_path=str(GRIPPER_URDF), n_visual=4) as cell:
        m = measure_grid(cell, grid, "analytic", rng=np.random.default_rng([seed, 40]), on_missing="drop",
                         progress=False)
    s4 = m.samples
    s3 = GridSamples(s4.node_c_px @ _S3.T, s4.node_q, s4.probe_c_px @ _S3.T, s4.probe_q, grid_index=s4.grid_index)
    net = JacobianNetwork.fit(s3, method="factor_graph")
    low = s4.grid_index[:, 2] == s4.grid_index[:, 2].min()
    tmap = TableMap.fit(s4.node_c_px[low, :2], s4.node_c_px[low, 2:])
    vertical = (VerticalField.fit(s4.node_c_px[:, :2], s4.node_q), VerticalField.fit(s4.node_c_px[:, 2:], s4.node_q))
    return TowerNetwork(net, tmap, time.perf_counter() - t0, vertical)


@dataclass(frozen=True, eq=False)
class TowerRun:
    """One tower (truth only in the scores).

    Attributes
    ----------
    seed : int
    completed : bool
    blocks : int
        Blocks in the scene (the tower's target height).
    offset_mm, yaw_deg : tuple of float
        Per placed block: horizontal offset from the block below [mm], yaw difference modulo 90 deg [deg].
    cycles : tuple of int
        Feedback corrections of every positioning made.
    wall_s : float
    failure : str
        "" or why the run stopped.
    snapshots : dict
        Camera images (left, right) at "pick", "midway" and "end" (uint8 (2, H, W, 3)), for figures.
    """

    seed: int
    completed: bool
    blocks: int
    offset_mm: tuple[float, ...]
    yaw_deg: tuple[float, ...]
    cycles: tuple[int, ...]
    wall_s: float
    failure: str = ""
    snapshots: dict = field(default_factory=dict, repr=False)

    def as_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "completed": self.completed, "blocks": self.blocks,
                "offset_mm": [round(v, 3) for v in self.offset_mm], "yaw_deg": [round(v, 3) for v in self.yaw_deg],
                "cycles": list(self.cycles),
                "mean_cycles": float(np.mean(self.cycles)) if self.cycles else None,
                "wall_s": round(self.wall_s, 2), "failure": self.failure}


class TaskFailed(EstimError):
    """The tower task could not go on (a block or the LEDs not seen, no contact, ...)."""


class _Eyes:
    """Block images: the workcell's cameras rendered without supersampling (blobs need no sub-pixel canvas)."""

    def __init__(self, cell: Workcell):
        self.cell = cell
        self.views = tuple(CameraView.for_camera(cam, near_m=0.02, far_m=5.0, supersample=1) for cam in cell.cameras)

    def full(self) -> np.ndarray:
        c = self.cell.client
        return np.stack([render(c, v, self.cell.lighting) for v in self.views])

    def window(self, i: int, bbox: tuple[int, int, int, int], margin: int) -> tuple[np.ndarray, tuple[int, int]]:
        w, h = self.cell.cameras[i].size_px
        u0, v0 = max(0, bbox[0] - margin), max(0, bbox[1] - margin)
        u1, v1 = min(w, bbox[2] + margin + 1), min(h, bbox[3] + margin + 1)
        return self.cell.render_window(self.views[i], (u0, v0, u1, v1)), (u0, v0)

    def blobs_near(self, i: int, bbox: tuple[int, int, int, int], margin: int = 60) -> tuple[BlockBlob, ...]:
        for m in (margin, 2 * margin, 4 * margin):
            img, off = self.window(i, bbox, m)
            found = find_blocks(img, offset_uv_px=off)
            if not any(b.cut and not self._at_image_edge(i, b) for b in found):
                return found
        return found

    def _at_image_edge(self, i: int, b: BlockBlob) -> bool:
        w, h = self.cell.cameras[i].size_px
        u0, v0, u1, v1 = b.bbox_px
        return u0 == 0 or v0 == 0 or u1 == w - 1 or v1 == h - 1


def _nearest(blobs: tuple[BlockBlob, ...], uv: FloatArray, exclude: BlockBlob | None = None) -> BlockBlob:
    cands = [b for b in blobs if exclude is None or np.linalg.norm(b.centre_uv_px - exclude.centre_uv_px) > 3.0]
    if not cands:
        raise TaskFailed("no block blob where one was expected")
    return min(cands, key=lambda b: float(np.linalg.norm(b.centre_uv_px - uv)))


def _union_bbox(*boxes: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    b = np.array(boxes)
    return int(b[:, 0].min()), int(b[:, 1].min()), int(b[:, 2].max()), int(b[:, 3].max())


class _Task:
    def __init__(self, tn: TowerNetwork, n_blocks: int, seed: int, spec: BlockSpec | None, recorder: Any = None):
        self.tn = tn
        self.net = tn.network
        self.rng = np.random.default_rng([seed, 41])
        self.cell = Workcell(urdf_path=str(GRIPPER_URDF), n_visual=3)
        self.scene = BlockScene(self.cell, n_blocks, np.random.default_rng([seed, 42]), spec)
        self.eyes = _Eyes(self.cell)
        self.plant = WorkcellPlant(self.cell, "rendered", self.rng)
        self.cycles: list[int] = []
        self.aligned_failures = 0
        self.recorder = recorder
        self.step = 0
        self._motor_tree: tuple | None = None

    def close(self) -> None:
        self.cell.close()

    # --------------------------------------------------------------- motion (motor counts only)
    def move(self, q: FloatArray) -> None:
        self.cell.move(q, self.rng)
        self.scene.follow()

    def measure(self, q: FloatArray) -> FloatArray:
        c = self.plant(q)
        self.scene.follow()
        return c

    def goto(self, target_c: FloatArray, tol_px: float = 1.0, max_cycles: int = 6) -> tuple[FloatArray, FloatArray]:
        """Position the end point at `target_c`; if the LEDs merge in a camera (their line pointing at it),
        turn the wrist (the end point stays: it is on the wrist axis) and try again."""
        yaws = [self.cell.gripper_yaw_rad] + [math.pi / 2 + d for d in (0.0, 0.5, -0.5)]
        for yaw in yaws:
            self.cell.gripper_yaw_rad = yaw
            r = position(self.net, target_c, self.measure, tol_px=tol_px, max_cycles=max_cycles)
            if "not_visible" not in r.flags:
                self.cycles.append(r.cycles)
                self._log("goto", target_c)
                return np.array(r.q), np.array(r.c_px)
        raise TaskFailed(f"LEDs not seen while positioning ({self.plant.last_reason})")

    def park(self) -> None:
        self.move(PARK_Q)

    # --------------------------------------------------------------- vision
    def align_wrist(self, q: FloatArray, blobs: tuple[BlockBlob, BlockBlob], turn: Any = None,
                    tol_deg: float = 0.15) -> float:
        """Turn the wrist until the LED line's image slope equals the slope of the block's edge A-B in both images.

        First in one image (`rough_align`); then (`_fine_align`) on both images' mean error in wrist terms,
        in each image the edge of the two from A that needs the smaller turn (the top is square: either is
        an alignment). `turn(i, detection, k)` [rad] may add a perspective correction to image i's LED
        angle for edge k (`place`, `led_turn`). Returns the wrist's gripper yaw; raises `TaskFailed` where
        no image sees the LED line.
        """
        turn = (lambda i, d, k: 0.0) if turn is None else turn
        if not self.rough_align(q, blobs):
            raise TaskFailed("the LED line could not be aligned with the block's edge in either image")
        if not self._fine_align(q, blobs, turn, tol_deg):
            return self.cell.gripper_yaw_rad
        self._log("align", None)
        return self.cell.gripper_yaw_rad

    def _fine_align(self, q: FloatArray, blobs: tuple[BlockBlob, BlockBlob], turn: Any, tol_deg: float) -> bool:
        """The wrist servo on both images (`align_wrist`): each image's angle error divided by how fast its
        LED line turns with the wrist (measured by a small turn), so that an image seeing the line nearly
        end-on (it turns fast) and one seeing it across (slowly) speak in wrist terms, and the two averaged
        with inverse-variance weights (a longer edge, and a faster-turning image, weigh more).
        In each image the edge from A that needs the smaller wrist turn. Leaves the wrist at the best angle
        tried; returns whether it is aligned (within 2 deg)."""
        w0 = self.cell.gripper_yaw_rad
        seen0 = self.leds_seen()
        self.cell.gripper_yaw_rad = w0 + _WRIST_PROBE_RAD
        self.measure(q)
        seen1 = self.leds_seen()
        self.cell.gripper_yaw_rad = w0
        gains: list[float | None] = [None, None]
        for i in (0, 1):
            if seen0[i] is not None and seen1[i] is not None:
                g = float(wrap_line_angle(seen1[i].angle_rad - seen0[i].angle_rad)) / _WRIST_PROBE_RAD
                gains[i] = g if abs(g) > 0.1 else None
        ks = [0, 0]
        for i in (0, 1):
            if gains[i] is not None:
                d = [float(wrap_line_angle(seen0[i].angle_rad + turn(i, seen0[i], k) - e)) / gains[i]
                     for k, e in enumerate(blobs[i].edge_angles_rad)]
                ks[i] = int(np.argmin(np.abs(d)))
        used = [i for i in (0, 1) if gains[i] is not None]
        # a steep edge from A (within 30 deg of the image's vertical) runs into the box's vertical edge
        # below it (measured: errors of 10-35 deg there): where the other image's edge is not steep, that
        # image decides alone
        flat = [i for i in used if abs(blobs[i].edge_angles_rad[ks[i]]) < _STEEP_EDGE_RAD]
        used = flat or used
        if not used:
            return False
        edges = [float(blobs[i].edge_angles_rad[ks[i]]) for i in (0, 1)]
        # inverse-variance weights: an edge L px long in a binary image has its angle to about 1 / L [rad],
        # which is 1 / (L |g|) of wrist turn where that image's LED line turns g times as fast as the wrist
        weight = [(_edge_length(blobs[i], ks[i]) * gains[i]) ** 2 if i in used else 0.0 for i in (0, 1)]

        def error() -> float | None:
            es = [(weight[i], float(wrap_line_angle(d.angle_rad + turn(i, d, ks[i]) - edges[i])) / gains[i])
                  for i, d in enumerate(self.leds_seen()) if d is not None and i in used]
            return sum(w * e for w, e in es) / sum(w for w, _ in es) if es else None

        return self.servo_wrist(q, error, tol_rad=math.radians(tol_deg)) <= math.radians(2.0)

    def try_align(self, q: FloatArray, blobs: tuple[BlockBlob, BlockBlob], turn: Any = None) -> bool:
        """`align_wrist`, or, where no image shows the LED line near the edge's slope, the wrist as it was
        (the block is then placed with that yaw error, which the report shows)."""
        yaw = self.cell.gripper_yaw_rad
        try:
            self.align_wrist(q, blobs, turn)
            return True
        except TaskFailed:
            self.cell.gripper_yaw_rad = yaw
            self.aligned_failures += 1
            return False

    # --------------------------------------------------------------- place (pixels, motor counts)
    def look_pair(self, tower: tuple[BlockBlob, BlockBlob], block_rows: list[int], held_uv: FloatArray) -> _Look:
        """Render windows round the tower and the held block in both images; find both blobs."""
        held, top, gaps = [], [], []
        for i in (0, 1):
            g = held_uv[i]
            box = _union_bbox(tower[i].bbox_px, (int(g[0]) - 20, int(g[1]) - 20, int(g[0]) + 20, int(g[1]) + 20))
            for margin in (30, 60, 120):
                img, off = self.eyes.window(i, box, margin)
                found = find_blocks(img, offset_uv_px=off)
                if not any(b.cut and not self.eyes._at_image_edge(i, b) for b in found):
                    break
            # the tower's blob: the one standing on the tower's foot (its bottom row does not change)
            t = min(found, key=lambda b: abs(b.bbox_px[3] - tower[i].bbox_px[3])
                    + abs(b.centre_uv_px[0] - tower[i].centre_uv_px[0]))
            others = [b for b in found if b is not t and np.linalg.norm(b.centre_uv_px - g) < 40.0]
            h = min(others, key=lambda b: float(np.linalg.norm(b.centre_uv_px - g))) if others else t
            if h is t:  # one blob: the held block's image touches the tower's
                held.append(h)
                top.append(t)
                gaps.append(-1)
                continue
            tops = find_blocks(img, offset_uv_px=off, top_rows=block_rows[i])
            tt = min(tops, key=lambda b: abs(b.bbox_px[1] - t.bbox_px[1]) + abs(b.centre_uv_px[0] - t.centre_uv_px[0]))
            held.append(h)
            top.append(tt)
            gaps.append(t.bbox_px[1] - h.bbox_px[3] - 1)
        return _Look((held[0], held[1]), (top[0], top[1]), (gaps[0], gaps[1]))

    def held_guess(self, fallback: FloatArray) -> FloatArray:
        """Where the held block's blob should be in each image (2, 2) [px]: at its offset from the LEDs as
        last seen (the block hangs from the wrist), else `fallback`."""
        g = np.array(fallback, dtype=np.float64)
        for i, d in enumerate(self.leds_seen()):
            if d is not None:
                g[i] = d.uv_px + self._held_off[i]
        return g

    def note_held(self, look: _Look) -> None:
        """Keep the held blob's offset from the LEDs (it changes slowly, with perspective; a jump of more than
        5 px is a blob taken for another, and is not kept)."""
        for i, d in enumerate(self.leds_seen()):
            if d is not None and look.gap_rows[i] >= 0:
                off = look.held[i].centre_uv_px - d.uv_px
                if self._held_first[i] or np.linalg.norm(off - self._held_off[i]) < 5.0:
                    self._held_off[i] = off
                    self._held_first[i] = False

    def leds_seen(self) -> list[LedDetection | None]:
        """The last observation's LED detection per camera, None where that camera did not see both LEDs."""
        obs = self.plant.last_observation
        if obs is None:
            return [None, None]
        return [d if d.visible else None for d in obs.detections]

    def sweep(self, q: FloatArray, tower: tuple[BlockBlob, BlockBlob], block_rows: list[int],
              held_uv: FloatArray) -> tuple[FloatArray, _Sweep]:
        """Move the column (only) up and down over the tower at a fixed wrist; returns the lowest motor counts
        where the held block's blob is still apart from the tower's in both images, and what was seen."""
        looks: list[_Look] = []
        leds: list[list[LedDetection | None]] = []

        def at(qq: FloatArray) -> _Look:
            self.measure(qq)  # the move, and the LEDs
            look = self.look_pair(tower, block_rows, self.held_guess(held_uv))
            self.note_held(look)
            held_uv[:] = [b.centre_uv_px for b in look.held]
            return look

        qq = q.copy()
        look = at(qq)
        for _ in range(2 * _SWEEP_STEPS):  # the held block's image must be clear of the tower's to start
            if look.apart:
                break
            qq[0] += _SWEEP_STEP_M
            look = at(qq)
        else:
            raise TaskFailed("the held block's blob does not come apart from the tower's")
        q_start = qq.copy()
        looks.append(look)
        leds.append(self.leds_seen())
        for _ in range(_SWEEP_STEPS):  # up ...
            qq[0] += _SWEEP_STEP_M
            looks.append(at(qq))
            leds.append(self.leds_seen())
        q_low = q_start.copy()
        qq = q_start.copy()
        held_uv[:] = [b.centre_uv_px for b in looks[0].held]
        for _ in range(4 * _SWEEP_STEPS):  # ... and down until the two blobs are about to touch
            qq[0] -= _SWEEP_STEP_M
            look = at(qq)
            if not look.apart:
                break
            looks.append(look)
            leds.append(self.leds_seen())
            q_low = qq.copy()
        self.move(q_low)
        return q_low, _Sweep(looks, leds)

    def led_turn(self, q: FloatArray, blobs: tuple[BlockBlob, BlockBlob]) -> Any:
        """The column (only) up `_SWEEP_STEPS` steps and back: the LED line's vanishing point in each image,
        and from it ``turn(i, detection, k)``: how much the LED line's image turns from where it is to the
        middle of the block's edge k in image i [rad] (for `align_wrist`)."""
        leds = []
        qq = q.copy()
        for _ in range(_SWEEP_STEPS // 2 + 1):
            self.measure(qq)
            leds.append(self.leds_seen())
            qq[0] += _SWEEP_STEP_M
        self.move(q)
        vps = [_Sweep([], leds).vanishing_point(i) for i in (0, 1)]

        def turn(i: int, d: LedDetection, k: int) -> float:
            return 0.0 if vps[i] is None else _line_turn(vps[i], d.uv_px, _edge_middle(blobs[i], k))

        return turn

    def servo_wrist(self, q: FloatArray, error: Any, tol_rad: float = math.radians(0.15),
                    max_steps: int = 12) -> float:
        """Secant iteration on the wrist until ``error()`` [rad] (None where unmeasurable) is 0.

        Leaves the wrist at the best angle tried; returns its |error| [rad] (inf where none was measurable)."""
        cell = self.cell
        w0 = cell.gripper_yaw_rad
        self.measure(q)
        e0 = error()
        if e0 is None:
            return math.inf
        if abs(e0) < tol_rad:
            return abs(e0)
        w1 = w0 - math.copysign(min(0.1, abs(e0)), e0)
        best = (abs(e0), w0)
        for _ in range(max_steps):
            for _ in range(4):
                cell.gripper_yaw_rad = w1
                self.measure(q)
                e1 = error()
                if e1 is not None:
                    break
                w1 = 0.5 * (w0 + w1)  # not measurable there: back off towards the last good angle
            else:
                break
            best = min(best, (abs(e1), w1))
            if abs(e1) < tol_rad:
                return abs(e1)
            slope = (e1 - e0) / (w1 - w0) if w1 != w0 else 1.0
            if not math.isfinite(slope) or abs(slope) < 0.05:
                slope = 1.0
            w0, e0, w1 = w1, e1, w1 + float(np.clip(-e1 / slope, -0.6, 0.6))
        cell.gripper_yaw_rad = best[1]
        self.measure(q)
        return best[0]

    def place(self, tower: tuple[BlockBlob, BlockBlob], block_rows: list[int], hover_px: float,
              centre_tol_px: float, touch: Any) -> None:
        """Put the held block on the tower (module docstring, step 3) and release it."""
        q, _ = self.goto(_visual(tower, hover_px))
        # 1. turn the wrist: the LED line parallel to the tower's top edge in one image
        self.rough_align(q, tower)
        # 2. the column up and down: the lowest height where the held block's blob is apart from the
        #    tower's, and how the LED line's image turns with height (perspective)
        self._held_off = np.array([[0.0, 15.0], [0.0, 15.0]])  # the block hangs below the LEDs
        self._held_first = [True, True]
        held_uv = self.held_guess(np.stack([b.centre_uv_px for b in tower]) - np.array([0.0, 30.0]))
        q, sw = self.sweep(q, tower, block_rows, held_uv)
        # 3. the wrist again, each image's LED line carried down to the tower's top face: it turns towards the
        #    vanishing point of its direction, which the sweep measured
        top = sw.looks[-1].top
        vps = [sw.vanishing_point(i) for i in (0, 1)]

        def turn(i: int, d: LedDetection, k: int) -> float:  # from the LEDs to the middle of edge k
            return 0.0 if vps[i] is None else _line_turn(vps[i], d.uv_px, _edge_middle(top[i], k))

        self.try_align(q, top, turn)
        # 4. centre the held block's blob on the image of the tower's vertical (`VerticalField`) in both
        #    images: a visual servo on the blobs, each correction turned into motor counts by the network's
        #    Jacobian; the column is not moved, so the held block stays above where it is centred
        field = self.tn.vertical
        held_uv = np.stack([b.centre_uv_px for b in sw.looks[-1].held])
        corrections = 0
        q = q.copy()
        for _ in range(_CENTRE_STEPS + 4):
            self.measure(q)
            look = self.look_pair(tower, block_rows, self.held_guess(held_uv))
            if not look.apart:  # the arm's repeatability brought it too near: up a little
                q[0] += 0.5 * _SWEEP_STEP_M
                continue
            held_uv = np.stack([b.centre_uv_px for b in look.held])
            du = np.array([field[i].u_at(look.top[i].centre_uv_px, held_uv[i][1]) - held_uv[i][0] for i in (0, 1)])
            self._log("centre", None)
            if np.abs(du).max() < centre_tol_px or corrections == _CENTRE_STEPS:
                break
            # a step no larger than the hover leaves (a blob taken for another would throw the arm)
            du = np.clip(du, -_CENTRE_MAX_STEP_PX, _CENTRE_MAX_STEP_PX)
            q_next = q + self.jacobian_at(q) @ np.array([du[0], du[1], 0.0])
            try:
                self.cell.command(q_next)
            except GeometryError:
                break
            q = q_next
            corrections += 1
        self.cycles.append(corrections)
        # 5. down by the column until the blocks touch, and let go
        q = self.descend_until(q, touch)
        self.scene.release()
        q[0] += 0.1
        self.move(q)

    def jacobian_at(self, q: FloatArray) -> FloatArray:
        """The network's dq/dc (3, 3) at the node nearest to motor counts `q` (each axis scaled by its spread)."""
        if self._motor_tree is None:
            scale = self.net.node_q.std(axis=0)
            self._motor_tree = (cKDTree(self.net.node_q / scale), scale)
        tree, scale = self._motor_tree
        _, i = tree.query(np.asarray(q) / scale)
        return np.asarray(self.net.node_J[int(i)])

    def rough_align(self, q: FloatArray, tower: tuple[BlockBlob, BlockBlob]) -> bool:
        """Wrist servo, LED line against the tower's top edge in one image (the one where the LEDs lie farther
        apart, the other where they do not show), no perspective correction: the start for `place`."""
        self.measure(q)
        seen = self.leds_seen()
        order = sorted((i for i in (0, 1) if seen[i] is not None),
                       key=lambda i: -float(np.linalg.norm(np.diff(seen[i].spots_uv_px, axis=0))))
        order += [i for i in (0, 1) if i not in order]
        edges: list[float | None] = [None, None]

        def error() -> float | None:
            s = self.leds_seen()
            for i in order:
                if s[i] is not None:
                    if edges[i] is None:
                        edges[i] = tower[i].edge_nearest(float(s[i].angle_rad))
                    return float(wrap_line_angle(s[i].angle_rad - edges[i]))
            return None

        return self.servo_wrist(q, error, tol_rad=math.radians(1.0)) < math.radians(10.0)

    def descend_until(self, q: FloatArray, touching: Any, max_m: float = 0.3, step_m: float = 0.0005) -> FloatArray:
        """Lower the column `step_m` at a time until `touching()`; returns the motor counts reached."""
        q = q.copy()
        for _ in range(int(max_m / step_m)):
            if touching():
                return q
            q[0] -= step_m
            if q[0] < self.cell.geometry.column_limits_m[0]:
                break
            self.move(q)
        raise TaskFailed("no contact while going down")

    def _log(self, what: str, target: FloatArray | None) -> None:
        if self.recorder is not None:
            self.recorder(self, what, target)
            self.step += 1


def _pair_blobs(tn: TowerNetwork, left: tuple[BlockBlob, ...], right: tuple[BlockBlob, ...]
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


def _visual(blobs: tuple[BlockBlob, BlockBlob], raise_px: float) -> FloatArray:
    """The visual target (u_axis_l, u_axis_r, mean v_top - raise_px) of a block's blobs [px]."""
    return np.array([blobs[0].centre_uv_px[0], blobs[1].centre_uv_px[0],
                     0.5 * (blobs[0].top_v_px + blobs[1].top_v_px) - raise_px])


def build_tower(
    n_blocks: int = 4,
    seed: int = 0,
    *,
    network: TowerNetwork | None = None,
    spec: BlockSpec | None = None,
    hover_px: float = 30.0,
    place_hover_px: float = 40.0,
    centre_tol_px: float = 0.5,
    recorder: Any = None,
    keep_snapshots: bool = False,
) -> TowerRun:
    """Build one tower of `n_blocks` blocks (module docstring); never raises for a failed task (see ``failure``).

    Parameters
    ----------
    n_blocks : int
        Blocks in the scene, all stacked (2..8).
    seed : int
        The scene (positions, yaws) and the noise.
    network : TowerNetwork, optional
        Default: `measure_network` (about 10 s; pass one to reuse it over runs).
    hover_px, place_hover_px : float
        How far above the block's / tower's top the end point first goes [px, image v].
    centre_tol_px : float
        Centring tolerance of the held block over the tower [px].
    recorder : callable, optional
        ``recorder(task, what, target_c)`` after each step (the Rerun logger).
    keep_snapshots : bool
        Keep both camera images at the first pick, midway and the end.
    """
    n_blocks = as_int(n_blocks, "n_blocks", min=2, max=8)
    seed = as_int(seed, "seed", min=0)
    t0 = time.perf_counter()
    tn = measure_network() if network is None else network
    task = _Task(tn, n_blocks, seed, spec, recorder)
    offsets: list[float] = []
    yaws: list[float] = []
    snaps: dict[str, np.ndarray] = {}
    failure = ""
    tower_ids: list[int] = []
    stage = "first images"
    try:
        task.park()
        images = task.eyes.full()
        pairs = _pair_blobs(tn, find_blocks(images[0]), find_blocks(images[1]))
        if len(pairs) < n_blocks:
            raise TaskFailed(f"found {len(pairs)} of {n_blocks} blocks in both images")
        centre = np.array([319.5, 239.5])
        base = min(pairs, key=lambda p: float(np.linalg.norm(p[0].centre_uv_px - centre)))
        tower = base
        tower_ids = [_block_under(task, base)]  # scoring only
        # a block's height in each image [rows]: the top block of the tower is the blob's top that many rows
        block_rows = [base[i].bbox_px[3] - base[i].bbox_px[1] + 1 for i in (0, 1)]
        rest = [p for p in pairs if p is not base]
        rest.sort(key=lambda p: float(np.linalg.norm(p[0].centre_uv_px - base[0].centre_uv_px)))
        task._log("scene", None)
        for k, block in enumerate(rest[: n_blocks - 1]):
            if keep_snapshots and k == 0:
                snaps["pick"] = images
            # ---- pick
            stage = "pick"
            task.cell.gripper_yaw_rad = math.pi / 2
            q, _ = task.goto(_visual(block, hover_px))
            task.try_align(q, block)
            touching = lambda: task.scene.touching() is not None  # noqa: E731
            q = task.descend_until(q, touching)
            # align again just above the block (the LED line 2 cm over its edge: little perspective between them)
            q[0] += 0.005
            task.try_align(q, block, task.led_turn(q, block))
            q = task.descend_until(q, touching)
            held = task.scene.grasp()
            if held is None:
                raise TaskFailed("the pad touched nothing it could hold")
            q[0] += 0.2  # lift (motor counts)
            task.move(q)
            # ---- place
            stage = "place"
            touch = lambda: task.scene.gap_between_m(held, tower_ids[-1]) <= 0.0015  # noqa: E731
            task.place(tower, block_rows, place_hover_px, centre_tol_px, touch)
            # ---- score (truth)
            poses = task.scene.block_poses()
            ids = task.scene.block_ids
            below, placed = poses[ids.index(tower_ids[-1])], poses[ids.index(held)]
            offsets.append(1e3 * float(np.linalg.norm(placed[:2] - below[:2])))
            yaws.append(abs(math.degrees(yaw_difference_rad(placed[3], below[3], task.scene.spec))))
            tower_ids.append(held)
            # ---- the new tower, seen with the arm parked
            stage = "seeing the tower"
            task.park()
            imgs = [task.eyes.window(i, _union_bbox(tower[i].bbox_px), 120) for i in (0, 1)]
            new = [_nearest(find_blocks(img, offset_uv_px=off, top_rows=block_rows[i]), tower[i].centre_uv_px)
                   for i, (img, off) in enumerate(imgs)]
            tower = (new[0], new[1])
            task._log("placed", None)
            if keep_snapshots and k == (n_blocks - 1) // 2 - 1 + (n_blocks - 1) % 2:
                snaps["midway"] = task.eyes.full()
        if keep_snapshots:
            snaps["end"] = task.eyes.full()
    except (TaskFailed, GeometryError) as exc:
        failure = f"block {len(offsets) + 2}, {stage}: {exc}"

    finally:
        standing = _tower_standing(task, tower_ids)
        task.close()
    completed = not failure and len(offsets) == n_blocks - 1 and standing
    if not failure and not standing:
        failure = "the tower did not stand"
    return TowerRun(seed, bool(completed), n_blocks, tuple(offsets), tuple(yaws), tuple(task.cycles),
                    time.perf_counter() - t0, failure, snaps)


def _block_under(task: _Task, blobs: tuple[BlockBlob, BlockBlob]) -> int:
    """Which simulated block a blob pair shows (for scoring only): the one whose projection is nearest."""
    poses = task.scene.block_poses()
    cam = task.cell.cameras[0]
    top = poses[:, :3] + np.array([0.0, 0.0, 0.5 * task.scene.spec.height_m])
    uv = cam.project(top)
    return task.scene.block_ids[int(np.argmin(np.linalg.norm(uv - blobs[0].centre_uv_px, axis=1)))]


def _tower_standing(task: _Task, ids: list[int]) -> bool:
    if task.cell.closed or not ids:
        return False
    poses = task.scene.block_poses()
    h = task.scene.spec.height_m
    for k, b in enumerate(ids):
        z = poses[task.scene.block_ids.index(b), 2]
        if abs(z - (k + 0.5) * h) > 0.5 * h:
            return False
    return True


@dataclass(frozen=True, eq=False)
class TowerReport:
    """Several seeded towers: the JSON of ``estim jacnet tower``."""

    runs: tuple[TowerRun, ...]
    measure_s: float
    wall_s: float

    @property
    def completion_rate(self) -> float:
        return float(np.mean([r.completed for r in self.runs]))

    def as_dict(self) -> dict[str, Any]:
        offs = [v for r in self.runs for v in r.offset_mm]
        yaws = [v for r in self.runs for v in r.yaw_deg]
        cyc = [v for r in self.runs for v in r.cycles]
        return {"runs": [r.as_dict() for r in self.runs], "completion_rate": self.completion_rate,
                "mean_offset_mm": float(np.mean(offs)) if offs else None,
                "max_offset_mm": float(np.max(offs)) if offs else None,
                "mean_yaw_deg": float(np.mean(yaws)) if yaws else None,
                "max_yaw_deg": float(np.max(yaws)) if yaws else None,
                "mean_cycles_per_positioning": float(np.mean(cyc)) if cyc else None,
                "n_positionings": len(cyc), "network_measure_s": round(self.measure_s, 2),
                "wall_s": round(self.wall_s, 2)}

    def table(self) -> str:
        d = self.as_dict()
        lines = ["Tower of blocks from vision alone (Valencia 1996, section 5)",
                 f"{'seed':>5} {'done':>5} {'offset per placed block [mm]':>32} {'yaw [deg]':>22}  failure"]
        for r in self.runs:
            lines.append(f"{r.seed:>5} {'yes' if r.completed else 'no':>5} "
                         f"{' '.join(f'{v:5.1f}' for v in r.offset_mm):>32} "
                         f"{' '.join(f'{v:4.1f}' for v in r.yaw_deg):>22}  {r.failure}")

        def f(x: float | None, spec: str) -> str:
            return "-" if x is None else format(x, spec)

        lines.append(f"towers completed: {100 * d['completion_rate']:.0f} % of {len(self.runs)}; mean offset "
                     f"{f(d['mean_offset_mm'], '.2f')} mm (max {f(d['max_offset_mm'], '.1f')}), mean yaw error "
                     f"{f(d['mean_yaw_deg'], '.2f')} deg (max {f(d['max_yaw_deg'], '.1f')}); "
                     f"{f(d['mean_cycles_per_positioning'], '.2f')} feedback cycles per positioning "
                     f"({d['n_positionings']}); wall {d['wall_s']:.0f} s (network measured in {d['network_measure_s']:.0f} s)")
        return "\n".join(lines)


def run_towers(n_blocks: int = 4, runs: int = 5, seed: int = 0, *, recorder_factory: Any = None,
               progress: bool = False) -> TowerReport:
    """`runs` towers with seeds ``seed, seed + 1, ...``, one measured network for all (`measure_network`).

    `recorder_factory(run_index)` may give each run a recorder (see `build_tower`).
    """
    runs = as_int(runs, "runs", min=1, max=1000)
    seed = as_int(seed, "seed", min=0)
    t0 = time.perf_counter()
    tn = measure_network(seed)
    out = []
    for k in range(runs):
        rec = recorder_factory(k) if recorder_factory is not None else None
        out.append(build_tower(n_blocks, seed + k, network=tn, recorder=rec))
        if progress:
            print(f"tower {k + 1}/{runs}: {'complete' if out[-1].completed else 'failed: ' + out[-1].failure}",
                  flush=True)
    return TowerReport(tuple(out), tn.measure_s, time.perf_counter() - t0)
