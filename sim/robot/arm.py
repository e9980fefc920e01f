"""The catching arm inside a pybullet world, driven by pybullet's joint motors.

`CatchingArm` loads the IRB-2000-like URDF (`sim.robot.model`) into a given
client, typically a `sim.world.ThrowWorld`'s ``world.client``, puts it in its
ready pose once (``resetJointState``, before anything moves) and from then on
only commands joint targets: pybullet's POSITION_CONTROL motors with the URDF's
speed limits as ``maxVelocity`` and its torque limits as ``force``. The arm
never steps the simulation: whoever owns the world (ThrowWorld) steps it, and
the arm's state is read back after each step.

pybullet's position motor (btMultiBodyJointMotor) is a velocity constraint:
each step it drives the joint towards the speed
``clamp(kp (q_target - q) / dt, -maxVelocity, maxVelocity)`` with at most
``force * dt`` of impulse, so the joint accelerates as fast as its torque limit
allows against the arm's inertia and gravity, cruises at its speed limit and
settles exponentially with time constant ``dt / kp`` (10 ms with the default
``position_gain`` 0.1 at ThrowWorld's 1 ms step). The time constant scales
with the physics step; at pybullet's default 1/240 s it is 42 ms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from sim.quiet import c_output_silenced

with c_output_silenced():
    import pybullet

from estim.errors import InvalidInputError
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float_array
from sim.robot.kinematics import IKResult, check_transform, forward_kinematics, inverse_kinematics, lund2002_T_world_base
from sim.robot.model import CAPTURE_LINK, JOINT_NAMES, URDF_PATH, ArmParameters


def _quaternion_xyzw(R: FloatArray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w), pybullet's order, of a rotation (3, 3)."""
    x, y, z, w = Rotation.from_matrix(R).as_quat()  # scipy: scalar last, like pybullet
    return (float(x), float(y), float(z), float(w))


@dataclass(frozen=True)
class LimitCheck:
    """Where joint values stand against the limits.

    Attributes
    ----------
    ok : bool
        True iff every joint is inside its position range (and speed limit, when
        velocities were checked), within the tolerances.
    position_excess_rad : array, shape (6,)
        How far each joint is beyond its range [rad] (0 inside).
    velocity_excess_radps : array, shape (6,)
        How far each joint's speed exceeds its limit [rad/s] (0 inside, or not checked).
    message : str
        The offending joints, empty when ok.
    """

    ok: bool
    position_excess_rad: FloatArray
    velocity_excess_radps: FloatArray
    message: str = ""

    def __post_init__(self) -> None:
        self.position_excess_rad.setflags(write=False)
        self.velocity_excess_radps.setflags(write=False)


def check_limits(
    q_rad: ArrayLike,
    qd_radps: ArrayLike | None = None,
    params: ArmParameters | None = None,
    *,
    position_tol_rad: float = 1e-9,
    velocity_tol_radps: float = 1e-9,
) -> LimitCheck:
    """Check joints `q_rad` (6,) [rad] and optionally speeds `qd_radps` (6,) [rad/s] against the limits."""
    p = ArmParameters() if params is None else params
    q = as_float_array(q_rad, "q_rad", (6,))
    pos = np.maximum(0.0, np.maximum(p.lower_rad - q, q - p.upper_rad))
    vel = np.zeros(6)
    if qd_radps is not None:
        qd = as_float_array(qd_radps, "qd_radps", (6,))
        vel = np.maximum(0.0, np.abs(qd) - p.velocity_radps)
    bad = [f"{JOINT_NAMES[i]} {math.degrees(q[i]):.2f} deg outside "
           f"[{math.degrees(p.lower_rad[i]):.1f}, {math.degrees(p.upper_rad[i]):.1f}]"
           for i in range(6) if pos[i] > position_tol_rad]
    bad += [f"{JOINT_NAMES[i]} speed {math.degrees(float(np.abs(qd_radps)[i])):.2f} deg/s over "  # type: ignore[index]
            f"{math.degrees(p.velocity_radps[i]):.1f}" for i in range(6) if vel[i] > velocity_tol_radps]
    return LimitCheck(not bad, pos, vel, "; ".join(bad))


