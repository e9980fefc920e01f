"""The table-tennis world: an ITTF table with its net, a spinning 40 mm ball, bounces as physics.

`TableTennisWorld` is a `sim.world.ThrowWorld` (floor, ball, gravity, drag, cameras,
leapfrog bookkeeping: sim/world.py) with a table and its net, and two changes to the ball:

Spin
----
The ball's spin is its real angular velocity in Bullet: set at release, read back before
every physics step, and the Magnus force ``m k_M (omega x v)`` uses it. Free flight leaves
it unchanged (no torque on a sphere of isotropic inertia); a bounce changes it. The ball
has the inertia of a hollow sphere, ``I = 2/3 m r^2`` (localInertiaDiagonal), and Bullet's
clamp of angular speeds (``maxJointVelocity``, 100 rad/s = 16 rev/s by default, which
silently capped every spin) is lifted.

Bounce: the model applied in the world, not Bullet's contact
--------------------------------------------------------------
Bullet's own sphere-box contact with restitution 0.89 and friction 0.25 does not reproduce
the bounce model (`sim.table_tennis.bounce_check.native_bullet_bounce` measures it): its
outgoing normal speed depends on where in a physics step the ball arrives (effective
restitution 0.84-0.96 at 1 kHz for the same incoming ball), i.e. up to 6 % of the normal
speed, and its friction impulse is ~6 % larger than mu (1 + e) |v_z| in the sliding
regime. Bullet gets the rolling regime (the slip stopped, spin from the inertia) right once
its angular-speed clamp is lifted. So the ball-table contact is the model itself:

- Bullet's collision between the ball and the table top is switched off
  (setCollisionFilterPair); the top stays a collision body for anything else, and the
  net is an ordinary Bullet collision body for the ball too;
- before each physics step the step's drift ``p + w' dt`` (Bullet's semi-implicit Euler,
  ``w' = w + a dt``) is checked against the contact plane (the playing surface lifted by
  the radius); if the ball's centre reaches it moving down with its foot on the playing
  surface, the contact time ``t_n + s`` in the step is solved, the velocity at contact is
  ``w' + a (s - dt/2)``, `estim.PhysicalBounce` (with the table's restitution and friction)
  gives the outgoing velocity and spin, and after Bullet's step the ball's state is set to
  the outgoing flight over the rest of the step (``v+ + a+ q``, q = dt - s) with the
  staggered velocity the leapfrog expects;
- a ball whose foot misses the playing surface falls past the edge (as `estim.Table`
  assumes).

Every bounce is recorded (`Bounce`: time, contact point, velocity and spin before and
after). `sim.table_tennis.bounce_check.world_bounce` measures a bounce of this world at the
physics rate around the contact and compares it with `PhysicalBounce`.

Floor
-----
The ball bounces on the floor too (the same model, restitution `FLOOR_RESTITUTION`, friction
`FLOOR_FRICTION`, on the unbounded plane z = 0; Bullet's ball-floor contact is switched off
as well), so a flight never ends and its positions stay finite at every frame (a dataset
file holds no NaN truth). Floor bounces are recorded apart (`TableTennisFlight.floor_bounces`);
`bounces` are the table's only.

Hitting plane
-------------
`throw(..., plane=...)` records the first crossing of an `estim.Plane` (the scenario's
catch plane, beyond the far end line) at the physics rate (`TableTennisFlight.t_plane_s`,
`p_plane_world`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from sim.quiet import c_output_silenced

with c_output_silenced():
    import pybullet

from estim import Camera, Plane, Rig
from estim.ballistic.motion.bounce import PhysicalBounce
from estim.ballistic.motion.table import Table
from estim.errors import InvalidInputError
from estim.typing import ArrayLike, FloatArray
from sim.render import CameraView, Lighting
from sim.table_tennis.spec import TableSpec
from sim.world import BallSpec, BallState, Flight, ThrowWorld

MAX_ANGULAR_SPEED_RADPS = 1.0e4   # Bullet's clamp lifted from 100 rad/s (about 1,600 rev/s)
_LEG_RGBA = (0.15, 0.15, 0.15, 1.0)
_LINE_RGBA = (1.0, 1.0, 1.0, 1.0)
_LINE_WIDTH_M = 0.02              # ITTF: 2 cm white edge lines
_NET_THICKNESS_M = 0.004
FLOOR_RESTITUTION = 0.8           # a celluloid/plastic ball on a sports floor (about 0.75-0.85)
FLOOR_FRICTION = 0.3


@dataclass(frozen=True, eq=False)
class Bounce:
    """One bounce of the ball on the table (world frame).

    Attributes
    ----------
    t_s : float
        Contact time [s] from release (solved inside the physics step).
    p_world : (3,)
        Ball centre at contact [m] (on the contact plane, a radius above the surface).
    v_in, v_out : (3,)
        Velocity just before and just after [m/s].
    w_in, w_out : (3,)
        Spin (angular velocity) just before and just after [rad/s].
    """

    t_s: float
    p_world: FloatArray
    v_in: FloatArray
    v_out: FloatArray
    w_in: FloatArray
    w_out: FloatArray

    def __post_init__(self) -> None:
        for name in ("p_world", "v_in", "v_out", "w_in", "w_out"):
            value = np.array(getattr(self, name), dtype=np.float64)
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    def to_dict(self) -> dict[str, object]:
        """Plain JSON-able numbers (a dataset's metadata)."""
        return {"t_s": float(self.t_s), **{name: [float(x) for x in getattr(self, name)]
                                           for name in ("p_world", "v_in", "v_out", "w_in", "w_out")}}


@dataclass(frozen=True, eq=False)
class TableTennisFlight(Flight):
    """A `sim.world.Flight` with the table-tennis ground truth.

    Attributes (beyond Flight's)
    ----------------------------
    spin_world : (N, 3)
        The ball's angular velocity at the frames [rad/s]; NaN after the floor.
    bounces : tuple of Bounce
        Every bounce on the table, in time order.
    t_plane_s : float
        First crossing of the hitting plane [s] (NaN: none, or no plane given).
    p_plane_world : (3,)
        Ball centre there [m] (NaN without a crossing).
    hit_net : bool
        Whether the ball touched the net.
    floor_bounces : tuple of Bounce
        Bounces on the floor (module docstring).
    """

    spin_world: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    bounces: tuple[Bounce, ...] = ()
    t_plane_s: float = math.nan
    p_plane_world: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    hit_net: bool = False
    floor_bounces: tuple[Bounce, ...] = ()

    def __post_init__(self) -> None:
        super().__post_init__()
        self.spin_world.setflags(write=False)
        self.p_plane_world.setflags(write=False)


class TableTennisWorld(ThrowWorld):
    """A `ThrowWorld` with an ITTF table and net; the ball spins and bounces (module docstring).

    Parameters
    ----------
    ball : BallSpec
        The ball (`sim.table_tennis.table_tennis_ball()`).
    table : TableSpec
        The table (height, size, net, restitution, friction, colours).
    cameras, g, min_physics_hz, lighting, near_m, far_m
        As for `ThrowWorld`.
    """

    def __init__(
        self,
        ball: BallSpec,
        table: TableSpec | None = None,
        cameras: Rig | Camera | CameraView | Sequence[Camera | CameraView] | None = None,
        *,
        g: float = 9.82,
        min_physics_hz: float = 1000.0,
        lighting: Lighting | str = "flat",
        near_m: float = 0.01,
        far_m: float = 100.0,
    ) -> None:
        table = TableSpec() if table is None else table
        if not isinstance(table, TableSpec):
            raise InvalidInputError(f"table must be a sim.table_tennis.TableSpec, got {type(table).__name__}")
        super().__init__(ball, cameras, g=g, min_physics_hz=min_physics_hz, lighting=lighting,
                         near_m=near_m, far_m=far_m)
        self.table_spec = table
        self.table = table.table(self.ball.radius_m)
        self.bounce_model = table.bounce
        c = self._client()
        r, m = self.ball.radius_m, self.ball.mass_kg
        inertia = 2.0 / 3.0 * m * r * r  # hollow sphere
        c.changeDynamics(self.ball_id, -1, localInertiaDiagonal=[inertia] * 3,
                         maxJointVelocity=MAX_ANGULAR_SPEED_RADPS, rollingFriction=0.0, spinningFriction=0.0)
        self.table_id, self.net_id, self.decor_id = self._add_table()
        # The ball-table contact is the bounce model (module docstring), not Bullet's.
        c.setCollisionFilterPair(self.ball_id, self.table_id, -1, -1, enableCollision=0)
        c.setCollisionFilterPair(self.ball_id, self.ground_id, -1, -1, enableCollision=0)
        self.floor = Table.level(0.0, (math.inf, math.inf), bounce=PhysicalBounce(FLOOR_RESTITUTION, FLOOR_FRICTION),
                                 ball_radius_m=self.ball.radius_m)
        self._bounces: list[Bounce] = []
        self._floor_bounces: list[Bounce] = []

    # ------------------------------------------------------------------ set-up
    def _add_table(self) -> tuple[int, int, int]:
        """Top (collision box, upper face = playing surface), net (collision box), legs and lines (visual)."""
        c = self._client()
        t = self.table_spec
        length, width = t.size_m
        rgba = [ch / 255.0 for ch in t.rgb] + [1.0]
        half_top = (0.5 * width, 0.5 * length, 0.5 * t.top_thickness_m)
        top_col = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half_top)
        top_vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=half_top, rgbaColor=rgba)
        top = c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=top_col, baseVisualShapeIndex=top_vis,
                                basePosition=(0.0, 0.0, t.height_m - 0.5 * t.top_thickness_m))
        c.changeDynamics(top, -1, restitution=t.restitution, lateralFriction=t.friction)
        net = -1
        if t.net_height_m > 0.0:
            half_net = (0.5 * width + t.net_overhang_m, 0.5 * _NET_THICKNESS_M, 0.5 * t.net_height_m)
            net_rgba = [ch / 255.0 for ch in t.net_rgb] + [1.0]
            net_col = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half_net)
            net_vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=half_net, rgbaColor=net_rgba)
            net = c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=net_col, baseVisualShapeIndex=net_vis,
                                    basePosition=(0.0, 0.0, t.height_m + 0.5 * t.net_height_m))
            c.changeDynamics(net, -1, restitution=0.1, lateralFriction=0.5)
        # Visual only: four legs and the white edge lines (2 cm, a hair above the surface).
        leg_h = t.height_m - t.top_thickness_m
        half_leg = (0.03, 0.03, 0.5 * leg_h)
        z_line = t.height_m + 0.0005
        shapes, halves, positions, colours = [], [], [], []
        for sx in (-1.0, 1.0):
            for sy in (-1.0, 1.0):
                halves.append(half_leg)
                positions.append((sx * (0.5 * width - 0.15), sy * (0.5 * length - 0.3), 0.5 * leg_h))
                colours.append(_LEG_RGBA)
        hw, hl, lw = 0.5 * width, 0.5 * length, 0.5 * _LINE_WIDTH_M
        for sy in (-1.0, 1.0):  # end lines
            halves.append((hw, lw, 0.0005))
            positions.append((0.0, sy * (hl - lw), z_line))
            colours.append(_LINE_RGBA)
        for sx in (-1.0, 1.0):  # side lines
            halves.append((lw, hl, 0.0005))
            positions.append((sx * (hw - lw), 0.0, z_line))
            colours.append(_LINE_RGBA)
        for half, pos, col in zip(halves, positions, colours):
            shapes.append(c.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=col,
                                              visualFramePosition=pos))
        decor = [c.createMultiBody(baseMass=0.0, baseVisualShapeIndex=s) for s in shapes]
        return top, net, decor[0]

    # ------------------------------------------------------------------ physics
    def release(self, p0_world: ArrayLike, v0_world: ArrayLike, frame_period_s: float, *,
                spin_radps: ArrayLike | None = None) -> BallState:
        """As `ThrowWorld.release`; the spin is the ball's angular velocity in Bullet (it changes at bounces)."""
        state = super().release(p0_world, v0_world, frame_period_s, spin_radps=spin_radps)
        c = self._client()
        w_stagger = c.getBaseVelocity(self.ball_id)[0]
        c.resetBaseVelocity(self.ball_id, w_stagger, self._spin.tolist())
        self._spinning = self.ball.magnus_k > 0.0
        self._bounces = []
        self._floor_bounces = []
        self._plane: Plane | None = None
        self._t_plane = math.nan
        self._p_plane = np.full(3, np.nan)
        self._hit_net = False
        return state

    def _g_vec(self) -> FloatArray:
        return np.array([0.0, 0.0, -self.g])

    def _step_frame(self, substeps: int, dt: float, a_prev: FloatArray,
                    on_substep: Callable[[float], None] | None = None) -> tuple[int | None, FloatArray]:
        c = self._client()
        t_frame_start = (self._frame - 1) * substeps * dt
        m, r = self.ball.mass_kg, self.ball.radius_m
        for i in range(1, substeps + 1):
            t_n = t_frame_start + (i - 1) * dt
            pos, orn = c.getBasePositionAndOrientation(self.ball_id)
            p = np.asarray(pos, dtype=np.float64)
            w_lin, w_ang = (np.asarray(x, dtype=np.float64) for x in c.getBaseVelocity(self.ball_id))
            self._spin = w_ang
            force = self._air_force_n(w_lin + 0.5 * dt * a_prev)   # at v(t_n), as ThrowWorld
            c.applyExternalForce(self.ball_id, -1, force.tolist(), pos, pybullet.WORLD_FRAME)
            a = self._g_vec() + force / m
            w_drift = w_lin + a * dt                                 # Bullet's step: w' = w + a dt, p' = p + w' dt
            surface = self.table
            contact = self._table_contact(surface, p, w_drift, dt)
            if contact is None:
                surface = self.floor
                contact = self._table_contact(surface, p, w_drift, dt)
            c.stepSimulation()
            if contact is not None:
                a = self._bounce(surface, t_n, p, w_drift, w_ang, a, dt, contact, orn)
            a_prev = a
            p_after = np.asarray(c.getBasePositionAndOrientation(self.ball_id)[0], dtype=np.float64)
            if self._plane is not None and math.isnan(self._t_plane):
                d0, d1 = float(self._plane.signed_distance(p)), float(self._plane.signed_distance(p_after))
                if d0 < 0.0 <= d1:
                    f = d0 / (d0 - d1)
                    self._t_plane = t_n + f * dt
                    self._p_plane = p + f * (p_after - p)
            if not self._hit_net and self.net_id >= 0 and c.getContactPoints(self.ball_id, self.net_id):
                self._hit_net = True
            if on_substep is not None:
                on_substep(t_frame_start + i * dt)
            if p_after[2] < -r:  # only through something other than the floor (never, by its bounce)
                return i, a_prev
        return None, a_prev

    def _table_contact(self, table: Table, p: FloatArray, w_drift: FloatArray, dt: float) -> float | None:
        """The time s [s] into this step at which the ball's centre meets `table`'s contact plane
        moving down with its foot on the surface; None if it does not."""
        n = table.normal
        gap0 = float(table.gap(p))
        vn = float(w_drift @ n)
        if vn >= 0.0 or gap0 < 0.0 or gap0 + vn * dt > 0.0:
            return None
        s = gap0 / -vn
        if not table.on_table(p + w_drift * s):
            return None  # past the edge: it falls by
        return s

    def _bounce(self, table: Table, t_n: float, p: FloatArray, w_drift: FloatArray, w_ang: FloatArray, a: FloatArray,
                dt: float, s: float, orn: Sequence[float]) -> FloatArray:
        """Replace the ball's state after this step by the bounce at t_n + s; return the new acceleration."""
        c = self._client()
        p_c = p + w_drift * s
        v_c = w_drift + a * (s - 0.5 * dt)                 # w' is v at mid-step
        v_plus, w_plus = table.bounce.in_world(v_c, w_ang, table.axes, self.ball.radius_m)
        self._spin = w_plus
        a_plus = self._g_vec() + self._air_force_n(v_plus) / self.ball.mass_kg
        q = dt - s
        p_end = p_c + v_plus * q + 0.5 * a_plus * q * q
        v_end = v_plus + a_plus * q
        c.resetBasePositionAndOrientation(self.ball_id, p_end.tolist(), orn)
        c.resetBaseVelocity(self.ball_id, (v_end - 0.5 * a_plus * dt).tolist(), w_plus.tolist())
        (self._bounces if table is self.table else self._floor_bounces).append(
            Bounce(t_n + s, p_c, v_c, v_plus, w_ang, w_plus))
        return a_plus

    def current_spin(self) -> FloatArray:
        """The ball's angular velocity now [rad/s]."""
        return np.asarray(self._client().getBaseVelocity(self.ball_id)[1], dtype=np.float64)

    @property
    def bounces(self) -> tuple[Bounce, ...]:
        """The bounces of the current throw so far."""
        return tuple(self._bounces)

    def throw(
        self,
        p0_world: ArrayLike,
        v0_world: ArrayLike,
        frame_period_s: float,
        n_frames: int,
        *,
        render: bool = True,
        spin_radps: ArrayLike | None = None,
        plane: Plane | None = None,
    ) -> TableTennisFlight:
        """As `ThrowWorld.throw`, with the spin at the frames, the bounces and the crossing of `plane`."""
        if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 1:
            raise InvalidInputError(f"n_frames must be a positive integer, got {n_frames!r}")
        if plane is not None and not isinstance(plane, Plane):
            raise InvalidInputError(f"plane must be an estim.Plane, got {type(plane).__name__}")
        state = self.release(p0_world, v0_world, frame_period_s, spin_radps=spin_radps)
        self._plane = plane
        n = int(n_frames)
        p_out = np.full((n, 3), np.nan)
        v_out = np.full((n, 3), np.nan)
        w_out = np.full((n, 3), np.nan)
        images = self._empty_images(n) if render and self.cameras else None
        p_out[0], v_out[0], w_out[0] = state.p_world, state.v_world, self._spin
        for k in range(n):
            if k > 0:
                state = self.advance_frame()
                p_out[k], v_out[k] = state.p_world, state.v_world
                if state.in_flight:
                    w_out[k] = self.current_spin()
            if images is not None:
                images[k] = self.render_frame()
        t_s = np.arange(n) * float(frame_period_s)
        return TableTennisFlight(t_s=t_s, p_world=p_out, v_world=v_out, in_flight=np.isfinite(p_out[:, 0]),
                                 t_ground_s=self._t_ground, images=images, substeps=self._substeps,
                                 dt_physics_s=self._dt, spin_world=w_out, bounces=tuple(self._bounces),
                                 t_plane_s=self._t_plane, p_plane_world=np.array(self._p_plane, dtype=np.float64),
                                 hit_net=self._hit_net, floor_bounces=tuple(self._floor_bounces))

    def __repr__(self) -> str:
        state = "closed" if self.client is None else "open"
        return (f"TableTennisWorld({state}, table at {self.table_spec.height_m} m, ball "
                f"{self.ball.diameter_m * 100:.1f} cm rgb {self.ball.rgb}, {len(self.cameras)} cameras)")
