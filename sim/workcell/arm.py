"""The workcell's SCARA-type arm: geometry, kinematics, repeatability, and its pybullet body.

Valencia 1996, section 4: a SCARA-type UMI RT100 "of relatively low
repeatability (between 0.5 and 2 mm, depending on the axis)" carries two LEDs
at the end of its gripper. Here the arm is `sim/assets/rt100/rt100.urdf`
(read by `ArmGeometry.from_urdf`, so the URDF is the one source of the true
kinematics):

    joint       type        motor unit   range
    column      prismatic z  m            0 .. 0.9        (RT100: ~0.9 m travel)
    shoulder    revolute z   rad          +-2.6
    elbow       revolute z   rad          +-2.7           (0.35 m upper arm)
    wrist_yaw   revolute z   rad          +-3.1           (0.35 m forearm)

Motor coordinates of the network are ``q = (column [m], shoulder [rad], elbow
[rad])`` (dm = 3, the paper's positioning problem). The wrist is not a motor
coordinate: it is set to hold the gripper's heading in world at
``gripper_yaw_rad`` (``wrist = yaw - shoulder - elbow``), so the end point
(the LEDs' midpoint, 3 cm off the wrist axis on the cameras' side) keeps a
constant offset in world from the wrist axis. Joint vectors with the wrist are
``q4 = (column, shoulder, elbow, wrist)``.

The arm is a positioning device: `ArmBody.set_joints` puts the joints exactly
at the (noisy) achieved positions with ``resetJointState``; there is no motor
dynamics to simulate (the paper only ever measured the arm at rest).

Repeatability (`Repeatability`): the joints land at the commanded values plus
zero-mean Gaussian errors, drawn afresh at every move; the recorded motor
coordinates are the commanded ones (what the controller knows). Defaults give
about 1 mm RMS at the gripper.

The approximate model (`ArmGeometry.perturbed`) scales the link lengths (+2 %
upper arm, -2 % forearm by default) and shifts the column zero: it is what the
measuring procedure uses to move to the grid's Cartesian points (inverse
kinematics); neither the network nor the plant ever sees the true geometry.

One idea, so one module despite its length: the SCARA arm (geometry, kinematics, repeatability, body).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from sim.quiet import c_output_silenced

with c_output_silenced():
    import pybullet
from pybullet_utils.bullet_client import BulletClient

from estim.errors import GeometryError, InvalidInputError
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float_array, as_points, readonly_copy

__all__ = ["RT100_URDF", "ArmBody", "ArmGeometry", "Repeatability"]

#: The arm's URDF (shipped as package data of `sim`).
RT100_URDF = Path(__file__).resolve().parent.parent / "assets" / "rt100" / "rt100.urdf"

JOINT_NAMES = ("column", "shoulder", "elbow", "wrist_yaw")
LED_LINKS = ("led_a", "led_b")


def _xyz(elem: ET.Element | None) -> FloatArray:
    """The xyz of a URDF <origin> (zeros when absent); rpy must be zero."""
    if elem is None:
        return np.zeros(3)
    rpy = np.array([float(v) for v in elem.get("rpy", "0 0 0").split()])
    if np.any(np.abs(rpy) > 1e-12):
        raise InvalidInputError(f"URDF origin rpy must be zero in this arm model, got {rpy.tolist()}")
    return np.array([float(v) for v in elem.get("xyz", "0 0 0").split()])


@dataclass(frozen=True, eq=False)
class ArmGeometry:
    """Kinematics of the SCARA-type arm (all lengths [m], angles [rad], world z up).

    Parameters
    ----------
    base_world : array, shape (3,)
        Position of the base link's origin in world [m].
    shoulder_height_m : float
        Height of the shoulder joint above the base at column = 0 [m].
    l1_m, l2_m : float
        Upper arm (shoulder to elbow axis) and forearm (elbow to wrist axis) [m].
    elbow_dz_m, wrist_dz_m : float
        Vertical offsets of the elbow and wrist joints from the previous joint [m].
    led_gripper : array, shape (2, 3)
        LED centres in the gripper frame (origin on the wrist axis at the wrist
        joint, x along the LED line at wrist yaw 0) [m].
    led_radius_m : float
        LED sphere radius [m].
    column_limits_m : (float, float)
        Column travel [m].
    joint_limits_rad : array, shape (3, 2)
        (lower, upper) of shoulder, elbow, wrist [rad].
    elbow_sign : {+1, -1}
        Inverse-kinematics branch (sign of the elbow angle).
    shoulder_zero_rad : float
        Offset of the shoulder's zero [rad]: the arm's heading is shoulder + this.
    """

    base_world: FloatArray
    shoulder_height_m: float
    l1_m: float
    l2_m: float
    elbow_dz_m: float
    wrist_dz_m: float
    led_gripper: FloatArray
    led_radius_m: float
    column_limits_m: tuple[float, float]
    joint_limits_rad: FloatArray
    elbow_sign: int = 1
    shoulder_zero_rad: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "base_world", readonly_copy(as_float_array(self.base_world, "base_world", (3,))))
        object.__setattr__(self, "led_gripper", readonly_copy(as_float_array(self.led_gripper, "led_gripper", (2, 3))))
        object.__setattr__(self, "joint_limits_rad",
                           readonly_copy(as_float_array(self.joint_limits_rad, "joint_limits_rad", (3, 2))))
        for name in ("l1_m", "l2_m", "led_radius_m"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise InvalidInputError(f"ArmGeometry.{name} must be finite and > 0, got {v!r}")
        lo, hi = (float(v) for v in self.column_limits_m)
        if not lo < hi:
            raise InvalidInputError(f"column_limits_m must be (lower, upper) with lower < upper, got {self.column_limits_m}")
        object.__setattr__(self, "column_limits_m", (lo, hi))
        if self.elbow_sign not in (1, -1):
            raise InvalidInputError(f"elbow_sign must be +1 or -1, got {self.elbow_sign!r}")

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_urdf(cls, path: str | Path = RT100_URDF, base_world: ArrayLike = (0.0, 0.0, 0.0)) -> ArmGeometry:
        """Read the kinematics from a URDF with the joints of `JOINT_NAMES` and links `LED_LINKS`."""
        try:
            root = ET.parse(str(path)).getroot()
        except (OSError, ET.ParseError) as exc:
            raise InvalidInputError(f"cannot read the arm URDF {path}: {exc}") from None
        joints = {j.get("name"): j for j in root.iter("joint")}
        missing = [n for n in JOINT_NAMES + tuple(f"{led}_joint" for led in LED_LINKS) if n not in joints]
        if missing:
            raise InvalidInputError(f"arm URDF {path} lacks the joints {missing}")
        origin = {n: _xyz(j.find("origin")) for n, j in joints.items()}
        for n in JOINT_NAMES:
            axis = np.array([float(v) for v in joints[n].find("axis").get("xyz").split()])
            if not np.allclose(axis, [0, 0, 1]):
                raise InvalidInputError(f"arm URDF {path}: joint {n!r} must have axis (0, 0, 1), got {axis.tolist()}")
        if np.any(np.abs(origin["shoulder"][:2]) > 1e-12) or np.any(np.abs(origin["column"][:2]) > 1e-12):
            raise InvalidInputError(f"arm URDF {path}: the column and shoulder must lie on the base's z axis")
        for n in ("elbow", "wrist_yaw"):
            if abs(origin[n][1]) > 1e-12:
                raise InvalidInputError(f"arm URDF {path}: joint {n!r} must lie on its parent's x axis")

        def limits(name: str) -> tuple[float, float]:
            lim = joints[name].find("limit")
            return float(lim.get("lower")), float(lim.get("upper"))

        led_radius = None
        for link in root.iter("link"):
            if link.get("name") == LED_LINKS[0]:
                led_radius = float(link.find("visual/geometry/sphere").get("radius"))
        if led_radius is None:
            raise InvalidInputError(f"arm URDF {path} lacks a sphere visual on link {LED_LINKS[0]!r}")
        return cls(
            base_world=base_world,
            shoulder_height_m=float(origin["column"][2] + origin["shoulder"][2]),
            l1_m=float(origin["elbow"][0]),
            l2_m=float(origin["wrist_yaw"][0]),
            elbow_dz_m=float(origin["elbow"][2]),
            wrist_dz_m=float(origin["wrist_yaw"][2]),
            led_gripper=np.stack([origin[f"{led}_joint"] for led in LED_LINKS]),
            led_radius_m=led_radius,
            column_limits_m=limits("column"),
            joint_limits_rad=np.array([limits("shoulder"), limits("elbow"), limits("wrist_yaw")]),
        )

    def perturbed(
        self,
        link_rel: tuple[float, float] = (0.02, -0.02),
        column_offset_m: float = 0.002,
        shoulder_offset_rad: float = 0.0,
    ) -> ArmGeometry:
        """The approximate model used to move during measurement.

        Parameters
        ----------
        link_rel : (float, float)
            Relative errors of (l1, l2): l_approx = l_true (1 + rel) [-]; default +2 %, -2 %.
        column_offset_m : float
            Error of the column's zero (shoulder height) [m].
        shoulder_offset_rad : float
            Error of the shoulder's zero [rad] (`shoulder_zero_rad`).
        """
        r1, r2 = (float(v) for v in link_rel)
        if not all(math.isfinite(v) and abs(v) < 0.5 for v in (r1, r2)):
            raise InvalidInputError(f"link_rel must be two relative errors in (-0.5, 0.5), got {link_rel!r}")
        approx = replace(self, l1_m=self.l1_m * (1.0 + r1), l2_m=self.l2_m * (1.0 + r2),
                         shoulder_height_m=self.shoulder_height_m + float(column_offset_m),
                         shoulder_zero_rad=self.shoulder_zero_rad + float(shoulder_offset_rad))
        return approx

    # ------------------------------------------------------------------ kinematics
    @property
    def end_offset_gripper(self) -> FloatArray:
        """The end point (LED midpoint) in the gripper frame [m], shape (3,)."""
        return self.led_gripper.mean(axis=0)

    def with_wrist(self, q: ArrayLike, gripper_yaw_rad: float) -> FloatArray:
        """Joint vectors (N, 4) ``(column, shoulder, elbow, wrist)`` from motor (N, 3) or (3,).

        The wrist holds the gripper's world heading: wrist = yaw - shoulder - elbow.
        """
        qq, single = as_points(q, "q", 3)
        wrist = float(gripper_yaw_rad) - qq[:, 1] - qq[:, 2]
        wrist = (wrist + np.pi) % (2.0 * np.pi) - np.pi
        q4 = np.column_stack([qq, wrist])
        return q4[0] if single else q4

    def led_positions(self, q4: ArrayLike) -> FloatArray:
        """World positions of the two LED centres [m] for joints (N, 4) or (4,): (N, 2, 3) or (2, 3)."""
        qq, single = as_points(q4, "q4", 4)
        col, t1, t2, t3 = qq.T
        t1 = t1 + self.shoulder_zero_rad
        t12 = t1 + t2
        wrist = np.column_stack([
            self.l1_m * np.cos(t1) + self.l2_m * np.cos(t12),
            self.l1_m * np.sin(t1) + self.l2_m * np.sin(t12),
            self.shoulder_height_m + col + self.elbow_dz_m + self.wrist_dz_m,
        ]) + self.base_world
        psi = t12 + t3  # the gripper's heading in world
        c, s = np.cos(psi), np.sin(psi)
        lx, ly, lz = self.led_gripper[:, 0], self.led_gripper[:, 1], self.led_gripper[:, 2]
        leds = np.empty((qq.shape[0], 2, 3))
        leds[:, :, 0] = wrist[:, None, 0] + c[:, None] * lx - s[:, None] * ly
        leds[:, :, 1] = wrist[:, None, 1] + s[:, None] * lx + c[:, None] * ly
        leds[:, :, 2] = wrist[:, None, 2] + lz
        return leds[0] if single else leds

    def end_point(self, q4: ArrayLike) -> FloatArray:
        """World position of the end point (LED midpoint) [m] for joints (N, 4) or (4,)."""
        leds = self.led_positions(q4)
        return leds.mean(axis=-2)

    def inverse_kinematics(self, p_world: ArrayLike, gripper_yaw_rad: float) -> FloatArray:
        """Motor coordinates (N, 3) putting the end point at `p_world` (N, 3) [m].

        Analytic (branch `elbow_sign`), with the gripper held at `gripper_yaw_rad`.

        Raises
        ------
        GeometryError
            If a point is out of reach or outside the joint limits (naming it).
        """
        pts, single = as_points(p_world, "p_world", 3)
        yaw = float(gripper_yaw_rad)
        off = self.end_offset_gripper
        c, s = math.cos(yaw), math.sin(yaw)
        # wrist axis position: subtract the end point's offset, rotated by the gripper heading
        d = pts - self.base_world - np.array([c * off[0] - s * off[1], s * off[0] + c * off[1], 0.0])
        r2 = d[:, 0] ** 2 + d[:, 1] ** 2
        cos2 = (r2 - self.l1_m**2 - self.l2_m**2) / (2.0 * self.l1_m * self.l2_m)
        if np.any(np.abs(cos2) > 1.0):
            bad = int(np.argmax(np.abs(cos2) > 1.0))
            raise GeometryError(f"p_world[{bad}] = {pts[bad].tolist()} m is out of the arm's reach "
                                f"({abs(self.l1_m - self.l2_m):.3f} .. {self.l1_m + self.l2_m:.3f} m from the column)")
        t2 = self.elbow_sign * np.arccos(cos2)
        t1 = np.arctan2(d[:, 1], d[:, 0]) - np.arctan2(self.l2_m * np.sin(t2), self.l1_m + self.l2_m * np.cos(t2))
        t1 = t1 - self.shoulder_zero_rad
        col = d[:, 2] - self.shoulder_height_m - self.elbow_dz_m - self.wrist_dz_m - off[2]
        q = np.column_stack([col, t1, t2])
        self.check_limits(q)
        return q[0] if single else q

    def check_limits(self, q: ArrayLike) -> None:
        """Raise GeometryError if motor coordinates (N, 3) leave the column or joint limits."""
        qq, _ = as_points(q, "q", 3, allow_nan=False)
        lo = np.array([self.column_limits_m[0], *self.joint_limits_rad[:2, 0]])
        hi = np.array([self.column_limits_m[1], *self.joint_limits_rad[:2, 1]])
        bad = (qq < lo) | (qq > hi)
        if bad.any():
            i, j = (int(v) for v in np.argwhere(bad)[0])
            raise GeometryError(f"q[{i}] = {qq[i].tolist()}: {JOINT_NAMES[j]} = {qq[i, j]:.4f} is outside its limits "
                                f"[{lo[j]:.3f}, {hi[j]:.3f}]")

    def __repr__(self) -> str:
        sep = float(np.linalg.norm(self.led_gripper[0] - self.led_gripper[1]))
        return (f"ArmGeometry(l1={self.l1_m:.4f} m, l2={self.l2_m:.4f} m, shoulder height {self.shoulder_height_m:.4f} m, "
                f"column {self.column_limits_m} m, LEDs {sep * 100:.1f} cm apart, r={self.led_radius_m * 1e3:.1f} mm)")


@dataclass(frozen=True)
class Repeatability:
    """Joint repeatability: zero-mean Gaussian errors of the achieved joint positions.

    Parameters
    ----------
    sigma_column_m : float
        Column [m] (default 0.5 mm).
    sigma_shoulder_rad, sigma_elbow_rad, sigma_wrist_rad : float
        Revolute joints [rad]. Defaults 1.5 mrad for shoulder and elbow (about
        0.5-0.9 mm at the gripper over the workspace), 0 for the wrist (it would
        swing the end point, 3 cm off its axis, by 0.03 m x sigma).

    With the defaults the end point scatters by about 1 mm RMS, inside the
    paper's "between 0.5 and 2 mm, depending on the axis" (Valencia 1996, section 4).
    """

    sigma_column_m: float = 0.5e-3
    sigma_shoulder_rad: float = 1.5e-3
    sigma_elbow_rad: float = 1.5e-3
    sigma_wrist_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("sigma_column_m", "sigma_shoulder_rad", "sigma_elbow_rad", "sigma_wrist_rad"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InvalidInputError(f"Repeatability.{name} must be finite and >= 0, got {v!r}")

    @classmethod
    def none(cls) -> Repeatability:
        """A perfectly repeatable arm."""
        return cls(0.0, 0.0, 0.0, 0.0)

    @property
    def sigma(self) -> FloatArray:
        """(column [m], shoulder, elbow, wrist [rad]), shape (4,)."""
        return np.array([self.sigma_column_m, self.sigma_shoulder_rad, self.sigma_elbow_rad, self.sigma_wrist_rad])

    @property
    def is_zero(self) -> bool:
        return not np.any(self.sigma > 0)

    def sample(self, q4: ArrayLike, rng: np.random.Generator | None) -> FloatArray:
        """Achieved joints (N, 4) or (4,): the commanded `q4` plus one fresh error draw.

        `rng` is required unless every sigma is zero.
        """
        qq, single = as_points(q4, "q4", 4)
        if self.is_zero:
            out = qq.copy()
        else:
            if not isinstance(rng, np.random.Generator):
                raise InvalidInputError("rng must be a numpy.random.Generator when the arm has repeatability noise")
            out = qq + self.sigma * rng.standard_normal(qq.shape)
        return out[0] if single else out

    def gripper_rms_m(self, geometry: ArmGeometry, q4: ArrayLike) -> FloatArray:
        """RMS end-point error [m] (N,) or scalar, to first order, at joints `q4` (N, 4)."""
        qq, single = as_points(q4, "q4", 4)
        J = np.empty((qq.shape[0], 3, 4))
        h = 1e-6
        for j in range(4):
            dq = np.zeros(4)
            dq[j] = h
            J[:, :, j] = (geometry.end_point(qq + dq) - geometry.end_point(qq - dq)) / (2 * h)
        rms = np.sqrt(np.einsum("nij,j,nij->n", J, self.sigma**2, J))
        return rms[0] if single else rms


@dataclass(eq=False)
class ArmBody:
    """The arm loaded into a pybullet client (fixed base), with switchable LEDs.

    Parameters
    ----------
    client : BulletClient
        The world's client (one per world, DIRECT mode).
    urdf_path : path
        The arm's URDF.
    base_world : array, shape (3,)
        Base position in world [m].
    led_on_rgba, led_off_rgba : 4 floats
        LED colours when switched on (bright red) and off (dark red), in 0..1.
    """

    client: BulletClient
    urdf_path: Path = RT100_URDF
    base_world: tuple[float, float, float] = (0.0, 0.0, 0.0)
    led_on_rgba: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 1.0)
    led_off_rgba: tuple[float, float, float, float] = (60 / 255, 0.0, 0.0, 1.0)
    body_id: int = field(init=False)
    joint_index: dict[str, int] = field(init=False)
    led_link_index: tuple[int, int] = field(init=False)
    leds_on: bool = field(init=False, default=True)

    def __post_init__(self) -> None:
        with c_output_silenced():
            self.body_id = self.client.loadURDF(str(self.urdf_path), basePosition=list(self.base_world),
                                                useFixedBase=True, flags=pybullet.URDF_USE_MATERIAL_COLORS_FROM_MTL)
        names = {}
        for j in range(self.client.getNumJoints(self.body_id)):
            info = self.client.getJointInfo(self.body_id, j)
            names[info[1].decode()] = j
            names["link:" + info[12].decode()] = j
        self.joint_index = {n: names[n] for n in JOINT_NAMES}
        self.led_link_index = tuple(names["link:" + n] for n in LED_LINKS)
        self.set_leds(True)

    def set_joints(self, q4: ArrayLike) -> None:
        """Put the joints at `q4` (4,) = (column [m], shoulder, elbow, wrist [rad]) directly, at rest."""
        q = as_float_array(q4, "q4", (4,))
        for name, value in zip(JOINT_NAMES, q):
            self.client.resetJointState(self.body_id, self.joint_index[name], float(value), 0.0)

    def set_leds(self, on: bool) -> None:
        """Switch both LEDs on (bright red) or off (dark red) by changing their visual colour."""
        rgba = list(self.led_on_rgba if on else self.led_off_rgba)
        for link in self.led_link_index:
            self.client.changeVisualShape(self.body_id, link, rgbaColor=rgba)
        self.leds_on = bool(on)

    def led_positions(self) -> FloatArray:
        """World positions of the LED centres [m] from pybullet, shape (2, 3)."""
        return np.array([self.client.getLinkState(self.body_id, link, computeForwardKinematics=True)[4]
                         for link in self.led_link_index])
