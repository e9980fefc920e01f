"""The tower task's controller: positioning, the wrist servo, the sweep over the tower and the place.

`TowerTask` holds one cell with its blocks and works in pixels and motor counts only
(`sim.workcell.tower`, steps 2 and 3 of the package docstring): `goto` positions the end point
(`estim.jacnet.position`), `align_wrist` turns the wrist until the LED line's image is parallel
to a block's edge, `sweep` moves the column over the tower, and `place` puts the held block on it.

One idea, so one module despite its length: the tower task's controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from estim.errors import GeometryError
from estim.jacnet import position
from estim.typing import FloatArray
from sim.workcell.block_vision import BlockBlob, find_blocks, wrap_line_angle
from sim.workcell.blocks import GRIPPER_URDF, BlockScene, BlockSpec
from sim.workcell.cell import Workcell
from sim.workcell.leds import LedDetection
from sim.workcell.plant import WorkcellPlant
from sim.workcell.tower.eyes import BlockEyes, TaskFailed, edge_length, edge_middle, union_bbox, visual_target
from sim.workcell.tower.maps import TowerNetwork, VanishingPoint, line_turn

__all__ = ["PARK_Q", "Look", "Sweep", "TowerTask"]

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


@dataclass(frozen=True, eq=False)
class Look:
    """The held block's blob and the tower's top block's blob (top rows), both images."""

    held: tuple[BlockBlob, BlockBlob]
    top: tuple[BlockBlob, BlockBlob]
    gap_rows: tuple[int, int]

    @property
    def apart(self) -> bool:
        """Whether both images show at least `_MIN_GAP_ROWS` black rows between the two blobs."""
        return min(self.gap_rows) >= _MIN_GAP_ROWS


@dataclass(eq=False)
class Sweep:
    """What the column sweep over the tower saw (`TowerTask.sweep`)."""

    looks: list[Look]
    leds: list[list[LedDetection | None]]

    def vanishing_point(self, i: int) -> VanishingPoint | None:
        """The LED line's vanishing point in image `i` (0 left, 1 right); None where fewer than 3 were seen."""
        d = [ds[i] for ds in self.leds if ds[i] is not None]
        if len(d) < 3:
            return None
        return VanishingPoint.fit(np.array([x.uv_px for x in d]), np.array([x.angle_rad for x in d]))


class TowerTask:
    """One tower's cell, blocks and controller (module docstring): pixels and motor counts in, moves out.

    Parameters
    ----------
    tn : TowerNetwork
        The measured network and image maps (`sim.workcell.tower.maps.measure_network`).
    n_blocks : int
        Blocks in the scene.
    seed : int
        The scene (`BlockScene`, positions and yaws) and the arm's noise.
    spec : BlockSpec, optional
        The blocks' size and look.
    recorder : callable, optional
        ``recorder(task, what, target_c)``, called by `log` after each stage.

    Attributes
    ----------
    cell, scene, eyes, plant
        The `Workcell`, its `BlockScene`, the `BlockEyes` and the rendered-mode `WorkcellPlant`.
    cycles : list of int
        Feedback corrections of every positioning made.
    step : int
        Stages logged so far.
    """

    def __init__(self, tn: TowerNetwork, n_blocks: int, seed: int, spec: BlockSpec | None, recorder: Any = None):
        self.tn = tn
        self.net = tn.network
        self.rng = np.random.default_rng([seed, 41])
        self.cell = Workcell(urdf_path=str(GRIPPER_URDF), n_visual=3)
        self.scene = BlockScene(self.cell, n_blocks, np.random.default_rng([seed, 42]), spec)
        self.eyes = BlockEyes(self.cell)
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
                self.log("goto", target_c)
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
        self.log("align", None)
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
        weight = [(edge_length(blobs[i], ks[i]) * gains[i]) ** 2 if i in used else 0.0 for i in (0, 1)]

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
    def look_pair(self, tower: tuple[BlockBlob, BlockBlob], block_rows: list[int], held_uv: FloatArray) -> Look:
        """Render windows round the tower and the held block in both images; find both blobs."""
        held, top, gaps = [], [], []
        for i in (0, 1):
            g = held_uv[i]
            box = union_bbox(tower[i].bbox_px, (int(g[0]) - 20, int(g[1]) - 20, int(g[0]) + 20, int(g[1]) + 20))
            for margin in (30, 60, 120):
                img, off = self.eyes.window(i, box, margin)
                found = find_blocks(img, offset_uv_px=off)
                if not any(b.cut and not self.eyes.at_image_edge(i, b) for b in found):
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
        return Look((held[0], held[1]), (top[0], top[1]), (gaps[0], gaps[1]))

    def held_guess(self, fallback: FloatArray) -> FloatArray:
        """Where the held block's blob should be in each image (2, 2) [px]: at its offset from the LEDs as
        last seen (the block hangs from the wrist), else `fallback`."""
        g = np.array(fallback, dtype=np.float64)
        for i, d in enumerate(self.leds_seen()):
            if d is not None:
                g[i] = d.uv_px + self._held_off[i]
        return g

    def note_held(self, look: Look) -> None:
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
              held_uv: FloatArray) -> tuple[FloatArray, Sweep]:
        """Move the column (only) up and down over the tower at a fixed wrist; returns the lowest motor counts
        where the held block's blob is still apart from the tower's in both images, and what was seen."""
        looks: list[Look] = []
        leds: list[list[LedDetection | None]] = []

        def at(qq: FloatArray) -> Look:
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
        return q_low, Sweep(looks, leds)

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
        vps = [Sweep([], leds).vanishing_point(i) for i in (0, 1)]

        def turn(i: int, d: LedDetection, k: int) -> float:
            return 0.0 if vps[i] is None else line_turn(vps[i], d.uv_px, edge_middle(blobs[i], k))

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
        q, _ = self.goto(visual_target(tower, hover_px))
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
        top = tower  # seen with the arm parked (`build_tower`): nothing over it, its edges sub-pixel
        vps = [sw.vanishing_point(i) for i in (0, 1)]

        def turn(i: int, d: LedDetection, k: int) -> float:  # from the LEDs to the middle of edge k
            return 0.0 if vps[i] is None else line_turn(vps[i], d.uv_px, edge_middle(top[i], k))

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
            self.log("centre", None)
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

    def log(self, what: str, target: FloatArray | None) -> None:
        """Hand the stage `what` (and the visual target [px], if any) to the recorder, if there is one."""
        if self.recorder is not None:
            self.recorder(self, what, target)
            self.step += 1
