"""Where the catching arm stands at a table-tennis table, and its ready pose there.

The hitting plane of the table-tennis scenarios is y = 1.67 m, 0.30 m beyond the far end
line (y = +1.37 m). Sampling 400 strokes of ``table_tennis`` (seed 0, the world's physics)
the crossings after the bounce lie in x [-0.77, 0.71] m, z [0.78, 1.25] m, the ball
arriving along -a with a = (-0.51..0.61, -1.0..-0.63, -0.32..0.66) and 0.08-0.39 s after
the bounce.

The arm (the default `ArmParameters`, shoulder 1.25 m above the floor on its pedestal)
stands on the floor 1.23 m behind the plane, at (0, 2.90, 0), turned to face -y (yaw
-90 deg). With the cup facing the ball (axis along a) the wrist centre is 0.45 m behind
the capture point, about 0.9-1.5 m from the shoulder: 399 of those 400 crossings are
inside the joint limits (the one left: the far corner x = -0.77 m, z = 0.84 m with the
ball coming in 52 deg from the side needs joint 2 at 104 deg), and so is the grid x in
[-0.8, 0.8] m, z in [0.8, 1.5] m for approaches up to 30 deg off -y. Nearer stands
reach less (2.7 m: 395/400, 2.5 m: 377/400). The cup's capture point never comes
nearer the table than the plane (cup depth 0.12 m: its rim 0.24 m beyond the end line),
and the arm's links stay above and behind it, so the arm cannot touch the table or the
net (`sim.catch` also checks for contacts).

The ready pose faces the nominal crossing (0, 1.67, 0.95) m with the cup along
(0, -0.995, 0.0995).
"""

from __future__ import annotations

import math

import numpy as np

from estim.errors import InvalidInputError
from estim.typing import FloatArray
from sim.robot.kinematics import inverse_kinematics, make_T_world_base
from sim.robot.model import ArmParameters

BASE_BEHIND_PLANE_M = 1.23             # base on the floor this far beyond the hitting plane, along +y
BASE_YAW_RAD = -0.5 * math.pi          # the base's x axis along -y: facing the table
READY_HEIGHT_M = 0.95                  # the ready pose's capture point height [m]
READY_APPROACH = (0.0, -0.995, 0.0995)  # the ready pose's cup axis (world, normalised below)


def table_tennis_T_world_base(plane_y_m: float = 1.67) -> FloatArray:
    """T_world_base (4, 4): the arm on the floor `BASE_BEHIND_PLANE_M` beyond the hitting
    plane y = `plane_y_m` [m], centred on the table, facing it (module docstring)."""
    if not (math.isfinite(plane_y_m) and plane_y_m > 0.0):
        raise InvalidInputError(f"plane_y_m must be finite and > 0 (beyond the table's centre), got {plane_y_m!r}")
    return make_T_world_base((0.0, plane_y_m + BASE_BEHIND_PLANE_M, 0.0), BASE_YAW_RAD)


def table_tennis_ready_target(plane_y_m: float = 1.67) -> tuple[FloatArray, FloatArray]:
    """The ready pose's capture point (3,) [m] and cup axis (3,) in world."""
    a = np.asarray(READY_APPROACH, dtype=float)
    return np.array([0.0, plane_y_m, READY_HEIGHT_M]), a / np.linalg.norm(a)


def table_tennis_ready_pose(plane_y_m: float = 1.67, params: ArmParameters | None = None) -> FloatArray:
    """Joints (6,) [rad] of the ready pose at the table (inverse kinematics; the arm's own
    ready pose as the seed)."""
    p = ArmParameters() if params is None else params
    target, approach = table_tennis_ready_target(plane_y_m)
    ik = inverse_kinematics(target, approach, params=p, T_world_base=table_tennis_T_world_base(plane_y_m))
    if not ik.reachable:
        raise InvalidInputError(f"the table-tennis ready pose at the plane y = {plane_y_m} m is out of the arm's "
                                f"reach: {ik.reason}")
    return ik.q_rad
