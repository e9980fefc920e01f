"""Rig design on the Cramér-Rao bound: where N cameras go so that the arm knows early where the ball crosses.

`design_rig` takes plain inputs (each camera's intrinsics, sampled true throws as
states at their first frame and the frame times, the catch plane, the motion
model, the pixel noise, the mounting region, the decision time) and returns the
poses that minimise the expected crossing bound under the constraints; estim
never imports the simulator (`estim design rig` turns a scenario into these inputs).

Modules, one job each: `problem` (the checked inputs and the camera-independent
parts of the bound), `objective` (the bound of many candidate rigs in one numpy
pass), `constraints` (the mounting region and the signed margins), `optimise`
(the parametrisation, differential evolution, the polish, `design_rig`).
"""

from estim.design.constraints import CONSTRAINTS, InfeasibleDesignError, Region
from estim.design.objective import OBJECTIVES
from estim.design.optimise import RigDesign, RigEvaluation, design_rig, evaluate_rig
from estim.design.problem import CameraIntrinsics, DesignProblem, intrinsics_of

__all__ = [
    "CONSTRAINTS",
    "OBJECTIVES",
    "CameraIntrinsics",
    "DesignProblem",
    "InfeasibleDesignError",
    "Region",
    "RigDesign",
    "RigEvaluation",
    "design_rig",
    "evaluate_rig",
    "intrinsics_of",
]
