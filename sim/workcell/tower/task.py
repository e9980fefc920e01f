"""The tower task's controller: positioning, the wrist's heading, the sweep over the tower and the place.

`TowerTask` holds one cell with its blocks and works in pixels and motor counts only
(`sim.workcell.tower`, steps 2 and 3 of the package docstring): `goto` positions the end point
(`estim.jacnet.position`) and `goto_above` on a block's vertical axis, `align_wrist` turns the wrist
to the heading at which the LED line would lie along a block's edges (`HeadingField`), `sweep` moves
the column over the tower, and `place` puts the held block on it.

One idea, so one module despite its length: the tower task's controller.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from estim.errors import GeometryError
from estim.jacnet import position
from estim.typing import FloatArray
from sim.workcell.block_vision import BlockBlob, find_blocks
from sim.workcell.blocks import GRIPPER_URDF, BlockScene, BlockSpec
from sim.workcell.cell import Workcell
from sim.workcell.leds import LedDetection
from sim.workcell.plant import WorkcellPlant
from sim.workcell.tower.eyes import BlockEyes, TaskFailed, edge_middle, union_bbox
from sim.workcell.tower.maps import TowerNetwork

__all__ = ["PARK_Q", "HeadingEstimate", "Look", "TowerTask"]

#: Fixed motor counts where the arm hides no block from either camera (column [m], shoulder, elbow [rad]).
PARK_Q = np.array([0.45, -1.9, 1.2])


#: Black image rows that must part the held block's blob from the tower's for the two to be told apart
#: (a row of anti-aliasing on each side and one of black).
_MIN_GAP_ROWS = 3
#: Column steps of the sweep over the tower [m].
_SWEEP_STEP_M = 0.006
_SWEEP_STEPS = 8
#: Most blob-centring corrections over the tower, and the largest step of one [px] (the hover over the
#: tower's vertical leaves the held block within a few pixels of it).
_CENTRE_STEPS = 6
_CENTRE_MAX_STEP_PX = 8.0
#: The held block's blob is not trusted further than this from where it was expected [px] (2.5 times as far
#: before its offset from the LEDs is first seen), or with an area outside these fractions of one block's
#: (it is nearer the cameras, and the rod cuts into it).
_HELD_JUMP_PX = 8.0
_HELD_AREA_RATIO = (0.6, 1.6)
#: The centring compares the hulls of the held block's and the tower's top block's top rows, this fraction
#: of a block's image height: the hull of a stack's top rows is not centred on its top block (measured: a
#: pixel off, 3 mm), but two alike blocks' alike parts are off alike.
_CENTRE_ROWS = 0.6
#: Sightings averaged, at the same motor counts, before the centring is taken as done (the arm's
#: repeatability moves the blobs by about 0.3 px at each move).
_CENTRE_CONFIRM = 3
#: Image angle beyond which an edge from the top vertex is not trusted for the heading where another is [rad]:
#: a steep edge runs into the box's vertical edge below it.
_STEEP_EDGE_RAD = math.radians(60.0)
#: The heading field's error of an image angle [rad] (measured against the truth: 0.1-0.3 deg), added to each
#: edge's own standard error.
_FIELD_SIGMA_RAD = math.radians(0.2)
#: An edge's heading further than this [rad] and 3 standard errors from the others' is left out (while three or
#: more remain).
_HEADING_OUTLIER_RAD = math.radians(0.5)
_QUARTER = math.pi / 2


def _quarter(a: float) -> float:
    """An angle modulo a quarter turn (the square top's symmetry), in [-pi/4, pi/4) [rad]."""
    return (a + math.pi / 4) % _QUARTER - math.pi / 4


@dataclass(frozen=True, eq=False)
class HeadingEstimate:
    """The wrist heading at which the LED line lies along a block's edges (`TowerTask.heading_of`).

    Attributes
    ----------
    heading_rad : float
        Modulo a quarter turn (the square top), in [-pi/4, pi/4) [rad].
    sigma_rad : float
        Its standard error [rad].
    edges : tuple of (image, edge, heading [rad], sigma [rad], used)
        Every edge's own reading.
    """

    heading_rad: float
    sigma_rad: float
    edges: tuple[tuple[int, int, float, float, bool], ...]

    @property
    def spread_rad(self) -> float:
        """The largest difference between two used edges' headings [rad] (modulo a quarter turn)."""
        h = [e[2] for e in self.edges if e[4]]
        return max((abs(_quarter(a - b)) for a in h for b in h), default=0.0)


@dataclass(frozen=True, eq=False)
class Look:
    """The held block's blob, both blobs' tops (the hull of their top rows, `_CENTRE_ROWS`) and the rows
    between them, both images."""

    held: tuple[BlockBlob, BlockBlob]
    top: tuple[BlockBlob, BlockBlob]
    gap_rows: tuple[int, int]
    held_top: tuple[BlockBlob, BlockBlob]
    trusted: bool = True

    @property
    def apart(self) -> bool:
        """Whether both images show at least `_MIN_GAP_ROWS` black rows between the two blobs."""
        return min(self.gap_rows) >= _MIN_GAP_ROWS

    @property
    def clear(self) -> bool:
        """Apart, and the held block's blob is the held block's alone in both images (`TowerTask.look_pair`)."""
        return self.apart and self.trusted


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
    headings : list of HeadingEstimate
        Every wrist heading set (`align_wrist`), picks and places in turn.
    block_area_px : list of int
        One block's blob area in each image [px] (set by `build_tower`), to tell the held block's blob.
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
        self.headings: list[HeadingEstimate] = []
        self.block_area_px = [0, 0]  # one block's blob area in each image (`build_tower`: the base's)
        self._held_off = np.array([[0.0, 15.0], [0.0, 15.0]])  # the held blob's offset from the LEDs [px]
        self._held_first = [True, True]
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
        raise TaskFailed(f"LEDs not seen while positioning ({self.plant.last_reason})", "leds_not_seen")

    def goto_above(self, blobs: tuple[BlockBlob, BlockBlob], raise_px: float, tol_px: float = 0.5,
                   rounds: int = 4) -> FloatArray:
        """Position the end point on the block's vertical axis, `raise_px` above its top in the images: in each
        image on the image of the vertical (`VerticalField`) through the blob's hull centre (measured: within
        0.6 px of the block centre's image), at the row where the LEDs are seen, corrected through the
        network's Jacobian until within `tol_px` in both images; then the column alone takes the pad down onto
        the middle of the block. (The block's axis u at its top raised, "the same u", is not a vertical: the
        cameras look down and their lenses bend lines; measured: the pad 3-33 mm off the block's centre, and
        a pick that missed the block; on the vertical, 0.3-2.5 mm.) Returns the motor counts."""
        field = self.tn.vertical
        v = [b.top_v_px - raise_px for b in blobs]
        q, _ = self.goto(np.array([field[0].u_at(blobs[0].centre_uv_px, v[0]),
                                   field[1].u_at(blobs[1].centre_uv_px, v[1]), 0.5 * (v[0] + v[1])]))
        for _ in range(rounds):
            seen = self.leds_seen()
            if seen[0] is None or seen[1] is None:
                break
            du = np.array([field[i].u_at(blobs[i].centre_uv_px, seen[i].uv_px[1]) - seen[i].uv_px[0] for i in (0, 1)])
            if np.abs(du).max() < tol_px:
                break
            q_next = q + self.jacobian_at(q) @ np.array([du[0], du[1], 0.0])
            try:
                self.cell.command(q_next)
            except GeometryError:
                break
            q = q_next
            self.measure(q)
        return q

    def park(self) -> None:
        self.move(PARK_Q)

    # --------------------------------------------------------------- vision
    def heading_of(self, blobs: tuple[BlockBlob, BlockBlob]) -> HeadingEstimate:
        """The wrist heading at which the LED line would lie along the block's top edges (modulo a quarter turn).

        Each edge from A in each image (`BlockBlob.edge_angles_rad`, sub-pixel on `BlockEyes.fine` images) is
        read through that camera's `HeadingField` at the edge's middle: the heading whose horizontal lines run
        at the edge's angle there; its standard error is the edge's and the field's over how fast the image
        angle turns with the heading there. Steep edges (`_STEEP_EDGE_RAD`: they run into the box's vertical
        edge) are left out where another is not steep; the rest are averaged modulo a quarter turn with
        inverse-variance weights, leaving out the farthest from the others' while it lies more than
        `_HEADING_OUTLIER_RAD` and three standard errors off and three or more remain. Raises `TaskFailed`
        where no edge can be read."""
        reads = []
        for i in (0, 1):
            field = self.tn.heading[i]
            for k in (0, 1):
                theta = float(blobs[i].edge_angles_rad[k])
                mid = edge_middle(blobs[i], k)
                psi = field.heading(mid, theta)
                g = abs(field.gain(mid, psi))
                if not math.isfinite(psi) or g < 0.05:
                    continue
                sigma = math.hypot(float(blobs[i].edge_sigma_rad[k]), _FIELD_SIGMA_RAD) / g
                reads.append([i, k, _quarter(psi), sigma, abs(theta) < _STEEP_EDGE_RAD])
        if not reads:
            raise TaskFailed("the block's edges could not be read in either image", "edges_unreadable")
        use = [r for r in reads if r[4]] or reads
        for r in reads:
            r[4] = r in use

        def mean(rs: list) -> tuple[float, float]:
            z = sum(cmath.exp(4j * r[2]) / r[3] ** 2 for r in rs)
            return cmath.phase(z) / 4.0, sum(1.0 / r[3] ** 2 for r in rs) ** -0.5

        m, sigma = mean(use)
        while len(use) >= 3:
            dev = [(abs(_quarter(r[2] - m)), r) for r in use]
            d, worst = max(dev, key=lambda x: x[0] / math.hypot(x[1][3], sigma))
            if d <= max(_HEADING_OUTLIER_RAD, 3.0 * math.hypot(worst[3], sigma)):
                break
            worst[4] = False
            use = [r for r in use if r is not worst]
            m, sigma = mean(use)
        return HeadingEstimate(_quarter(m), sigma, tuple((r[0], r[1], r[2], r[3], bool(r[4])) for r in reads))

    def align_wrist(self, q: FloatArray, blobs: tuple[BlockBlob, BlockBlob], choose_heading: bool = True
                    ) -> HeadingEstimate:
        """Turn the wrist to the heading nearest to its own at which the LED line lies along the block's edges
        (`heading_of`), then, with `choose_heading`, to the better of it and the heading a quarter turn on
        (`choose_heading`). The heading is a motor count: no feedback is needed to hold it. Returns the
        estimate; raises `TaskFailed` where no edge can be read."""
        est = self.heading_of(blobs)
        self.cell.gripper_yaw_rad += _quarter(est.heading_rad - self.cell.gripper_yaw_rad)
        if choose_heading:
            self.choose_heading(q)
        else:
            self.measure(q)
        self.headings.append(est)
        self.log("align", None)
        return est

    def choose_heading(self, q: FloatArray) -> None:
        """Keep the wrist's heading or turn it a quarter turn (both lay the LED line along an edge of the square
        top), whichever shows the LED spots farther apart in the image that shows them nearer together: the LEDs
        then stay apart in both images while the end point is positioned and the held block followed (where
        the LED line points towards a camera, the rod in front of the far LED hides part of it)."""
        def spread() -> float:
            self.measure(q)
            return min(float(np.linalg.norm(np.diff(d.spots_uv_px, axis=0))) if d is not None else 0.0
                       for d in self.leds_seen())

        w0 = self.cell.gripper_yaw_rad
        s0 = spread()
        self.cell.gripper_yaw_rad = w0 + _QUARTER
        if spread() <= s0:
            self.cell.gripper_yaw_rad = w0
            self.measure(q)

    # --------------------------------------------------------------- place (pixels, motor counts)
    def look_pair(self, tower: tuple[BlockBlob, BlockBlob], block_rows: list[int], held_uv: FloatArray) -> Look:
        """Render windows round the tower and the held block in both images; find both blobs.

        The held block's blob is trusted where it lies within `_HELD_JUMP_PX` of where it was expected and its
        area is that of one block (`block_area_px`, the base's, within `_HELD_AREA_RATIO`): not merged with,
        nor taken for, another block's that stands behind it in an image."""
        held, top, gaps, held_top = [], [], [], []
        trusted = True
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
            lo, hi = _HELD_AREA_RATIO
            jump = _HELD_JUMP_PX if not self._held_first[i] else 2.5 * _HELD_JUMP_PX  # where it hangs not yet seen
            if h is not t and (np.linalg.norm(h.centre_uv_px - g) > jump
                               or not lo * self.block_area_px[i] <= h.area_px <= hi * self.block_area_px[i]):
                trusted = False
            if h is t:  # one blob: the held block's image touches the tower's
                held.append(h)
                top.append(t)
                held_top.append(h)
                gaps.append(-1)
                continue
            # the same top rows of both (the blocks are alike and turned alike: their hulls' biases cancel)
            rows = max(3, round(_CENTRE_ROWS * block_rows[i]))
            tops = {b.bbox_px: b for b in find_blocks(img, offset_uv_px=off, top_rows=rows)}
            held.append(h)
            top.append(tops.get(t.bbox_px, t))
            held_top.append(tops.get(h.bbox_px, h))
            gaps.append(t.bbox_px[1] - h.bbox_px[3] - 1)
        return Look((held[0], held[1]), (top[0], top[1]), (gaps[0], gaps[1]), (held_top[0], held_top[1]), trusted)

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
            if d is not None and look.gap_rows[i] >= 0 and look.trusted:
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
              held_uv: FloatArray) -> tuple[FloatArray, Look]:
        """Move the column (only) over the tower: up until the held block's blob is apart from the tower's in
        both images, then down to the lowest height where they still are; returns its motor counts and what
        was seen there."""
        def at(qq: FloatArray) -> Look:
            self.measure(qq)  # the move, and the LEDs
            look = self.look_pair(tower, block_rows, self.held_guess(held_uv))
            self.note_held(look)
            held_uv[:] = [b.centre_uv_px for b in look.held]
            return look

        qq = q.copy()
        look = at(qq)
        for _ in range(2 * _SWEEP_STEPS):  # the held block's image must be clear of the tower's to start
            if look.clear:
                break
            qq[0] += _SWEEP_STEP_M
            look = at(qq)
        else:
            if look.apart:
                raise TaskFailed("the held block's blob not told from another block's over the sweep", "held_not_seen")
            raise TaskFailed("the held block's blob does not come apart from the tower's", "blobs_not_apart")
        q_low, low = qq.copy(), look
        for _ in range(4 * _SWEEP_STEPS):  # down until the two blobs are about to touch
            qq[0] -= _SWEEP_STEP_M
            look = at(qq)
            if not look.clear:
                break
            q_low, low = qq.copy(), look
        self.move(q_low)
        return q_low, low

    def place(self, tower: tuple[BlockBlob, BlockBlob], block_rows: list[int], hover_px: float,
              centre_tol_px: float, touch: Any) -> None:
        """Put the held block on the tower (module docstring, step 3) and release it."""
        q = self.goto_above(tower, hover_px)
        # 1. the wrist to the tower's top edges' heading (the held block turns with it: it was picked at its own)
        self.align_wrist(q, tower)
        # 2. the column down to the lowest height where the held block's blob is apart from the tower's
        self._held_off = np.array([[0.0, 15.0], [0.0, 15.0]])  # the block hangs below the LEDs
        self._held_first = [True, True]
        held_uv = self.held_guess(np.stack([b.centre_uv_px for b in tower]) - np.array([0.0, 30.0]))
        q, low = self.sweep(q, tower, block_rows, held_uv)
        # 3. centre the held block's blob on the image of the tower's vertical (`VerticalField`) in both
        #    images: a visual servo on the blobs, each correction turned into motor counts by the network's
        #    Jacobian; the column is not moved, so the held block stays above where it is centred
        field = self.tn.vertical
        held_uv = np.stack([b.centre_uv_px for b in low.held])
        corrections = 0
        q = q.copy()
        seen: list[FloatArray] = []  # du at the present motor counts
        for _ in range(_CENTRE_STEPS * _CENTRE_CONFIRM + 4):
            self.measure(q)
            look = self.look_pair(tower, block_rows, self.held_guess(held_uv))
            if not look.clear:  # the arm's repeatability brought it too near: up a little
                q[0] += 0.5 * _SWEEP_STEP_M
                seen = []
                continue
            held_uv = np.stack([b.centre_uv_px for b in look.held])
            seen.append(np.array([field[i].u_at(look.top[i].centre_uv_px, look.held_top[i].centre_uv_px[1])
                                  - look.held_top[i].centre_uv_px[0] for i in (0, 1)]))
            self.log("centre", None)
            du = np.mean(seen, axis=0)
            if np.abs(du).max() < centre_tol_px and len(seen) < _CENTRE_CONFIRM:
                continue  # within the tolerance once: look again from here (the arm lands a little apart each time)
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
            seen = []
            corrections += 1
        self.cycles.append(corrections)
        # 4. down by the column until the blocks touch, and let go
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
        raise TaskFailed("no contact while going down", "no_contact")

    def log(self, what: str, target: FloatArray | None) -> None:
        """Hand the stage `what` (and the visual target [px], if any) to the recorder, if there is one."""
        if self.recorder is not None:
            self.recorder(self, what, target)
            self.step += 1
