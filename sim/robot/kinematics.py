"""Forward and inverse kinematics of the catching arm, in numpy.

Forward kinematics composes the URDF joint origins of `sim.robot.model.joint_table`
(the table the shipped URDF is written from), so it agrees with pybullet's
``getLinkState`` to rounding (tests: <= 1e-6 m).

Inverse kinematics is analytic (Pieper's decoupling for a spherical wrist):
the target capture point p and the cup axis a give the wrist centre
``p_w = p - (d6 + tool) a``; axes 1-3 place p_w (2 shoulder x 2 elbow
branches), axes 4-5 turn the flange's x axis onto a (2 wrist branches), and
axis 6 is the roll about the cup axis, free (kept at the seed) or fixed by a
full target rotation. Every branch is checked against the joint limits (joints
4 and 6 also at +-2 pi) and then by forward kinematics; the branch that the
slowest joint reaches soonest from the seed wins. A target with no branch
inside the limits comes back with ``reachable=False`` and the reason: it is
never clipped or forced.

Frames
------
``T_world_base`` (4, 4) maps base points to world, p_world = T_world_base @ p_base.
The thesis's robot (Lund 2002, eq. 4.5) stands at (-4, 0, 0), "rotated 25
degrees from the negative x-axis towards the negative y-axis": the printed
rotation [[0.9064, 0.4233, 0], [-0.4233, 0.9064, 0], [0, 0, 1]] has the base's
x axis (its first column) at (0.906, -0.423, 0) in world, i.e. Rz(-25 deg): the
robot faces the thrower (+x) turned 25 deg towards -y, where the throws cross
its catch plane x = -3 m. The printed entries are rounded (0.4233 is
sin 25.04 deg, 0.9064 is cos 24.98 deg; the matrix is off orthonormal by 8e-4),
so `lund2002_T_world_base` uses exact cos / sin of 25 deg.

The capture frame's z axis is the cup axis, pointing out of the cup's opening;
to catch, it points against the ball's velocity (thesis eq. 8.19 fixes the
gripper's z axis to world +x instead; pass ``approach_world=(1, 0, 0)`` for that).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estim.errors import InvalidInputError
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float_array
from sim.robot.model import CAPTURE_LINK, ArmParameters, JointSpec, joint_table, rpy_matrix

#: Lund 2002 eq. 4.5: base position [m] and rotation about z [rad].
LUND2002_BASE_POSITION_M = (-4.0, 0.0, 0.0)
LUND2002_BASE_YAW_RAD = math.radians(-25.0)
#: The tennis scenario's nominal crossing of the catch plane x = -3 m (drag-free
#: model, t = 0.476 s) and the cup axis facing that ball. The ready pose
#: (`ArmParameters.q_ready_rad`) holds the cup 9 cm in front of it.
READY_TARGET_WORLD = (-3.0, -0.75, 1.6724238)
READY_APPROACH_WORLD = (0.96044643, 0.24011161, 0.14102861)

_WRIST_SINGULAR = 1e-9  # |sin q5| below this: axes 4 and 6 aligned
_FK_CHECK_M = 1e-6  # an analytic solution must reproduce the target this well


def lund2002_T_world_base() -> FloatArray:
    """The thesis's robot base pose (eq. 4.5, Lund 2002) as T_world_base (4, 4), exact 25 deg."""
    return make_T_world_base(LUND2002_BASE_POSITION_M, LUND2002_BASE_YAW_RAD)


def make_T_world_base(position_m: ArrayLike, yaw_rad: float) -> FloatArray:
    """T_world_base (4, 4) for a base at `position_m` (3,) [m] turned `yaw_rad` [rad] about world z."""
    p = as_float_array(position_m, "position_m", (3,))
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = p
    return T


