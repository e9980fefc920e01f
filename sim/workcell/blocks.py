"""The tower task's scene: white blocks on a black table, and the arm's suction gripper.

Valencia 1996, section 5 (`docs/sources.md`): "a tower of blocks" built with no
Cartesian information. `BlockScene` adds to a `Workcell` (built with the gripper
arm `sim/assets/rt100/rt100_gripper.urdf`):

* a black table top and floor (the paper's white blocks on a black table, so that
  a fixed threshold separates them);
* `n_blocks` white boxes (`BlockSpec`: 50 x 50 x 30 mm, 60 g, friction 0.8) at
  random positions and yaws on the table, never overlapping (seeded);
* gravity and a physics step (`settle`) in which the arm stays where it was put
  (it is a positioning device: its joints are re-set after every step);
* the gripper (`grasp`, `release`): the pad at the bottom of the wrist rod holds a
  block by a fixed pybullet constraint, created only when the pad actually touches
  the block (`pad_gap_m` <= `contact_m`); while held, the block follows the pad
  (it is re-posed with the arm, and the constraint holds it under gravity in every
  physics step); releasing removes the constraint and lets it fall and settle.

The simulator's truth (`block_poses`) is only for reporting: the task itself
(`sim.workcell.tower`) sees pixels and commands motor counts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.quiet import c_output_silenced

with c_output_silenced():
    import pybullet

from estim.errors import GeometryError, InvalidInputError
from estim.typing import FloatArray
from estim.validation import as_int
from sim.workcell.arm import RT100_URDF
from sim.workcell.cell import Workcell

__all__ = ["GRIPPER_URDF", "BlockScene", "BlockSpec"]

#: The arm with the tower task's gripper (LEDs across the wrist axis, a suction pad).
GRIPPER_URDF = RT100_URDF.parent / "rt100_gripper.urdf"

_BLACK = (0.05, 0.05, 0.05, 1.0)
_WHITE = (1.0, 1.0, 1.0, 1.0)
_DT_S = 1.0 / 240.0


@dataclass(frozen=True)
class BlockSpec:
    """A block: a box with a square top.

    Parameters
    ----------
    side_m : float
        Edge of the square top [m] (default 0.05).
    height_m : float
        [m] (default 0.03).
    mass_kg : float
        (default 0.06).
    friction : float
        Lateral friction coefficient (default 0.8).
    """

    side_m: float = 0.05
    height_m: float = 0.03
    mass_kg: float = 0.06
    friction: float = 0.8

    @property
    def yaw_symmetry_rad(self) -> float:
        """The top's rotational symmetry about the vertical: pi/2 (one `side_m` for both edges: a square)."""
        return math.pi / 2

    @property
    def half_extents_m(self) -> tuple[float, float, float]:
        return (0.5 * self.side_m, 0.5 * self.side_m, 0.5 * self.height_m)


