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
   both images (`TowerTask.align_wrist`: a secant iteration on the wrist's motor count,
   first in one image, then on both images' errors each divided by how fast that
   image's LED line turns with the wrist, i.e. in wrist terms; an edge within 30 deg
   of the image's vertical, which runs into the box's vertical edge, is left to the
   other image); the column goes down in 0.5 mm steps until the pad touches
   (`sim.workcell.blocks`), up 5 mm, the column is moved up and down a few steps to
   measure the LED line's vanishing point in each image (`VanishingPoint`) and the
   wrist aligned again with each image's LED angle carried to the edge's middle
   (perspective: parallel lines at other places have other image slopes), the
   column goes down, the grasp is made, and the column goes up.
3. Place (`TowerTask.place`): the end point goes to the tower's visual target raised
   by `place_hover_px`; the wrist is turned roughly (one image); the column (only)
   is moved up and down over the tower (`TowerTask.sweep`) while the held block's blob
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

from sim.workcell.tower.eyes import BlockEyes, TaskFailed
from sim.workcell.tower.maps import TableMap, TowerNetwork, VanishingPoint, VerticalField, measure_network
from sim.workcell.tower.run import build_tower, run_towers
from sim.workcell.tower.score import TowerReport, TowerRun, yaw_difference_rad
from sim.workcell.tower.task import PARK_Q, TowerTask

__all__ = ["PARK_Q", "BlockEyes", "TableMap", "TaskFailed", "TowerNetwork", "TowerReport", "TowerRun", "TowerTask",
           "VanishingPoint", "VerticalField", "build_tower", "measure_network", "run_towers", "yaw_difference_rad"]
