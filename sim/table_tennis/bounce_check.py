"""The world's bounce against `estim.PhysicalBounce`, and Bullet's own contact for comparison.

`world_bounce` drops the ball of a `TableTennisWorld` on the table with a chosen velocity and
spin at contact and measures the bounce at the physics rate: the ball's velocity and spin at
the last physics step before the contact and at the first after it, each carried to the
contact time with the step's acceleration (gravity, drag, Magnus), so that what is compared
is the jump at contact. `compare_bounces` does it for a spread of incoming states (no spin,
topspin, backspin, sidespin, mixed) and returns the differences from
``PhysicalBounce(e, mu).in_world(...)``.

`native_bullet_bounce` is the same measurement with Bullet's own sphere-box contact (the
restitution and friction set on the bodies, the hollow-sphere inertia, the angular-speed
clamp lifted): the reason the world applies the model itself (sim/table_tennis/world.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.quiet import c_output_silenced

with c_output_silenced():
    import pybullet
from pybullet_utils.bullet_client import BulletClient

from estim.errors import InvalidInputError
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float_array
from sim.table_tennis.spec import TableSpec, table_tennis_ball
from sim.table_tennis.world import MAX_ANGULAR_SPEED_RADPS, TableTennisWorld
from sim.world import BallSpec

RPS = 2.0 * math.pi  # rad/s per rev/s


@dataclass(frozen=True, eq=False)
class BounceComparison:
    """One measured bounce against the model (world frame; [m/s], [rad/s])."""

    name: str
    v_in: FloatArray
    w_in: FloatArray
    v_out: FloatArray
    w_out: FloatArray
    v_model: FloatArray
    w_model: FloatArray

    @property
    def dv_rel(self) -> float:
        """|v_out - v_model| / |v_in| [-]."""
        return float(np.linalg.norm(self.v_out - self.v_model) / np.linalg.norm(self.v_in))

    @property
    def dw_radps(self) -> float:
        """|w_out - w_model| [rad/s]."""
        return float(np.linalg.norm(self.w_out - self.w_model))

    def __repr__(self) -> str:
        return (f"{self.name}: v_out {np.round(self.v_out, 3)} model {np.round(self.v_model, 3)} "
                f"({100 * self.dv_rel:.2f} % of |v_in|); w_out {np.round(self.w_out, 1)} model "
                f"{np.round(self.w_model, 1)} ({self.dw_radps:.2f} rad/s)")


def incoming_spread() -> list[tuple[str, FloatArray, FloatArray]]:
    """(name, v_in [m/s], w_in [rad/s]) at contact: strokes towards +y, every kind of spin."""
    v = np.array([0.0, 5.0, -3.0])
    return [
        ("no spin", v, np.zeros(3)),
        ("topspin 60 rev/s", v, np.array([-60.0, 0.0, 0.0]) * RPS),
        ("backspin 60 rev/s", v, np.array([60.0, 0.0, 0.0]) * RPS),
        ("sidespin 60 rev/s", v, np.array([0.0, 0.0, 60.0]) * RPS),
        ("heavy topspin, fast", np.array([0.4, 10.0, -4.0]), np.array([-100.0, 0.0, 10.0]) * RPS),
        ("backspin, fast", np.array([-0.5, 10.0, -4.0]), np.array([80.0, 0.0, 0.0]) * RPS),
        ("slow, mixed", np.array([0.5, 3.0, -2.0]), np.array([-30.0, 5.0, 20.0]) * RPS),
        ("steep backspin", np.array([0.0, 2.0, -5.0]), np.array([100.0, 0.0, -30.0]) * RPS),
        ("sideways, topspin", np.array([1.5, 6.0, -2.5]), np.array([-40.0, 20.0, 0.0]) * RPS),
    ]


def world_bounce(world: TableTennisWorld, v_in: ArrayLike, w_in: ArrayLike, *, at_xy: tuple[float, float] = (0.1, 0.6),
                 steps_before: float = 2.4, dt_s: float = 1.0e-3) -> tuple[FloatArray, FloatArray, FloatArray,
                                                                               FloatArray]:
    """(v_in, w_in, v_out, w_out) of one bounce in `world`, measured at the physics rate.

    The ball starts `steps_before` physics steps of `dt_s` above the contact plane at table
    (x, y) `at_xy`, aimed to arrive there with about `v_in` [m/s] and spin `w_in` [rad/s].
    The returned v_in / w_in are the state at the last step before contact and v_out / w_out
    at the first step after, each carried to the contact time with that step's acceleration.
    """
    v0 = as_float_array(v_in, "v_in", (3,))
    w0 = as_float_array(w_in, "w_in", (3,))
    if v0[2] >= 0.0:
        raise InvalidInputError(f"v_in must move down (v_z < 0), got {v0.tolist()}")
    table = world.table
    h = -v0[2] * dt_s * steps_before
    p_contact = table.to_world(np.array([at_xy[0], at_xy[1], 0.0])) + table.normal * table.ball_radius_m
    p0 = p_contact + table.normal * h - v0 * (h / -v0[2]) * np.array([1.0, 1.0, 0.0])
    samples: list[tuple[float, FloatArray, FloatArray, FloatArray]] = []

    def record(t_s: float) -> None:
        lin, ang = world.client.getBaseVelocity(world.ball_id)
        lin, ang = np.asarray(lin), np.asarray(ang)
        samples.append((t_s, lin, ang, _acceleration(world, lin, ang)))

    world.release(p0, v0, dt_s, spin_radps=w0)
    for _ in range(int(math.ceil(steps_before)) + 3):
        world.advance_frame(on_substep=record)
        if world.bounces:
            break
    if not world.bounces:
        raise InvalidInputError("the ball did not bounce (aim it at the playing surface)")
    b = world.bounces[0]
    # Bullet holds the staggered velocity: v(t_k) = w_k + a dt / 2 (sim/world.py).
    before = [s for s in samples if s[0] <= b.t_s]
    after = [s for s in samples if s[0] > b.t_s]
    t_b, lin_b, ang_b, a_b = before[-1] if before else (0.0, *_released(world, v0, w0, dt_s))
    t_a, lin_a, ang_a, a_a = after[0]
    v_before = lin_b + 0.5 * dt_s * a_b + a_b * (b.t_s - t_b)
    v_after = lin_a + 0.5 * dt_s * a_a - a_a * (t_a - b.t_s)
    return v_before, ang_b, v_after, ang_a


def _acceleration(world: TableTennisWorld, v: FloatArray, w: FloatArray) -> FloatArray:
    """Gravity, drag and Magnus [m/s^2] at velocity `v` and spin `w` (v ~ the staggered one: O(dt))."""
    force = world.ball.drag_force_n(v) + world.ball.magnus_force_n(w, v)
    return np.array([0.0, 0.0, -world.g]) + force / world.ball.mass_kg


def _released(world: TableTennisWorld, v0: FloatArray, w0: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray,
                                                                                             FloatArray]:
    a0 = _acceleration(world, v0, w0)
    return v0 - 0.5 * dt_s * a0, w0, a0


def compare_bounces(ball: BallSpec | None = None, table: TableSpec | None = None,
                    cases: list[tuple[str, FloatArray, FloatArray]] | None = None, *,
                    native: bool = False, steps_before: float = 2.4) -> list[BounceComparison]:
    """Every case of `cases` (default `incoming_spread()`) bounced in a `TableTennisWorld`
    (or, `native`, by Bullet's own contact) against ``PhysicalBounce(e, mu)``."""
    ball = table_tennis_ball() if ball is None else ball
    table = TableSpec() if table is None else table
    model = table.bounce
    out = []
    with TableTennisWorld(ball, table) as world:
        axes = world.table.axes
        for name, v, w in incoming_spread() if cases is None else cases:
            if native:
                v_in, w_in, v_out, w_out = native_bullet_bounce(v, w, ball, table, steps_before=steps_before)
            else:
                v_in, w_in, v_out, w_out = world_bounce(world, v, w, steps_before=steps_before)
            v_m, w_m = model.in_world(v_in, w_in, axes, ball.radius_m)
            out.append(BounceComparison(name, v_in, w_in, v_out, w_out, v_m, w_m))
    return out


def native_bullet_bounce(v_in: ArrayLike, w_in: ArrayLike, ball: BallSpec | None = None,
                         table: TableSpec | None = None, *, steps_before: float = 2.4,
                         dt_s: float = 1.0e-3) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """(v_in, w_in, v_out, w_out) of Bullet's own contact: a bare world of the ball (hollow-sphere
    inertia, restitution e, angular clamp lifted) and the table top (friction mu, restitution 1:
    Bullet multiplies the two bodies' coefficients), gravity only. v_in / v_out are taken at the
    steps around the contact, without air forces (there are none here)."""
    ball = table_tennis_ball() if ball is None else ball
    table = TableSpec() if table is None else table
    v0 = as_float_array(v_in, "v_in", (3,))
    w0 = as_float_array(w_in, "w_in", (3,))
    r, m = ball.radius_m, ball.mass_kg
    g = 9.82
    with c_output_silenced():
        c = BulletClient(connection_mode=pybullet.DIRECT)
    try:
        c.setGravity(0.0, 0.0, -g)
        c.setPhysicsEngineParameter(fixedTimeStep=dt_s, numSubSteps=0, restitutionVelocityThreshold=0.0)
        length, width = table.size_m
        col = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=[0.5 * width, 0.5 * length,
                                                                      0.5 * table.top_thickness_m])
        top = c.createMultiBody(0.0, col, -1, [0.0, 0.0, table.height_m - 0.5 * table.top_thickness_m])
        bcol = c.createCollisionShape(pybullet.GEOM_SPHERE, radius=r)
        body = c.createMultiBody(m, bcol, -1, [0.0, 0.0, 2.0])
        inertia = 2.0 / 3.0 * m * r * r
        c.changeDynamics(body, -1, linearDamping=0.0, angularDamping=0.0, restitution=table.restitution,
                         lateralFriction=1.0, localInertiaDiagonal=[inertia] * 3, rollingFriction=0.0,
                         spinningFriction=0.0, maxJointVelocity=MAX_ANGULAR_SPEED_RADPS)
        c.changeDynamics(top, -1, restitution=1.0, lateralFriction=table.friction, rollingFriction=0.0,
                         spinningFriction=0.0)
        zc = table.height_m + r
        h = -v0[2] * dt_s * steps_before
        c.resetBasePositionAndOrientation(body, [0.0, 0.6, zc + h], [0.0, 0.0, 0.0, 1.0])
        c.resetBaseVelocity(body, v0.tolist(), w0.tolist())
        before = (v0, w0)
        for _ in range(int(math.ceil(steps_before)) + 6):
            c.stepSimulation()
            lin, ang = (np.asarray(x) for x in c.getBaseVelocity(body))
            if lin[2] > 0.0:
                return before[0], before[1], lin, ang
            before = (lin, ang)
        raise InvalidInputError("Bullet's ball did not bounce")
    finally:
        c.disconnect()
