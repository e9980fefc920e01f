"""The catching arm's one source of truth: parameters, links, joints and the URDF.

An IRB-2000-like 6-DOF industrial arm (Lund 2002, section 4.3.2: "built by two
large arms and a wrist"; joints 1, 4, 6 turn about the link, 2, 3, 5 bend it)
with a spherical wrist and a catching cup on the flange.

Everything about the arm comes from `ArmParameters`: `joint_table` turns it into
URDF joint origins (parent-to-child offset, rpy and axis), `link_table` into
links built from boxes and cylinders whose masses and inertias are composed
exactly (box and cylinder formulae plus the parallel-axis theorem), and
`urdf_xml` writes both as URDF text. `sim.robot.kinematics` computes its
forward kinematics from the very same `joint_table`, so the numpy model and
the URDF that pybullet loads cannot drift apart (a test also checks that the
shipped ``sim/assets/irb2000/irb2000.urdf`` equals ``urdf_xml()``; regenerate
it with ``python -c "from sim.robot.model import write_urdf; write_urdf()"``).

Frames and zero configuration
-----------------------------
Base frame: origin on the floor under axis 1, z up, x the robot's "forward".
At q = 0 the upper arm stands vertical, the forearm points along +x, and the
capture frame's z axis (the cup axis, pointing out of the cup's opening)
points along +x. Positive q2 / q3 tilt the upper arm / forearm forward and down.

Numbers (defaults; IRB-2000-like, documented choices, not a datasheet)
----------------------------------------------------------------------
==========================  =======  ===================================================
pedestal                    0.50 m   mounting plate above the floor (see `sim.robot`)
axis 1 bearing              0.20 m   above the mounting plate
shoulder height             0.75 m   axis 2 above the mounting plate (d1 = 1.25 m from the floor)
upper arm a2                0.71 m   axis 2 to axis 3
forearm d4                  0.85 m   axis 3 to the wrist centre (axes 4, 5, 6 meet there)
wrist to flange d6          0.10 m   wrist centre to the tool flange
tool (gripper)              0.35 m   flange to the capture point: the thesis's 350 mm gripper
cup                         r 6 cm   inner radius, 12 cm deep, 8 mm wall of 12 boxes;
                                     capture point on the axis at mid-depth
reach                       1.56 m   axis 2 to the wrist centre; 1.66 m to the flange
offsets a1, a3              0        (the IK handles non-zero ones; tests use them)
==========================  =======  ===================================================

Masses [kg] (solids of plausible size; inertias composed from them): pedestal
and foot 500 (fixed), column 75, upper arm 38, forearm 34, forearm tube 9,
wrist 4.5, flange with tool and cup 1.37.

Joint limits. Ranges are the IRB-2000's kind (axis 1 nearly a full turn,
wrist 4 and 6 beyond one turn); speeds are at the upper end of the 1990s ABB
arms of this size (115-150 deg/s main axes, 280-450 deg/s wrist), chosen so
that the arm crosses the tennis catch region in ~0.25 s; torques bound the
acceleration (gravity needs at most ~570 N m on axis 2, arm stretched horizontally):

=====  ==============  ==========  ========
axis   range [deg]     [deg/s]     [N m]
=====  ==============  ==========  ========
1      -179 .. 179     150         2000
2      -100 .. 100     150         2500
3      -120 .. 70      150         1200
4      -200 .. 200     300         200
5      -120 .. 120     300         200
6      -300 .. 300     400         100
=====  ==============  ==========  ========

One idea, so one module despite its length: the catching arm's model, from its parameters to its URDF.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from estim.errors import InvalidInputError
from estim.typing import FloatArray

URDF_PATH = Path(__file__).resolve().parent.parent / "assets" / "irb2000" / "irb2000.urdf"
ROBOT_NAME = "irb2000_catcher"
BASE_LINK = "base_link"
CAPTURE_LINK = "capture_point"
FLANGE_LINK = "link6"
JOINT_NAMES = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6")

_STEEL_GREY = (0.85, 0.55, 0.10, 1.0)  # ABB orange-ish
_DARK = (0.25, 0.25, 0.25, 1.0)
_CUP = (0.10, 0.30, 0.80, 1.0)


# ---------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class JointLimit:
    """Limits of one revolute joint.

    Parameters
    ----------
    lower_rad, upper_rad : float
        Position range [rad], lower < upper.
    velocity_radps : float
        Speed limit [rad/s], > 0 (the motor's ``maxVelocity`` in pybullet).
    effort_nm : float
        Torque limit [N m], > 0 (the motor's ``force`` in pybullet).
    acceleration_radps2 : float
        Acceleration limit [rad/s^2] of the joint's reference trajectory
        (`CatchingArm.advance`); URDF has no field for it, so it lives here.
    """

    lower_rad: float
    upper_rad: float
    velocity_radps: float
    effort_nm: float
    acceleration_radps2: float = 20.0

    def __post_init__(self) -> None:
        values = (self.lower_rad, self.upper_rad, self.velocity_radps, self.effort_nm)
        if not all(math.isfinite(v) for v in values):
            raise InvalidInputError(f"JointLimit values must be finite, got {values}")
        if not self.lower_rad < self.upper_rad:
            raise InvalidInputError(f"JointLimit needs lower_rad < upper_rad, got {self.lower_rad}, {self.upper_rad}")
        if not (math.isfinite(self.acceleration_radps2) and self.acceleration_radps2 > 0.0):
            raise InvalidInputError(f"JointLimit acceleration must be finite and > 0, got {self.acceleration_radps2}")
        if self.velocity_radps <= 0.0 or self.effort_nm <= 0.0:
            raise InvalidInputError(f"JointLimit velocity and effort must be > 0, got {self.velocity_radps}, "
                                    f"{self.effort_nm}")

    @classmethod
    def degrees(cls, lower_deg: float, upper_deg: float, velocity_degps: float, effort_nm: float,
                acceleration_degps2: float = 1200.0) -> JointLimit:
        """Limits given in degrees (the table's units), converted once."""
        return cls(math.radians(lower_deg), math.radians(upper_deg), math.radians(velocity_degps), float(effort_nm),
                   math.radians(acceleration_degps2))


def _default_limits() -> tuple[JointLimit, ...]:
    return (
        # range [deg], speed [deg/s], torque [N m], acceleration [deg/s^2] (our choices, documented)
        JointLimit.degrees(-179.0, 179.0, 150.0, 2000.0, 1200.0),
        JointLimit.degrees(-100.0, 100.0, 150.0, 2500.0, 1200.0),
        JointLimit.degrees(-120.0, 70.0, 150.0, 1200.0, 1200.0),
        JointLimit.degrees(-200.0, 200.0, 300.0, 200.0, 3000.0),
        JointLimit.degrees(-120.0, 120.0, 300.0, 200.0, 3000.0),
        JointLimit.degrees(-300.0, 300.0, 400.0, 100.0, 3000.0),
    )


@dataclass(frozen=True)
class ArmParameters:
    """Geometry, limits and tool of the catching arm (base frame, metres, radians).

    Parameters
    ----------
    pedestal_height_m : float
        The robot's mounting plate above the floor [m] (a pedestal, so that the
        whole tennis catch region is reachable; the base frame stays on the floor).
    column_height_m : float
        Height of axis 1's bearing (top of the fixed foot) above the mounting plate [m].
    shoulder_height_m : float
        Axis 2 above the mounting plate [m]; d1 = pedestal + this, from the floor.
    shoulder_offset_m : float
        a1: axis 2 ahead of axis 1 (along base x at q1 = 0) [m].
    upper_arm_m : float
        a2: axis 2 to axis 3 (vertical at q2 = 0) [m].
    elbow_offset_m : float
        a3: the forearm axis above axis 3 [m].
    forearm_m : float
        d4: axis 3 to the wrist centre along the forearm [m].
    forearm_roll_at_m : float
        Where axis 4's bearing sits along the forearm, from axis 3 [m]
        (changes the link split, not the kinematics).
    wrist_to_flange_m : float
        d6: wrist centre to the flange [m].
    tool_length_m : float
        Flange to the capture point along the tool axis [m] (the thesis's
        gripper_length, 350 mm, eq. 8.19 context).
    cup_inner_radius_m, cup_depth_m, cup_wall_m : float
        The catching cup: inner radius, depth and wall thickness [m]; the
        capture point is on the axis at mid-depth.
    cup_segments : int
        Number of boxes that make the cup's ring wall.
    limits : tuple of 6 JointLimit
        Per-axis limits.
    q_ready_rad : tuple of 6 float
        The ready pose [rad] (see `sim.robot.kinematics.READY_TARGET_WORLD`).
    """

    pedestal_height_m: float = 0.50
    column_height_m: float = 0.20
    shoulder_height_m: float = 0.75
    shoulder_offset_m: float = 0.0
    upper_arm_m: float = 0.71
    elbow_offset_m: float = 0.0
    forearm_m: float = 0.85
    forearm_roll_at_m: float = 0.35
    wrist_to_flange_m: float = 0.10
    tool_length_m: float = 0.35
    cup_inner_radius_m: float = 0.06
    cup_depth_m: float = 0.12
    cup_wall_m: float = 0.008
    cup_segments: int = 12
    limits: tuple[JointLimit, ...] = field(default_factory=_default_limits)
    # The middle of each joint's range over the IK solutions of the tennis
    # catch region (4500 sampled crossings, drag-free and with drag; joint 6
    # at 0): it puts the cup 9 cm in front of the nominal crossing, 3 deg off
    # facing that ball, and halves the worst move. Checked by tests/sim/test_robot.py.
    q_ready_rad: tuple[float, ...] = (-0.4796, 0.4082, -0.1163, -1.2868, -1.2785, 0.0)

    def __post_init__(self) -> None:
        lengths = ("pedestal_height_m", "column_height_m", "shoulder_height_m", "upper_arm_m", "forearm_m",
                   "forearm_roll_at_m", "wrist_to_flange_m", "tool_length_m", "cup_inner_radius_m", "cup_depth_m", "cup_wall_m")
        for name in lengths:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise InvalidInputError(f"ArmParameters.{name} must be a finite number > 0, got {v!r}")
        for name in ("shoulder_offset_m", "elbow_offset_m"):
            if not math.isfinite(getattr(self, name)):
                raise InvalidInputError(f"ArmParameters.{name} must be finite")
        if self.column_height_m >= self.shoulder_height_m:
            raise InvalidInputError("ArmParameters.column_height_m must be below shoulder_height_m")
        if self.forearm_roll_at_m >= self.forearm_m:
            raise InvalidInputError("ArmParameters.forearm_roll_at_m must be less than forearm_m")
        if self.cup_depth_m / 2.0 >= self.tool_length_m:
            raise InvalidInputError("ArmParameters.cup_depth_m must be less than twice tool_length_m")
        if len(self.limits) != 6 or not all(isinstance(lim, JointLimit) for lim in self.limits):
            raise InvalidInputError("ArmParameters.limits must be six JointLimit")
        if len(self.q_ready_rad) != 6:
            raise InvalidInputError("ArmParameters.q_ready_rad must have six entries")
        if not isinstance(self.cup_segments, int) or self.cup_segments < 6:
            raise InvalidInputError("ArmParameters.cup_segments must be an integer >= 6")

    # ------------------------------------------------------------------ derived
    @property
    def lower_rad(self) -> FloatArray:
        """Lower joint limits, shape (6,) [rad]."""
        return np.array([lim.lower_rad for lim in self.limits])

    @property
    def upper_rad(self) -> FloatArray:
        """Upper joint limits, shape (6,) [rad]."""
        return np.array([lim.upper_rad for lim in self.limits])

    @property
    def velocity_radps(self) -> FloatArray:
        """Joint speed limits, shape (6,) [rad/s]."""
        return np.array([lim.velocity_radps for lim in self.limits])

    @property
    def acceleration_radps2(self) -> FloatArray:
        """Joint acceleration limits of the reference trajectory, shape (6,) [rad/s^2]."""
        return np.array([lim.acceleration_radps2 for lim in self.limits])

    @property
    def effort_nm(self) -> FloatArray:
        """Joint torque limits, shape (6,) [N m]."""
        return np.array([lim.effort_nm for lim in self.limits])

    @property
    def shoulder_z_m(self) -> float:
        """d1: axis 2 above the floor (the base frame's origin) [m]."""
        return self.pedestal_height_m + self.shoulder_height_m

    @property
    def capture_from_wrist_m(self) -> float:
        """Wrist centre to the capture point along the tool axis [m]: d6 + tool."""
        return self.wrist_to_flange_m + self.tool_length_m

    @property
    def forearm_link_m(self) -> float:
        """Distance from axis 3 to the wrist centre [m]: sqrt(d4^2 + a3^2)."""
        return math.hypot(self.forearm_m, self.elbow_offset_m)

    @property
    def reach_wrist_m(self) -> float:
        """Largest distance from axis 2 to the wrist centre [m] (arm stretched)."""
        return self.upper_arm_m + self.forearm_link_m


# ---------------------------------------------------------------------- primitives
@dataclass(frozen=True)
class Box:
    """A solid box in its link's frame: full edge lengths (3,) [m], centre [m], rpy [rad], mass [kg]."""

    size_m: tuple[float, float, float]
    xyz_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float]
    mass_kg: float

    def inertia_com(self) -> FloatArray:
        """Inertia about its centre in its own axes, (3, 3) [kg m^2]: m/12 (b^2 + c^2), ..."""
        a, b, c = self.size_m
        m = self.mass_kg
        return np.diag([m * (b * b + c * c), m * (a * a + c * c), m * (a * a + b * b)]) / 12.0


@dataclass(frozen=True)
class Cylinder:
    """A solid cylinder along its local z: radius, length [m], centre [m], rpy [rad], mass [kg]."""

    radius_m: float
    length_m: float
    xyz_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float]
    mass_kg: float

    def inertia_com(self) -> FloatArray:
        """Inertia about its centre in its own axes, (3, 3) [kg m^2]: m (3 r^2 + h^2)/12, m r^2/2."""
        r, h, m = self.radius_m, self.length_m, self.mass_kg
        side = m * (3.0 * r * r + h * h) / 12.0
        return np.diag([side, side, 0.5 * m * r * r])


Primitive = Box | Cylinder


def rpy_matrix(rpy_rad: tuple[float, float, float] | FloatArray) -> FloatArray:
    """URDF fixed-axis roll-pitch-yaw as a rotation (3, 3): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = (float(v) for v in rpy_rad)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


@dataclass(frozen=True)
class Inertial:
    """Mass properties of a link in its frame: mass [kg], centre of mass (3,) [m], inertia about it (3, 3) [kg m^2]."""

    mass_kg: float
    com_m: tuple[float, float, float]
    inertia_kgm2: tuple[tuple[float, float, float], ...]


def composite_inertial(parts: tuple[Primitive, ...]) -> Inertial:
    """Mass, centre of mass and inertia (about the COM, link axes) of rigid solids.

    I = sum_i R_i I_i R_i^T + m_i (|d_i|^2 E - d_i d_i^T), d_i = c_i - c (parallel-axis theorem).
    """
    masses = np.array([p.mass_kg for p in parts])
    centres = np.array([p.xyz_m for p in parts], dtype=float)
    mass = float(masses.sum())
    com = (masses[:, None] * centres).sum(axis=0) / mass
    inertia = np.zeros((3, 3))
    for part, m, c in zip(parts, masses, centres):
        R = rpy_matrix(part.rpy_rad)
        d = c - com
        inertia += R @ part.inertia_com() @ R.T + m * (d @ d * np.eye(3) - np.outer(d, d))
    inertia = 0.5 * (inertia + inertia.T)
    return Inertial(mass, tuple(float(v) for v in com), tuple(tuple(float(v) for v in row) for row in inertia))


# ---------------------------------------------------------------------- tables
@dataclass(frozen=True)
class LinkSpec:
    """One URDF link: name, solids (visual = collision), colour and derived mass properties."""

    name: str
    parts: tuple[Primitive, ...]
    rgba: tuple[float, float, float, float]
    inertial: Inertial


@dataclass(frozen=True)
class JointSpec:
    """One URDF joint: parent-to-child origin (xyz [m], rpy [rad]) and, if revolute, its axis and limits.

    The child frame is T_parent_child(q) = Trans(xyz) Rot(rpy) Rot(axis, q).
    """

    name: str
    kind: str  # "revolute" | "fixed"
    parent: str
    child: str
    xyz_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float]
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    limit: JointLimit | None = None


_ALONG_X = (0.0, math.pi / 2.0, 0.0)  # rpy that turns a cylinder's z onto the link's x
_ALONG_Y = (math.pi / 2.0, 0.0, 0.0)  # ... onto the link's y


def joint_table(params: ArmParameters) -> tuple[JointSpec, ...]:
    """The arm's joints, base to capture point, as URDF origins (used by the URDF and by FK)."""
    p = params
    lim = p.limits
    x_axis, y_axis, z_axis = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
    zero = (0.0, 0.0, 0.0)
    return (
        JointSpec("joint1", "revolute", BASE_LINK, "link1", (0.0, 0.0, p.pedestal_height_m + p.column_height_m), zero,
                  z_axis, lim[0]),
        JointSpec("joint2", "revolute", "link1", "link2",
                  (p.shoulder_offset_m, 0.0, p.shoulder_height_m - p.column_height_m), zero, y_axis, lim[1]),
        JointSpec("joint3", "revolute", "link2", "link3", (0.0, 0.0, p.upper_arm_m), zero, y_axis, lim[2]),
        JointSpec("joint4", "revolute", "link3", "link4", (p.forearm_roll_at_m, 0.0, p.elbow_offset_m), zero,
                  x_axis, lim[3]),
        JointSpec("joint5", "revolute", "link4", "link5", (p.forearm_m - p.forearm_roll_at_m, 0.0, 0.0), zero,
                  y_axis, lim[4]),
        JointSpec("joint6", "revolute", "link5", "link6", (p.wrist_to_flange_m, 0.0, 0.0), zero, x_axis, lim[5]),
        # The capture frame: z along the tool axis (flange x), the cup's opening.
        JointSpec("capture_joint", "fixed", "link6", CAPTURE_LINK, (p.tool_length_m, 0.0, 0.0), _ALONG_X),
    )


def _cup_parts(p: ArmParameters) -> tuple[Primitive, ...]:
    """Flange, stem, bottom and ring wall of the catching cup, in the flange frame (tool axis = x)."""
    bottom_x = p.tool_length_m - 0.5 * p.cup_depth_m
    rho = p.cup_inner_radius_m + 0.5 * p.cup_wall_m
    n = p.cup_segments
    # Tangential width so that neighbouring wall boxes touch on the outside.
    width = 2.0 * (p.cup_inner_radius_m + p.cup_wall_m) * math.tan(math.pi / n)
    ring_mass = 0.30 / n
    parts: list[Primitive] = [
        Cylinder(0.05, 0.02, (0.01, 0.0, 0.0), _ALONG_X, 0.6),  # flange plate
        Cylinder(0.02, bottom_x - 0.02 - p.cup_wall_m, (0.5 * (0.02 + bottom_x - p.cup_wall_m), 0.0, 0.0),
                 _ALONG_X, 0.35),  # stem
        Cylinder(p.cup_inner_radius_m + p.cup_wall_m, p.cup_wall_m, (bottom_x - 0.5 * p.cup_wall_m, 0.0, 0.0),
                 _ALONG_X, 0.12),  # bottom
    ]
    for k in range(n):
        theta = 2.0 * math.pi * k / n
        # Rolled by theta about x: the box's y is radial, its z tangential.
        parts.append(Box((p.cup_depth_m, p.cup_wall_m, width),
                         (bottom_x + 0.5 * p.cup_depth_m, rho * math.cos(theta), rho * math.sin(theta)),
                         (theta, 0.0, 0.0), ring_mass))
    return tuple(parts)


def link_table(params: ArmParameters) -> tuple[LinkSpec, ...]:
    """The arm's links (frames as in `joint_table`), with masses of tens of kg for the big links."""
    p = params
    upper = p.upper_arm_m
    f_rear = p.forearm_roll_at_m
    f_front = p.forearm_m - p.forearm_roll_at_m
    zero = (0.0, 0.0, 0.0)
    shoulder_z = p.shoulder_height_m - p.column_height_m
    a3 = p.elbow_offset_m
    raw: tuple[tuple[str, tuple[Primitive, ...], tuple[float, float, float, float]], ...] = (
        (BASE_LINK, (
            Cylinder(0.30, p.pedestal_height_m, (0.0, 0.0, 0.5 * p.pedestal_height_m), zero, 300.0),  # pedestal
            Cylinder(0.32, p.column_height_m, (0.0, 0.0, p.pedestal_height_m + 0.5 * p.column_height_m), zero, 200.0),
        ), _DARK),
        ("link1", (
            Cylinder(0.20, shoulder_z - 0.12, (0.0, 0.0, 0.5 * (shoulder_z - 0.12)), zero, 45.0),  # column
            Box((0.30, 0.40, 0.24), (p.shoulder_offset_m, 0.0, shoulder_z), zero, 30.0),  # shoulder housing
        ), _STEEL_GREY),
        ("link2", (
            Box((0.14, 0.16, upper + 0.16), (0.0, 0.0, 0.5 * upper), zero, 38.0),  # upper arm
        ), _STEEL_GREY),
        ("link3", (
            Cylinder(0.11, 0.24, zero, _ALONG_Y, 14.0),  # elbow housing
            Box((0.22, 0.18, 0.18), (-0.17, 0.0, a3), zero, 12.0),  # axis-4 motor / counterweight
            Cylinder(0.075, f_rear, (0.5 * f_rear, 0.0, a3), _ALONG_X, 8.0),  # rear forearm tube
        ), _STEEL_GREY),
        ("link4", (
            Cylinder(0.065, f_front - 0.05, (0.5 * (f_front - 0.05), 0.0, 0.0), _ALONG_X, 9.0),  # front tube
        ), _STEEL_GREY),
        ("link5", (
            Cylinder(0.06, 0.15, zero, _ALONG_Y, 3.5),  # wrist housing
            Cylinder(0.045, p.wrist_to_flange_m, (0.5 * p.wrist_to_flange_m, 0.0, 0.0), _ALONG_X, 1.0),
        ), _DARK),
        ("link6", _cup_parts(p), _CUP),
    )
    links = [LinkSpec(name, parts, rgba, composite_inertial(parts)) for name, parts, rgba in raw]
    # The capture point: a marker frame, no geometry; a token mass keeps pybullet from defaulting it.
    marker = Inertial(1e-3, zero, ((1e-7, 0.0, 0.0), (0.0, 1e-7, 0.0), (0.0, 0.0, 1e-7)))
    links.append(LinkSpec(CAPTURE_LINK, (), _CUP, marker))
    return tuple(links)


# ---------------------------------------------------------------------- URDF
def _fmt(values: tuple[float, ...] | FloatArray) -> str:
    """Numbers as URDF text; |v| < 1e-12 (rounding residue, e.g. cos(pi/2)) is written as 0."""
    return " ".join(f"{float(v):.10g}" if abs(float(v)) > 1e-12 else "0" for v in values)


def _geometry(parent: ET.Element, part: Primitive) -> None:
    geometry = ET.SubElement(parent, "geometry")
    if isinstance(part, Box):
        ET.SubElement(geometry, "box", size=_fmt(part.size_m))
    else:
        ET.SubElement(geometry, "cylinder", radius=f"{part.radius_m:.10g}", length=f"{part.length_m:.10g}")


def urdf_xml(params: ArmParameters | None = None) -> str:
    """The arm as URDF text (the content of ``sim/assets/irb2000/irb2000.urdf`` for the defaults)."""
    p = ArmParameters() if params is None else params
    robot = ET.Element("robot", name=ROBOT_NAME)
    robot.append(ET.Comment(" Generated by sim.robot.model.write_urdf() from ArmParameters: do not edit by hand. "))
    for link in link_table(p):
        el = ET.SubElement(robot, "link", name=link.name)
        inertial = ET.SubElement(el, "inertial")
        ET.SubElement(inertial, "origin", xyz=_fmt(link.inertial.com_m), rpy="0 0 0")
        ET.SubElement(inertial, "mass", value=f"{link.inertial.mass_kg:.10g}")
        (ixx, ixy, ixz), (_, iyy, iyz), (_, _, izz) = link.inertial.inertia_kgm2
        ET.SubElement(inertial, "inertia", ixx=_fmt((ixx,)), ixy=_fmt((ixy,)), ixz=_fmt((ixz,)), iyy=_fmt((iyy,)),
                      iyz=_fmt((iyz,)), izz=_fmt((izz,)))
        for i, part in enumerate(link.parts):
            visual = ET.SubElement(el, "visual")
            ET.SubElement(visual, "origin", xyz=_fmt(part.xyz_m), rpy=_fmt(part.rpy_rad))
            _geometry(visual, part)
            material = ET.SubElement(visual, "material", name=f"{link.name}_{i}")
            ET.SubElement(material, "color", rgba=_fmt(link.rgba))
            collision = ET.SubElement(el, "collision")
            ET.SubElement(collision, "origin", xyz=_fmt(part.xyz_m), rpy=_fmt(part.rpy_rad))
            _geometry(collision, part)
    for joint in joint_table(p):
        el = ET.SubElement(robot, "joint", name=joint.name, type=joint.kind)
        ET.SubElement(el, "parent", link=joint.parent)
        ET.SubElement(el, "child", link=joint.child)
        ET.SubElement(el, "origin", xyz=_fmt(joint.xyz_m), rpy=_fmt(joint.rpy_rad))
        if joint.kind == "revolute":
            assert joint.limit is not None
            ET.SubElement(el, "axis", xyz=_fmt(joint.axis))
            ET.SubElement(el, "limit", lower=f"{joint.limit.lower_rad:.10g}", upper=f"{joint.limit.upper_rad:.10g}",
                          velocity=f"{joint.limit.velocity_radps:.10g}", effort=f"{joint.limit.effort_nm:.10g}")
    ET.indent(robot, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def write_urdf(path: str | Path = URDF_PATH, params: ArmParameters | None = None) -> Path:
    """Write `urdf_xml(params)` to `path` (default: the shipped asset) and return the path."""
    from estim.io.atomic import write_text_atomic

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    return write_text_atomic(out, urdf_xml(params), overwrite=True, what="URDF")

