"""The pybullet workcell of the network of Jacobians (Valencia 1996, section 4; docs/sources.md).

A SCARA-type arm in the spirit of the UMI RT100 (`sim/assets/rt100/rt100.urdf`:
a 0.9 m vertical column, 0.35 m upper arm and forearm, wrist yaw) carries two
red LEDs 5 cm apart on its gripper; two 105 deg, strongly distorted,
non-aligned 640 x 480 cameras see the paper's 250 x 800 mm workspace. The end
point is found as the paper did, by differencing LED-on and LED-off images
(``mode="rendered"``), or, fast, by projecting the LED centres
(``mode="analytic"``, with pixel noise). The arm moves with joint
repeatability noise; measurement moves use an approximate kinematic model.

Modules: `arm` (geometry, kinematics, repeatability, pybullet body),
`cameras` (the two cameras), `leds` (on/off differencing), `cell` (the
`Workcell` world), `measure` (grid measurement), `plant` (the plant q -> c),
`blocks`, `block_vision` and the package `tower` (the tower of blocks).

Example::

    import numpy as np
    from estim.jacnet import JacobianNetwork, position
    from sim.workcell import GridSpec, Workcell, WorkcellPlant, measure_grid

    with Workcell() as cell:
        m = measure_grid(cell, GridSpec(), mode="analytic", rng=np.random.default_rng(0))
        net = JacobianNetwork.fit(m.samples)
        plant = WorkcellPlant(cell, mode="analytic", rng=np.random.default_rng(1))
        r = position(net, target_c_px, plant, tol_px=1.0, max_cycles=2)
        error_mm = 1e3 * np.linalg.norm(plant.true_tool_position(r.q) - target_world)
"""

from sim.workcell.arm import RT100_URDF, ArmBody, ArmGeometry, Repeatability
from sim.workcell.cameras import default_cameras, focal_for_hfov, hfov_deg, mm_per_px, visibility_margin_px
from sim.workcell.cell import Observation, Workcell
from sim.workcell.leds import LedColours, LedDetection, detect_leds
from sim.workcell.measure import GridSpec, WorkcellMeasurement, measure_grid
from sim.workcell.plant import ModeAgreement, WorkcellPlant, compare_modes

__all__ = [
    "RT100_URDF",
    "ArmBody",
    "ArmGeometry",
    "GridSpec",
    "LedColours",
    "LedDetection",
    "ModeAgreement",
    "Observation",
    "Repeatability",
    "Workcell",
    "WorkcellMeasurement",
    "WorkcellPlant",
    "compare_modes",
    "default_cameras",
    "detect_leds",
    "focal_for_hfov",
    "hfov_deg",
    "measure_grid",
    "mm_per_px",
    "visibility_margin_px",
]
