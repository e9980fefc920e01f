"""The tower of blocks built from vision alone (Valencia 1996, section 5, Figs 4-6; `docs/sources.md`).

Only pixels and motor counts go in. The arm (`sim/assets/rt100/rt100_gripper.urdf`)
carries its two LEDs across the wrist axis, so the end point does not move when
the wrist turns. Its network of Jacobians is measured once in a block-free cell
(`measure_network`: the paper's 5 x 17 x 8 grid, analytic LED detection, fitted
by the factor graph); the same measurement, kept per camera, gives a map from a
point's left-image position to its right-image position on the grid's lowest
layer (`TableMap`: a quadratic fit through the lowest nodes' image pairs), which
pairs each block's blobs in the two images. No Cartesian coordinate of a block,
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
   both images (`align_wrist`: a secant iteration on the wrist's motor count,
   the edge in the left image the one nearest horizontal, in the right the one
   nearest the LED line once the left matches); the column goes down in 1 mm
   steps until the pad touches (`sim.workcell.blocks`), the grasp is made, and
   the column goes up.
3. Place: the end point goes to the tower's visual target raised by
   `place_hover_px`, the wrist is aligned with the tower's top edge, and the held
   block's blob is centred over the tower's blob in both images (the difference of
   the axes' u added to the end point's visual target, positioned again) until
   they agree within `centre_tol_px`; the column goes down until the block
   touches the tower, and the block is released.

Reported per placed block (truth): the horizontal offset of its centre from the
block below [mm] and the yaw difference modulo 90 deg (square tops) [deg]; the
tower is complete when every block stands on the one below (within half a block
height of its place). Also: feedback cycles per positioning, and the wall time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estim.errors import EstimError, GeometryError, InvalidInputError
from estim.jacnet import GridSamples, JacobianNetwork, position
from estim.typing import FloatArray
from estim.validation import as_int
from sim.render import CameraView, render
from sim.workcell.block_vision import BlockBlob, find_blocks, wrap_line_angle
from sim.workcell.blocks import GRIPPER_URDF, BlockScene, BlockSpec
from sim.workcell.cell import Workcell
from sim.workcell.measure import GridSpec, WorkcellPlant, measure_grid

__all__ = ["TableMap", "TowerNetwork", "TowerReport", "TowerRun", "build_tower", "measure_network", "run_towers"]

_S3 = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, 0.5, 0, 0.5]])  # (u_l, v_l, u_r, v_r) -> (u_l, u_r, mean v)
#: Gain on the first-order drift correction of the descent onto the tower. Measured (seeds 6 and 11,
#: 5 placements): gain 0 left 3.1-16 mm offsets, gain 1 2.4-9.2 mm, gain 2 1.1-7.0 mm: the linear
#: model of the drift under-corrects by about half (the blob centres are not the blocks' centres).
_DRIFT_GAIN = 2.0
#: Fixed motor counts where the arm hides no block from either camera (column [m], shoulder, elbow [rad]).
PARK_Q = np.array([0.45, -1.9, 1.2])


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


@dataclass(frozen=True, eq=False)
class TowerNetwork:
    """The gripper arm's network (3 visual coordinates) and its `TableMap`."""

    network: JacobianNetwork
    table_map: TableMap
    measure_s: float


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
    return TowerNetwork(net, tmap, time.perf_counter() - t0)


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
        c = self.cell._client()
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

    def measure_seen(self, q: FloatArray) -> FloatArray:
        """`measure`, turning the wrist (end point on its axis: it stays) if the LEDs merge in a camera."""
        for yaw in (self.cell.gripper_yaw_rad, math.pi / 2, math.pi / 2 + 0.5, math.pi / 2 - 0.5):
            self.cell.gripper_yaw_rad = yaw
            c = self.measure(q)
            if np.isfinite(c).all():
                return c
        raise TaskFailed(f"LEDs not seen ({self.plant.last_reason})")

    def park(self) -> None:
        self.move(PARK_Q)

    # --------------------------------------------------------------- vision
    def led_angles(self) -> FloatArray:
        obs = self.plant.last_observation
        if obs is None or not obs.visible:
            raise TaskFailed(f"LED line not seen ({self.plant.last_reason}; wrist yaw "
                             f"{math.degrees(self.cell.gripper_yaw_rad):.1f} deg)")
        return np.asarray(obs.angle_rad)

    def align_wrist(self, q: FloatArray, edges: tuple[BlockBlob, BlockBlob], tol_deg: float = 0.15) -> float:
        """Turn the wrist until the LED line's image slope equals the blob's edge A-B slope in both images.

        The left image's edge is first the one nearest the LED line as it is (the smaller turn); if the
        LEDs merge in a camera on the way (the line pointing at it), the other edge of the square top.
        """
        self.measure(q)
        if self.plant.last_observation is None or not self.plant.last_observation.visible:
            self.cell.gripper_yaw_rad = math.pi / 2  # the LEDs merged at the current wrist angle
            self.measure(q)
        start_yaw = self.cell.gripper_yaw_rad
        led0 = self.led_angles()
        first = edges[0].edge_nearest(float(led0[0]))
        other = float(edges[0].edge_angles_rad[1] if first == edges[0].edge_angles_rad[0]
                      else edges[0].edge_angles_rad[0])
        for edge_left, yaw0 in ((first, start_yaw), (other, start_yaw), (first, math.pi / 2 + 0.5),
                                (other, math.pi / 2 - 0.5)):
            self.cell.gripper_yaw_rad = yaw0
            try:
                yaw = self._servo_wrist(q, edge_left, edges[1], tol_deg)
                self._log("align", None)
                return yaw
            except TaskFailed:
                continue
        raise TaskFailed("the LED line could not be aligned with the block's edge in both images")

    def try_align(self, q: FloatArray, edges: tuple[BlockBlob, BlockBlob]) -> bool:
        """`align_wrist`, or, where no wrist angle shows the LED line to both cameras near the edge's slope,
        the wrist as it was (the block is then placed with that yaw error, which the report shows)."""
        yaw = self.cell.gripper_yaw_rad
        try:
            self.align_wrist(q, edges)
            return True
        except TaskFailed:
            self.cell.gripper_yaw_rad = yaw
            self.aligned_failures += 1
            return False

    def _servo_wrist(self, q: FloatArray, edge_left: float, right: BlockBlob, tol_deg: float) -> float:
        cell = self.cell
        edge_right: list[float] = []

        def error(w: float, both: bool) -> float:
            cell.gripper_yaw_rad = w
            self.measure(q)
            led = self.led_angles()
            e_l = float(wrap_line_angle(led[0] - edge_left))
            if not both:
                return e_l
            if not edge_right:
                edge_right.append(right.edge_nearest(float(led[1])))
            e_r = float(wrap_line_angle(led[1] - edge_right[0]))
            last[:] = [e_l, e_r]
            return 0.5 * (e_l + e_r)

        last: list[float] = []
        left_only = None
        for both in (False, True):
            if both:
                left_only = cell.gripper_yaw_rad
            w0 = cell.gripper_yaw_rad
            try:
                e0 = error(w0, both)
            except TaskFailed:
                if both:  # the aligned LED line points at the right camera: the left image alone decides
                    cell.gripper_yaw_rad = left_only
                    return left_only
                raise
            if abs(e0) < math.radians(tol_deg if both else 1.0):
                continue
            w1 = w0 - math.copysign(min(0.1, abs(e0)), e0)
            for _ in range(12):
                for _ in range(4):  # the LEDs merged at w1 (their line at a camera): back off towards w0
                    try:
                        e1 = error(w1, both)
                        break
                    except TaskFailed:
                        w1 = 0.5 * (w0 + w1)
                else:
                    if both:  # as above: keep the left image's alignment
                        cell.gripper_yaw_rad = left_only
                        return left_only
                    raise TaskFailed("the LEDs merge in a camera near this wrist angle")
                if abs(e1) < math.radians(tol_deg if both else 1.0):
                    break
                slope = (e1 - e0) / (w1 - w0) if w1 != w0 else 1.0
                if not math.isfinite(slope) or abs(slope) < 0.05:
                    slope = 1.0
                step = float(np.clip(-e1 / slope, -0.6, 0.6))
                w0, e0, w1 = w1, e1, w1 + step
        # the two images disagree by far more than perspective does (the right image's edge was the
        # other side of the square): the left image's alignment is the better one
        if left_only is not None and last and abs(last[0] - last[1]) > math.radians(8.0):
            cell.gripper_yaw_rad = left_only
        return cell.gripper_yaw_rad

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
            task.try_align(q, block)
            q = task.descend_until(q, touching)
            held = task.scene.grasp()
            if held is None:
                raise TaskFailed("the pad touched nothing it could hold")
            q[0] += 0.2  # lift (motor counts)
            task.move(q)
            # ---- place
            stage = "place"
            q, c_led = task.goto(_visual(tower, place_hover_px))
            task.try_align(q, tower)
            stage = "centring"
            for _ in range(6):
                c_led = task.measure_seen(q)
                led_uv = np.stack([d.uv_px for d in task.plant.last_observation.detections])
                found = [task.eyes.blobs_near(i, _union_bbox(tower[i].bbox_px, (int(led_uv[i][0]) - 5,
                                                 int(led_uv[i][1]) - 5, int(led_uv[i][0]) + 5,
                                                 int(led_uv[i][1]) + 5))) for i in (0, 1)]
                top = [_nearest(found[i], tower[i].centre_uv_px) for i in (0, 1)]
                carried = [_nearest(found[i], led_uv[i] + np.array([0.0, 15.0]), exclude=top[i]) for i in (0, 1)]
                du = np.array([top[i].centre_uv_px[0] - carried[i].centre_uv_px[0] for i in (0, 1)])
                if np.abs(du).max() < centre_tol_px:
                    break
                q, _ = task.goto(c_led + np.array([du[0], du[1], 0.0]), tol_px=0.3, max_cycles=4)
            stage = "lowering onto the tower"
            # The cameras look down, so a fixed (u_left, u_right) is a slightly tilted line, not a vertical
            # one: going down by the column drifts the held block across the tower's axis. Touch, measure
            # the LEDs' drift over the descent, lift 3 mm and correct for it, then go down again.
            c_top = task.measure_seen(q)
            q_top = q.copy()
            touch = lambda: task.scene.gap_between_m(held, tower_ids[-1]) <= 0.0015  # noqa: E731
            q = task.descend_until(q, touch)
            c_contact = task.measure_seen(q)
            drop = float(q_top[0] - q[0])  # motor units (column)
            drift = (c_contact - c_top)[:2]
            # at contact the held block's centre is one block height above the tower's: its axis is where
            # the tower's axis continues upwards, i.e. drift x (block height / drop) from the start
            h = task.scene.spec.height_m  # the block height in column units (the column is in metres)
            want = drift * (h / max(drop, 1e-6)) - drift
            want = _DRIFT_GAIN * want
            q[0] += 0.003
            q, _ = task.goto(task.measure_seen(q) + np.array([want[0], want[1], 0.0]), tol_px=0.3, max_cycles=4)
            task.try_align(q, tower)  # again, the LED line now 5 cm over the tower's top edge
            q = task.descend_until(q, touch)
            task.scene.release()
            q[0] += 0.1
            task.move(q)
            # ---- score (truth)
            poses = task.scene.block_poses()
            ids = task.scene.block_ids
            below, placed = poses[ids.index(tower_ids[-1])], poses[ids.index(held)]
            offsets.append(1e3 * float(np.linalg.norm(placed[:2] - below[:2])))
            d = (placed[3] - below[3] + math.pi / 4) % (math.pi / 2) - math.pi / 4
            yaws.append(abs(math.degrees(d)))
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
    if task.cell.client is None or not ids:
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