@dataclass(frozen=True)
class ArmState:
    """The arm's joint state: positions (6,) [rad], velocities (6,) [rad/s]."""

    q_rad: FloatArray
    qd_radps: FloatArray

    def __post_init__(self) -> None:
        self.q_rad.setflags(write=False)
        self.qd_radps.setflags(write=False)


REFERENCE_ACCELERATION_SHARE = 0.9  # the reference uses this share of each acceleration limit (`advance`)


class CatchingArm:
    """The IRB-2000-like catching arm loaded into a pybullet client.

    Parameters
    ----------
    client : pybullet_utils.bullet_client.BulletClient
        The physics client to load into (a ThrowWorld's ``world.client``). The
        arm does not step it.
    T_world_base : array, shape (4, 4), optional
        Base pose in world; default the thesis's, eq. 4.5 (Lund 2002):
        (-4, 0, 0), turned 25 deg towards -y (`lund2002_T_world_base`).
    params : ArmParameters, optional
        The arm; it must match the URDF at `urdf_path` (the defaults and the
        shipped file do: a test checks it).
    urdf_path : path, optional
        The URDF (default ``sim/assets/irb2000/irb2000.urdf``).
    q_ready_rad : array, shape (6,), optional
        Initial pose [rad] (default ``params.q_ready_rad``): set with
        ``resetJointState`` and held by the motors.
    position_gain : float
        pybullet's motor ``positionGain`` kp (settling time constant dt / kp).
    """

    def __init__(
        self,
        client: object,
        T_world_base: ArrayLike | None = None,
        *,
        params: ArmParameters | None = None,
        urdf_path: str | Path | None = None,
        q_ready_rad: ArrayLike | None = None,
        position_gain: float = 0.1,
    ) -> None:
        self.client = client
        self.params = ArmParameters() if params is None else params
        self.T_world_base = (lund2002_T_world_base() if T_world_base is None
                             else check_transform(T_world_base, "T_world_base").copy())
        self.T_world_base.setflags(write=False)
        if not (math.isfinite(position_gain) and 0.0 < position_gain <= 1.0):
            raise InvalidInputError(f"position_gain must be in (0, 1], got {position_gain!r}")
        self.position_gain = float(position_gain)
        path = Path(URDF_PATH if urdf_path is None else urdf_path)
        if not path.is_file():
            raise InvalidInputError(f"urdf_path {path} is not a file")
        with c_output_silenced():
            self.body_id = client.loadURDF(  # type: ignore[attr-defined]
                str(path), basePosition=self.T_world_base[:3, 3].tolist(),
                baseOrientation=_quaternion_xyzw(self.T_world_base[:3, :3]), useFixedBase=True,
                flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
        names = {}
        for j in range(client.getNumJoints(self.body_id)):  # type: ignore[attr-defined]
            info = client.getJointInfo(self.body_id, j)  # type: ignore[attr-defined]
            names[info[1].decode()] = (j, info[12].decode())
        self.joint_indices = tuple(names[n][0] for n in JOINT_NAMES)
        self.capture_link_index = next(j for j, link in names.values() if link == CAPTURE_LINK)
        for link in range(-1, client.getNumJoints(self.body_id)):  # type: ignore[attr-defined]
            # Bullet's default 0.04 damping is a speed-dependent loss no motor model has: off.
            client.changeDynamics(self.body_id, link, linearDamping=0.0,  # type: ignore[attr-defined]
                                  angularDamping=0.0, jointDamping=0.0)
        q0 = np.asarray(self.params.q_ready_rad if q_ready_rad is None else q_ready_rad, dtype=float)
        self._check_command(q0, "q_ready_rad")
        self.q_target_rad = q0.copy()
        self.reset(q0)

    # ------------------------------------------------------------------ state
    def reset(self, q_rad: ArrayLike) -> None:
        """Teleport to `q_rad` (6,) [rad] at rest and hold it (``resetJointState``).

        Only for setting up (the ready pose before a throw), never during a motion.
        """
        q = self._check_command(q_rad, "q_rad")
        for j, value in zip(self.joint_indices, q):
            self.client.resetJointState(self.body_id, j, float(value), 0.0)  # type: ignore[attr-defined]
        self.q_target_rad = q.copy()
        self._q_ref, self._qd_ref = q.copy(), np.zeros(6)
        self._send(self._q_ref, self._qd_ref)

    def joint_positions(self) -> FloatArray:
        """Joint angles q (6,) [rad] as pybullet holds them."""
        states = self.client.getJointStates(self.body_id, self.joint_indices)  # type: ignore[attr-defined]
        return np.array([s[0] for s in states])

    def joint_velocities(self) -> FloatArray:
        """Joint speeds qd (6,) [rad/s]."""
        states = self.client.getJointStates(self.body_id, self.joint_indices)  # type: ignore[attr-defined]
        return np.array([s[1] for s in states])

    def state(self) -> ArmState:
        """Joint positions and velocities together (one query)."""
        states = self.client.getJointStates(self.body_id, self.joint_indices)  # type: ignore[attr-defined]
        return ArmState(np.array([s[0] for s in states]), np.array([s[1] for s in states]))

    def capture_point_world(self) -> tuple[FloatArray, FloatArray]:
        """The capture frame as pybullet computes it: position (3,) [m] and R_world_capture (3, 3).

        Column 2 of the rotation is the cup axis (out of the opening).
        """
        ls = self.client.getLinkState(self.body_id, self.capture_link_index,  # type: ignore[attr-defined]
                                      computeForwardKinematics=True)
        R = np.array(self.client.getMatrixFromQuaternion(ls[5]), dtype=float).reshape(3, 3)  # type: ignore[attr-defined]
        return np.array(ls[4], dtype=float), R

    def forward_kinematics(self, q_rad: ArrayLike | None = None) -> FloatArray:
        """T_world_capture (4, 4) from the numpy model at `q_rad` (default: the current joints)."""
        q = self.joint_positions() if q_rad is None else q_rad
        return forward_kinematics(q, self.params, self.T_world_base)

    def inverse_kinematics(self, p_world: ArrayLike, approach_world: ArrayLike,
                           q_seed_rad: ArrayLike | None = None) -> IKResult:
        """`sim.robot.kinematics.inverse_kinematics` for this arm's base, seeded by the current joints."""
        seed = self.joint_positions() if q_seed_rad is None else q_seed_rad
        return inverse_kinematics(p_world, approach_world, params=self.params, T_world_base=self.T_world_base,
                                  q_seed_rad=seed)

    def check_limits(self, *, position_tol_rad: float = 1e-9, velocity_tol_radps: float = 1e-9) -> LimitCheck:
        """The current joint positions and speeds against the limits."""
        s = self.state()
        return check_limits(s.q_rad, s.qd_radps, self.params, position_tol_rad=position_tol_rad,
                            velocity_tol_radps=velocity_tol_radps)

    # ------------------------------------------------------------------ motion
    def _check_command(self, q_rad: ArrayLike, name: str) -> FloatArray:
        q = as_float_array(q_rad, name, (6,))
        check = check_limits(q, None, self.params)
        if not check.ok:
            raise InvalidInputError(f"{name} is outside the joint limits: {check.message}")
        return q

    def command(self, q_target_rad: ArrayLike) -> None:
        """Set the joint targets (6,) [rad]; `advance` then moves the arm there.

        The motors follow a reference trajectory that goes to the target as fast
        as the speed and acceleration limits allow (`advance`), under
        POSITION_CONTROL with the URDF's torque limits. A new target re-plans
        from the reference's current position and velocity (smooth). A target
        outside the joint limits raises `InvalidInputError` (it is never clipped).
        """
        self.q_target_rad = self._check_command(q_target_rad, "q_target_rad").copy()

    def advance(self, dt_s: float) -> None:
        """Move the reference trajectory on by `dt_s` [s] and send it to the motors.

        Call it once per physics step, from whatever steps the world (`sim.catch`
        does, via `ThrowWorld.advance_frame(on_substep=...)`; `run_motion` does
        for stand-alone checks). Per joint, the reference velocity steers towards
        the fastest speed that can still stop at the target,
        ``v* = sign(e) min(v_max, sqrt(2 a_max |e|))``, changing by at most
        ``a_max dt`` per step: a time-optimal trapezoid/triangle profile that
        never exceeds the speed or acceleration limits.
        """
        p = self.params
        # plan with 10 % headroom: the motors' tracking of the reference's corners
        # adds ~10 % to the joints' own acceleration (measured)
        a_max, v_max = REFERENCE_ACCELERATION_SHARE * p.acceleration_radps2, p.velocity_radps
        e = self.q_target_rad - self._q_ref
        v_star = np.sign(e) * np.minimum(v_max, np.sqrt(2.0 * a_max * np.abs(e)))
        qd_new = self._qd_ref + np.clip(v_star - self._qd_ref, -a_max * dt_s, a_max * dt_s)
        q_new = self._q_ref + 0.5 * (self._qd_ref + qd_new) * dt_s
        # arrived: within one step's worth of motion and slow enough to stop
        done = (np.abs(self.q_target_rad - q_new) <= 0.5 * a_max * dt_s**2) & (np.abs(qd_new) <= a_max * dt_s)
        q_new[done], qd_new[done] = self.q_target_rad[done], 0.0
        self._q_ref, self._qd_ref = q_new, qd_new
        self._send(q_new, qd_new)

    def _send(self, q_ref: FloatArray, qd_ref: FloatArray) -> None:
        # per joint, so that pybullet's own `maxVelocity` clamp stays on as a hard limit
        # (the PD tracking of the reference would otherwise overshoot the speed slightly)
        p = self.params
        for i, j in enumerate(self.joint_indices):
            self.client.setJointMotorControl2(  # type: ignore[attr-defined]
                self.body_id, j, pybullet.POSITION_CONTROL, targetPosition=float(q_ref[i]),
                targetVelocity=float(qd_ref[i]), force=float(p.effort_nm[i]), maxVelocity=float(p.velocity_radps[i]),
                positionGain=self.position_gain, velocityGain=1.0)

    def at_target(self, tol_rad: float = 1e-3, tol_radps: float | None = None) -> bool:
        """True when every joint is within `tol_rad` [rad] of the last command
        (and, if `tol_radps` is given, slower than it [rad/s])."""
        s = self.state()
        ok = bool(np.max(np.abs(s.q_rad - self.q_target_rad)) <= tol_rad)
        if tol_radps is not None:
            ok = ok and bool(np.max(np.abs(s.qd_radps)) <= tol_radps)
        return ok

    def minimum_move_time_s(self, q_target_rad: ArrayLike, q_from_rad: ArrayLike | None = None) -> float:
        """Lower bound on a move's duration [s]: the slowest joint at full speed, max_i |dq_i| / qd_max_i."""
        q_from = self.joint_positions() if q_from_rad is None else as_float_array(q_from_rad, "q_from_rad", (6,))
        dq = np.abs(as_float_array(q_target_rad, "q_target_rad", (6,)) - q_from)
        return float(np.max(dq / self.params.velocity_radps))


@dataclass(frozen=True)
class MotionTrace:
    """A move sampled after every physics step.

    Attributes
    ----------
    t_s : array, shape (N,)
        Time since the command [s] (after each step).
    q_rad, qd_radps : arrays, shape (N, 6)
        Joints [rad] and speeds [rad/s].
    time_to_target_s : float
        First time the arm was at the target (`CatchingArm.at_target`); NaN if never.
    """

    t_s: FloatArray
    q_rad: FloatArray
    qd_radps: FloatArray
    time_to_target_s: float

    @property
    def reached(self) -> bool:
        return bool(math.isfinite(self.time_to_target_s))


def run_motion(
    arm: CatchingArm,
    q_target_rad: ArrayLike,
    *,
    dt_s: float,
    duration_s: float,
    tol_rad: float = 1e-3,
    tol_radps: float | None = None,
) -> MotionTrace:
    """Command `q_target_rad` and step the arm's client alone for `duration_s` [s].

    For stand-alone checks only (no ball in flight): in a throw the world
    steps the client. Sets the client's fixed time step to `dt_s` [s].
    """
    arm.command(q_target_rad)
    c = arm.client
    c.setPhysicsEngineParameter(fixedTimeStep=float(dt_s), numSubSteps=0)  # type: ignore[attr-defined]
    n = round(duration_s / dt_s)
    t = np.arange(1, n + 1) * dt_s
    q = np.empty((n, 6))
    qd = np.empty((n, 6))
    reached = math.nan
    for k in range(n):
        arm.advance(float(dt_s))
        c.stepSimulation()  # type: ignore[attr-defined]
        s = arm.state()
        q[k], qd[k] = s.q_rad, s.qd_radps
        if math.isnan(reached) and arm.at_target(tol_rad, tol_radps):
            reached = float(t[k])
    for a in (t, q, qd):
        a.setflags(write=False)
    return MotionTrace(t, q, qd, reached)