class BlockScene:
    """Blocks, gravity and the suction gripper in a `Workcell` (module docstring).

    Parameters
    ----------
    cell : Workcell
        Built with ``urdf_path=GRIPPER_URDF`` (the arm must have a link "pad").
    n_blocks : int
        Blocks to scatter (>= 1).
    rng : numpy.random.Generator
        Positions and yaws.
    spec : BlockSpec, optional
    region_m : ((x0, x1), (y0, y1)), optional
        Where the block centres may lie on the table [m] (default x 0.28..0.44,
        y -0.32..0.32: inside the reach and the cameras' view).
    min_gap_m : float
        Least distance between two blocks' centres beyond their diagonals (default 0.04).
    """

    def __init__(self, cell: Workcell, n_blocks: int, rng: np.random.Generator, spec: BlockSpec | None = None,
                 region_m: tuple[tuple[float, float], tuple[float, float]] = ((0.28, 0.44), (-0.32, 0.32)),
                 min_gap_m: float = 0.04) -> None:
        if not isinstance(cell, Workcell):
            raise InvalidInputError(f"cell must be a Workcell, got {type(cell).__name__}")
        n_blocks = as_int(n_blocks, "n_blocks", min=1, max=12)
        if not isinstance(rng, np.random.Generator):
            raise InvalidInputError("rng must be a numpy.random.Generator")
        self.cell = cell
        self.spec = BlockSpec() if spec is None else spec
        c = cell.client
        links = {c.getJointInfo(cell.arm.body_id, j)[12].decode(): j for j in range(c.getNumJoints(cell.arm.body_id))}
        if "pad" not in links:
            raise InvalidInputError("the workcell's arm has no link 'pad': build it with urdf_path=GRIPPER_URDF")
        self.pad_link = links["pad"]
        c.setGravity(0.0, 0.0, -9.81)
        c.setTimeStep(_DT_S)
        c.changeVisualShape(cell.table_id, -1, rgbaColor=_BLACK)
        c.changeDynamics(cell.table_id, -1, lateralFriction=self.spec.friction)
        floor = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=(4.0, 4.0, 0.005), rgbaColor=_BLACK)
        self.floor_id = c.createMultiBody(0.0, -1, floor, basePosition=(0.0, 0.0, -0.03))
        half = self.spec.half_extents_m
        col = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half)
        vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=_WHITE)
        xy = self._scatter(n_blocks, rng, region_m, min_gap_m)
        self.block_ids: list[int] = []
        for (x, y), yaw in zip(xy, rng.uniform(0.0, math.pi / 2, n_blocks)):
            b = c.createMultiBody(self.spec.mass_kg, col, vis, basePosition=(float(x), float(y), half[2]),
                                  baseOrientation=c.getQuaternionFromEuler((0.0, 0.0, float(yaw))))
            c.changeDynamics(b, -1, lateralFriction=self.spec.friction)
            self.block_ids.append(b)
        self.held: int | None = None
        self._constraint: int | None = None
        self._grasp_offset: tuple | None = None
        self.settle(0.2)

    def _scatter(self, n: int, rng: np.random.Generator, region: tuple, gap: float) -> FloatArray:
        (x0, x1), (y0, y1) = region
        need = self.spec.side_m * math.sqrt(2.0) + gap
        pts: list[FloatArray] = []
        for _ in range(2000):
            p = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
            if all(np.linalg.norm(p - o) >= need for o in pts):
                pts.append(p)
                if len(pts) == n:
                    return np.array(pts)
        raise GeometryError(f"cannot place {n} blocks {need:.3f} m apart in the region {region} m")

    # ------------------------------------------------------------------ physics
    def settle(self, t_s: float) -> None:
        """Step the physics for `t_s` seconds, the arm held where it is."""
        c = self.cell.client
        for _ in range(max(1, round(t_s / _DT_S))):
            c.stepSimulation()
            self.cell.arm.set_joints(self.cell.q_achieved)

    def follow(self) -> None:
        """After a kinematic arm move: bring the held block with the pad, then let the constraint hold it."""
        if self.held is None:
            return
        c = self.cell.client
        pos, orn = c.getLinkState(self.cell.arm.body_id, self.pad_link, computeForwardKinematics=True)[4:6]
        p, o = c.multiplyTransforms(pos, orn, *self._grasp_offset)
        c.resetBasePositionAndOrientation(self.held, p, o)
        c.resetBaseVelocity(self.held, (0, 0, 0), (0, 0, 0))
        if self._constraint is not None:
            c.changeConstraint(self._constraint, maxForce=50.0)
        self.settle(1.0 / 60.0)

    # ------------------------------------------------------------------ gripper
    def pad_gap_m(self, block: int) -> float:
        """Closest distance between the pad and a block [m] (negative when penetrating; inf when far)."""
        c = self.cell.client
        pts = c.getClosestPoints(self.cell.arm.body_id, block, 0.05, linkIndexA=self.pad_link)
        return min((p[8] for p in pts), default=math.inf)

    def gap_between_m(self, a: int, b: int) -> float:
        """Closest distance between two blocks [m] (inf when more than 5 cm apart)."""
        pts = self.cell.client.getClosestPoints(a, b, 0.05)
        return min((p[8] for p in pts), default=math.inf)

    def touching(self, contact_m: float = 0.001) -> int | None:
        """The block the pad touches (gap <= `contact_m`), or None."""
        gaps = [(self.pad_gap_m(b), b) for b in self.block_ids if b != self.held]
        gap, block = min(gaps, default=(math.inf, None))
        return block if gap <= contact_m else None

    def grasp(self, contact_m: float = 0.001) -> int | None:
        """Make the fixed constraint pad-block if the pad touches a block; returns the block or None."""
        block = self.touching(contact_m)
        if block is None or self.held is not None:
            return None
        c = self.cell.client
        pad_pos, pad_orn = c.getLinkState(self.cell.arm.body_id, self.pad_link, computeForwardKinematics=True)[4:6]
        b_pos, b_orn = c.getBasePositionAndOrientation(block)
        inv_pos, inv_orn = c.invertTransform(pad_pos, pad_orn)
        self._grasp_offset = c.multiplyTransforms(inv_pos, inv_orn, b_pos, b_orn)  # block in the pad's frame
        # pad frame * grasp offset = block frame (the pad link's frame is its centre of mass: no inertial origin)
        self._constraint = c.createConstraint(self.cell.arm.body_id, self.pad_link, block, -1, pybullet.JOINT_FIXED,
                                              (0, 0, 0), self._grasp_offset[0], (0, 0, 0), self._grasp_offset[1],
                                              (0, 0, 0, 1))
        c.changeConstraint(self._constraint, maxForce=50.0)
        self.held = block
        return block

    def release(self, settle_s: float = 0.5) -> None:
        """Remove the constraint and let the block settle."""
        if self._constraint is not None:
            self.cell.client.removeConstraint(self._constraint)
        self._constraint, self.held, self._grasp_offset = None, None, None
        self.settle(settle_s)

    # ------------------------------------------------------------------ truth (reporting only)
    def block_poses(self) -> FloatArray:
        """(n, 4): x, y, z [m] and yaw [rad] of each block (simulator truth, for reports only)."""
        c = self.cell.client
        out = []
        for b in self.block_ids:
            p, o = c.getBasePositionAndOrientation(b)
            out.append([*p, c.getEulerFromQuaternion(o)[2]])
        return np.array(out)