def check_transform(T: ArrayLike, name: str) -> FloatArray:
    """`T` as a (4, 4) float array, refused unless it is a rigid transform (named `name` in the error)."""
    arr = as_float_array(T, name, (4, 4))
    R = arr[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0 or not np.allclose(arr[3], [0, 0, 0, 1]):
        raise InvalidInputError(f"{name} must be a rigid transform (orthonormal, det +1, last row 0 0 0 1)")
    return arr


def _axis_rotation(axis: tuple[float, float, float], angle: float) -> FloatArray:
    """Rotation (3, 3) by `angle` [rad] about the unit `axis` (Rodrigues)."""
    k = np.asarray(axis, dtype=float)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def _joint_transform(joint: JointSpec, q: float) -> FloatArray:
    """T_parent_child (4, 4) = Trans(xyz) Rot(rpy) Rot(axis, q), the URDF joint convention."""
    T = np.eye(4)
    R = rpy_matrix(joint.rpy_rad)
    if joint.kind == "revolute":
        R = R @ _axis_rotation(joint.axis, q)
    T[:3, :3] = R
    T[:3, 3] = joint.xyz_m
    return T


def _check_q(q_rad: ArrayLike, name: str = "q_rad") -> FloatArray:
    return as_float_array(q_rad, name, (6,))


def link_transforms(q_rad: ArrayLike, params: ArmParameters | None = None) -> dict[str, FloatArray]:
    """T_base_link (4, 4) of every URDF link (frames at the joint origins) for joints `q_rad` (6,) [rad]."""
    p = ArmParameters() if params is None else params
    q = _check_q(q_rad)
    frames = {"base_link": np.eye(4)}
    i = 0
    for joint in joint_table(p):
        angle = 0.0
        if joint.kind == "revolute":
            angle, i = float(q[i]), i + 1
        frames[joint.child] = frames[joint.parent] @ _joint_transform(joint, angle)
    return frames


def forward_kinematics(
    q_rad: ArrayLike, params: ArmParameters | None = None, T_world_base: ArrayLike | None = None
) -> FloatArray:
    """The capture frame for joints `q_rad` (6,) [rad].

    Returns
    -------
    array, shape (4, 4)
        T_world_capture (T_base_capture when `T_world_base` is None): column 3 is
        the capture point [m], column 2 the cup axis.
    """
    T = link_transforms(q_rad, params)[CAPTURE_LINK]
    if T_world_base is not None:
        T = check_transform(T_world_base, "T_world_base") @ T
    return T


# ---------------------------------------------------------------------- inverse kinematics
@dataclass(frozen=True)
class IKResult:
    """An inverse-kinematics answer.

    Attributes
    ----------
    q_rad : array, shape (6,)
        Joint angles [rad]. When unreachable: the best branch found (violating
        a joint limit), or NaN where no arm geometry reaches the point. Never
        clipped into the limits.
    reachable : bool
        True iff `q_rad` is inside the joint limits and its forward kinematics
        reproduces the target (position within 1e-6 m).
    position_error_m : float
        |FK(q) - target| [m] (NaN without a solution).
    orientation_error_rad : float
        Angle [rad] between the achieved and the asked cup axis (roll free) or
        of the rotation between the achieved and the asked frame (roll fixed).
    reason : str
        Why it is unreachable; empty when reachable.
    """

    q_rad: FloatArray
    reachable: bool
    position_error_m: float
    orientation_error_rad: float
    reason: str = ""

    def __post_init__(self) -> None:
        self.q_rad.setflags(write=False)


def _angle_choices(angle: float, lower: float, upper: float, seed: float) -> list[float]:
    """`angle` + 2 pi k inside [lower, upper], nearest `seed` first; [angle] itself when none fits."""
    inside = [angle + 2.0 * math.pi * k for k in range(-3, 4)
              if lower - 1e-12 <= angle + 2.0 * math.pi * k <= upper + 1e-12]
    return sorted(inside, key=lambda a: abs(a - seed)) or [angle]


def _limit_violation(q: FloatArray, p: ArmParameters) -> tuple[float, int]:
    """(largest excess over a joint limit [rad], joint index), (0, -1) when inside."""
    excess = np.maximum(p.lower_rad - q, q - p.upper_rad)
    i = int(np.argmax(excess))
    return (float(excess[i]), i) if excess[i] > 1e-12 else (0.0, -1)


def _arm_branches(p_w_base: FloatArray, p: ArmParameters) -> tuple[list[tuple[float, float, float]], str]:
    """Axes 1-3 placing the wrist centre `p_w_base` (3,) [m, base]: up to 4 branches and, if none, why."""
    x, y, z = p_w_base
    a2, L3 = p.upper_arm_m, p.forearm_link_m
    beta = math.atan2(p.elbow_offset_m, p.forearm_m)
    horizontal = math.hypot(x, y)
    q1_front = math.atan2(y, x) if horizontal > 1e-12 else 0.0
    branches: list[tuple[float, float, float]] = []
    reason = ""
    for q1, r_plane in ((q1_front, horizontal), (q1_front + math.pi, -horizontal)):
        q1 = math.atan2(math.sin(q1), math.cos(q1))
        r = r_plane - p.shoulder_offset_m
        s = z - p.shoulder_z_m
        D2 = r * r + s * s
        c = (D2 - a2 * a2 - L3 * L3) / (2.0 * a2 * L3)  # law of cosines: cos(angle between the arms)
        if c > 1.0 + 1e-12:
            reason = (f"beyond reach: the wrist centre is {math.sqrt(D2):.3f} m from axis 2, "
                      f"the arm reaches {a2 + L3:.3f} m")
            continue
        if c < -1.0 - 1e-12:
            reason = (f"too close: the wrist centre is {math.sqrt(D2):.3f} m from axis 2, "
                      f"the arm folds to {abs(a2 - L3):.3f} m")
            continue
        c = min(1.0, max(-1.0, c))
        for delta in (-math.acos(c), math.acos(c)):  # elbow up, elbow down
            alpha1 = math.atan2(s, r) - math.atan2(L3 * math.sin(delta), a2 + L3 * math.cos(delta))
            q2 = math.pi / 2.0 - alpha1
            q3 = beta - math.pi / 2.0 - delta
            branches.append((q1, math.atan2(math.sin(q2), math.cos(q2)), math.atan2(math.sin(q3), math.cos(q3))))
    return branches, reason


def _wrist_branches(R_3_6: FloatArray | None, a_3: FloatArray, q4_seed: float, q6_seed: float,
                    ) -> list[tuple[float, float, float]]:
    """Axes 4-6 as X-Y-X Euler angles, R_3_6 = Rx(q4) Ry(q5) Rx(q6), both signs of q5.

    With `R_3_6` None only the flange x axis `a_3` (3,) (link-3 frame) is
    prescribed: x6 = Rx(q4) Ry(q5) e_x = (c5, s4 s5, -c4 s5), and q6 = `q6_seed`.
    """
    c5 = min(1.0, max(-1.0, float(a_3[0])))
    q5 = math.acos(c5)
    s5 = math.sin(q5)
    out: list[tuple[float, float, float]] = []
    if s5 < _WRIST_SINGULAR:  # axes 4 and 6 aligned: only q4 + q6 (or q4 - q6) counts
        q4 = q4_seed
        if R_3_6 is None:
            return [(q4, q5, q6_seed)]
        total = math.atan2(R_3_6[2, 1], R_3_6[1, 1])  # R = Rx(q4 +- q6) Ry(0 or pi)
        q6 = total - q4 if c5 > 0 else q4 - total
        return [(q4, q5, q6)]
    for sign in (1.0, -1.0):
        q4 = math.atan2(sign * a_3[1], -sign * a_3[2])
        if R_3_6 is None:
            q6 = q6_seed
        else:
            q6 = math.atan2(sign * R_3_6[0, 1], sign * R_3_6[0, 2])
        out.append((q4, sign * q5, q6))
    return out


def _rotation_angle(R: FloatArray) -> float:
    return math.acos(min(1.0, max(-1.0, 0.5 * (np.trace(R) - 1.0))))


def _unit(v: ArrayLike, name: str) -> FloatArray:
    arr = as_float_array(v, name, (3,))
    n = float(np.linalg.norm(arr))
    if n < 1e-9:
        raise InvalidInputError(f"{name} must be a non-zero direction, got {arr}")
    return arr / n


def inverse_kinematics(
    p_world: ArrayLike,
    approach_world: ArrayLike | None = None,
    *,
    R_world_capture: ArrayLike | None = None,
    params: ArmParameters | None = None,
    T_world_base: ArrayLike | None = None,
    q_seed_rad: ArrayLike | None = None,
) -> IKResult:
    """Joint angles that put the capture point at `p_world` with the cup facing a direction.

    Parameters
    ----------
    p_world : array, shape (3,)
        Target capture point [m] in world (in base when `T_world_base` is None).
    approach_world : array, shape (3,), optional
        Direction of the cup axis (out of the opening), world; normalised here.
        Roll about it is free: joint 6 keeps the seed's angle.
    R_world_capture : array, shape (3, 3), optional
        Full target orientation of the capture frame instead (roll fixed).
        Give exactly one of `approach_world` and `R_world_capture`.
    params : ArmParameters, optional
        The arm (defaults).
    T_world_base : array, shape (4, 4), optional
        The base pose; None means targets are given in the base frame.
    q_seed_rad : array, shape (6,), optional
        Current joints [rad] (default: the ready pose): picks the branch the
        slowest joint reaches soonest, the 2 pi turn of joints 4 and 6, the
        roll, and q4 at the wrist singularity.

    Returns
    -------
    IKResult
        Flagged ``reachable=False`` with a reason when the point is out of
        reach or every branch violates a joint limit.
    """
    p = ArmParameters() if params is None else params
    if (approach_world is None) == (R_world_capture is None):
        raise InvalidInputError("give exactly one of approach_world and R_world_capture")
    T_wb = np.eye(4) if T_world_base is None else check_transform(T_world_base, "T_world_base")
    R_bw = T_wb[:3, :3].T
    p_base = R_bw @ (as_float_array(p_world, "p_world", (3,)) - T_wb[:3, 3])
    R_base_cap: FloatArray | None = None
    if R_world_capture is not None:
        R_wc = as_float_array(R_world_capture, "R_world_capture", (3, 3))
        if not np.allclose(R_wc.T @ R_wc, np.eye(3), atol=1e-9) or np.linalg.det(R_wc) < 0:
            raise InvalidInputError("R_world_capture must be a rotation matrix")
        R_base_cap = R_bw @ R_wc
        a_base = R_base_cap[:, 2]
    else:
        a_base = R_bw @ _unit(approach_world, "approach_world")  # type: ignore[arg-type]
    seed = np.asarray(p.q_ready_rad, dtype=float) if q_seed_rad is None else _check_q(q_seed_rad, "q_seed_rad")

    # Pieper: the wrist centre sits d6 + tool behind the capture point on the cup axis.
    p_w = p_base - p.capture_from_wrist_m * a_base
    arms, reason = _arm_branches(p_w, p)
    if not arms:
        nan = np.full(6, np.nan)
        return IKResult(nan, False, math.nan, math.nan, reason)

    lower, upper, speed = p.lower_rad, p.upper_rad, p.velocity_radps
    # The capture frame relative to the flange: R_6_cap = Ry(pi/2) (model.joint_table).
    capture_joint = joint_table(p)[-1]
    R_6_cap = rpy_matrix(capture_joint.rpy_rad)
    candidates: list[FloatArray] = []
    for q1, q2, q3 in arms:
        R_base_3 = link_transforms([q1, q2, q3, 0.0, 0.0, 0.0], p)["link3"][:3, :3]
        a_3 = R_base_3.T @ a_base  # the flange x axis = the cup axis, in link 3
        R_3_6 = None if R_base_cap is None else R_base_3.T @ R_base_cap @ R_6_cap.T
        for q4, q5, q6 in _wrist_branches(R_3_6, a_3, float(seed[3]), float(seed[5])):
            per_joint = [_angle_choices(v, lower[i], upper[i], float(seed[i]))
                         for i, v in enumerate((q1, q2, q3, q4, q5, q6))]
            candidates.append(np.array([choices[0] for choices in per_joint]))

    def motion_time_s(q: FloatArray) -> float:
        return float(np.max(np.abs(q - seed) / speed))

    inside = [q for q in candidates if _limit_violation(q, p)[1] < 0]
    if inside:
        best = min(inside, key=motion_time_s)
    else:
        best = min(candidates, key=lambda q: _limit_violation(q, p)[0])
        excess, j = _limit_violation(best, p)
        reason = (f"no branch inside the joint limits: the best needs joint{j + 1} = {math.degrees(best[j]):.1f} deg, "
                  f"{math.degrees(excess):.1f} deg beyond its range "
                  f"[{math.degrees(lower[j]):.1f}, {math.degrees(upper[j]):.1f}] deg")

    # Check by forward kinematics (never trust the algebra).
    T_bc = forward_kinematics(best, p)
    pos_err = float(np.linalg.norm(T_bc[:3, 3] - p_base))
    if R_base_cap is None:
        ori_err = math.acos(min(1.0, max(-1.0, float(T_bc[:3, 2] @ a_base))))
    else:
        ori_err = _rotation_angle(T_bc[:3, :3].T @ R_base_cap)
    ok = bool(inside) and pos_err <= _FK_CHECK_M and ori_err <= 1e-6
    if inside and not ok:
        reason = f"forward kinematics check failed: {pos_err:.3g} m, {ori_err:.3g} rad"
    return IKResult(best, ok, pos_err, ori_err, "" if ok else reason)
