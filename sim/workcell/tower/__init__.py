"""The tower of blocks built from vision alone (Valencia 1996, section 5, Figs 4-6; `docs/sources.md`).

Only pixels and motor counts go in. The arm (`sim/assets/rt100/rt100_gripper.urdf`)
carries its two LEDs across the wrist axis, so the end point does not move when
the wrist turns. Its network of Jacobians is measured once in a block-free cell
(`measure_network`: the paper's 5 x 17 x 8 grid, analytic LED detection, fitted
by the factor graph); the same measurement, kept per camera, gives three image maps
in place of any camera calibration: a map from a point's left-image position to its
right-image position near the table (`TableMap`: the end point seen 2 cm over it), which
pairs each block's blobs in the two images (one assignment for all); where each camera images a vertical line (`VerticalField`:
nodes whose motor counts differ only in the column); and the image angle of a
horizontal line of each wrist heading anywhere in each image (`HeadingField`: the LED
line seen at every node at six headings of the wrist). No Cartesian coordinate of a
block, no camera calibration, is ever used: the simulator's truth only scores the result.

Each block (`build_tower`):

1. The arm is parked at fixed motor counts and both cameras are imaged
   (`sim.workcell.block_vision.find_blocks`: a fixed threshold, blobs, the hull's
   centre, the blob's top, the edges from the top vertex A). The first block (the
   blob nearest the left image's centre) is the tower's base. Each block's top edges
   are measured again in a pixel-integrating window round it (`BlockEyes.fine`: a
   real sensor's pixel is the light over its area, so an edge pixel's grey says how
   much of it the block covers), to a fraction of a pixel.
2. Pick: the end point is positioned (`estim.jacnet.position`, LED on/off
   differencing in rendered images) on the block's vertical axis, `hover_px` above
   its top (`TowerTask.goto_above`: in each image on the image of the vertical through
   the blob's hull centre, `VerticalField`, corrected through the network's Jacobian);
   the wrist is turned to the heading at which the LED line lies along the block's
   edges (`TowerTask.heading_of`: each edge of each image read through that camera's
   `HeadingField`, the readings averaged modulo a quarter turn with their standard
   errors; of the two headings a quarter turn apart, the one where both cameras see
   the LEDs farther apart); the column goes down in 0.5 mm steps until the pad
   touches (`sim.workcell.blocks`), the grasp is made, and the column goes up.
3. Place (`TowerTask.place`): the end point goes on the tower's vertical axis,
   `place_hover_px` above its top; the wrist turns to the heading of the tower's top
   edges (seen with the arm parked; the held block turns with the wrist, picked at its
   own heading); the column (only) goes up until the held block's blob and the tower's
   top block's blob (the hull of its top rows) are apart in both images, and down to the
   last height where they still are (`TowerTask.sweep`). Then the held block's blob is
   centred over the tower's: in each image the image of the vertical through the tower's
   top block (`VerticalField`) is followed up to the held blob's row, and the u difference
   there, in both images, is turned into motor counts by the network's Jacobian (a visual
   servo on the blobs, `centre_tol_px`); the column (vertical) goes down until the block
   touches the tower, and the block is released. (The cameras are pitched and their
   lenses bend lines, so "the same u in both images" is not a vertical line.)

Reported per placed block (truth): the horizontal offset of its centre from the
block below [mm] and the yaw difference modulo the top's symmetry
(`BlockSpec.yaw_symmetry_rad`: 90 deg, square tops) [deg]; the tower is complete
when every block stands on the one below (within half a block height of its place),
and within the limits when every block lies within 5 mm and 5 deg of its place. A run
that stops says why (`FAILURE_KINDS`: the grasp missed, the tower toppled, ...), at
which block and stage. Also: feedback cycles per positioning, the task's own standard
error of each heading, and the wall time.
"""

from sim.workcell.tower.eyes import FAILURE_KINDS, BlockEyes, TaskFailed
from sim.workcell.tower.maps import HeadingField, TableMap, TowerNetwork, VerticalField, measure_network
from sim.workcell.tower.run import build_tower, run_towers
from sim.workcell.tower.score import OFFSET_LIMIT_MM, YAW_LIMIT_DEG, TowerReport, TowerRun, yaw_difference_rad
from sim.workcell.tower.task import PARK_Q, HeadingEstimate, TowerTask

__all__ = ["FAILURE_KINDS", "OFFSET_LIMIT_MM", "PARK_Q", "YAW_LIMIT_DEG", "BlockEyes", "HeadingEstimate",
           "HeadingField", "TableMap", "TaskFailed", "TowerNetwork", "TowerReport", "TowerRun", "TowerTask",
           "VerticalField", "build_tower", "measure_network", "run_towers", "yaw_difference_rad"]
