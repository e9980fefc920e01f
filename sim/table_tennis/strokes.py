"""Strokes aimed at the far half: release, speed, spin and a bounce target drawn, the
direction of the stroke solved.

Drawing elevation and azimuth independently, as `sim.scenario.ThrowDistribution` does,
would put few table-tennis strokes on the table: at 4-12 m/s with up to 75 rev/s of spin
(the Magnus acceleration of a 40 mm ball at 60 rev/s and 8 m/s is 17 m/s^2, more than g)
the landing point moves by metres. A player aims instead, and so does `StrokeDistribution`:
each stroke draws its release point, speed, spin and a bounce target on the far half (each
from a normal distribution truncated at 3 standard deviations, like the throws), then
solves the elevation and azimuth (Newton's method on the flight of the estimators' model:
gravity, quadratic drag, Magnus, RK4 at 2 ms) that put the first bounce on the target.

A stroke is kept only if, in that model flight, the ball clears the net by 1 cm, bounces
first on the far half, does not touch the table again, and crosses the hitting plane (the
catch plane beyond the far end line) above the table's height within `max_flight_s`.
Otherwise the whole stroke is drawn again from the same generator (so a stroke still
depends only on the seed and its index). The flight in the world (leapfrog at the physics
rate, the bounce model at contact) is the same physics, so it bounces where aimed to a
fraction of a millimetre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from estim import Plane
from estim.ballistic.motion.table import Table
from estim.errors import InvalidInputError
from estim.typing import FloatArray
from sim.world import BallSpec

MAX_ATTEMPTS = 200          # strokes drawn before giving up on one
NET_CLEARANCE_M = 0.01      # above the net's top, ball surface
AIM_TOLERANCE_M = 5.0e-4
_DT_S = 2.0e-3              # RK4 step of the aiming model


def release_velocity(speed_mps: float, elevation_rad: float, azimuth_rad: float) -> FloatArray:
    """As `sim.scenario.release_velocity` (eq. 4.7-4.9): azimuth 180 deg is towards +y."""
    ce = math.cos(elevation_rad)
    return speed_mps * np.array([-ce * math.sin(azimuth_rad), -ce * math.cos(azimuth_rad), math.sin(elevation_rad)])


@dataclass(frozen=True, eq=False)
class StrokeOutcome:
    """The aiming model's flight of one stroke (world frame)."""

    ok: bool
    why: str
    t_bounce_s: float = math.nan
    p_bounce_world: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    t_plane_s: float = math.nan
    p_plane_world: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    net_clearance_m: float = math.nan


@dataclass(frozen=True, eq=False)
class StrokeDistribution:
    """Strokes from the player's end aimed at a bounce point on the far half (module docstring).

    Parameters
    ----------
    p0_m, p0_std_m : (3,)
        Release point in world [m] and its spread.
    speed_mps, speed_std_mps : float
        Release speed [m/s] and its spread.
    aim_m, aim_std_m : (2,)
        Bounce target (x, y) in the table frame [m] (y > 0: the far half) and its spread.
    spin_radps, spin_std_radps : (3,)
        Spin (angular velocity) at release in world [rad/s] and its spread (per axis).
    ball : BallSpec
        Drag and Magnus constants of the aiming model.
    g : float
        Gravity [m/s^2].
    table : estim.Table
        The table (its bounce model included).
    net_height_m : float
        Net top above the playing surface [m].
    catch_plane : estim.Plane
        The hitting plane the ball must reach after its bounce.
    max_flight_s : float
        Latest crossing of the hitting plane [s] (the frames simulated).
    """

    p0_m: FloatArray
    p0_std_m: FloatArray
    speed_mps: float
    speed_std_mps: float
    aim_m: FloatArray
    aim_std_m: FloatArray
    spin_radps: FloatArray
    spin_std_radps: FloatArray
    ball: BallSpec
    g: float
    table: Table
    net_height_m: float
    catch_plane: Plane
    max_flight_s: float

    # ------------------------------------------------------------------ the ThrowDistribution interface
    @property
    def is_random(self) -> bool:
        return bool(self.p0_std_m.any() or self.speed_std_mps or self.aim_std_m.any() or self.spin_std_radps.any())

    @property
    def has_spin(self) -> bool:
        return bool(self.spin_radps.any() or self.spin_std_radps.any())

    def nominal(self) -> tuple[FloatArray, FloatArray]:
        """The nominal stroke (p0 [m], v0 [m/s]): the mean release, speed and spin aimed at the mean target."""
        v0 = self.solve(self.p0_m, self.speed_mps, self.aim_m, self.spin_radps)
        if v0 is None:
            raise InvalidInputError("the nominal stroke cannot reach its aim point")
        return self.p0_m.copy(), v0

    def sample(self, rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
        """(p0, v0) of one stroke (its spin: `sample_release`)."""
        p0, v0, _ = self.sample_release(rng)
        return p0, v0

    def sample_spin(self, rng: np.random.Generator) -> FloatArray:
        raise InvalidInputError("a stroke's spin is drawn with its release: use sample_release(rng)")

    def sample_release(self, rng: np.random.Generator) -> tuple[FloatArray, FloatArray, FloatArray]:
        """One kept stroke (p0 [m], v0 [m/s], spin [rad/s]) drawn from `rng` (module docstring)."""
        for _ in range(MAX_ATTEMPTS):
            z = np.clip(rng.standard_normal(9), -3.0, 3.0)
            p0 = self.p0_m + self.p0_std_m * z[0:3]
            speed = self.speed_mps + self.speed_std_mps * z[3]
            aim = self.aim_m + self.aim_std_m * z[4:6]
            spin = self.spin_radps + self.spin_std_radps * z[6:9]
            if speed <= 0.0:
                continue
            v0 = self.solve(p0, float(speed), aim, spin)
            if v0 is not None and self.outcome(p0, v0, spin).ok:
                return p0, v0, spin
        raise InvalidInputError(f"no stroke of {MAX_ATTEMPTS} drawn reached the far half and the hitting plane: "
                                "narrow the spreads")

    # ------------------------------------------------------------------ the aiming model
    def _accel(self, v: FloatArray, w: FloatArray) -> FloatArray:
        """(B, 3) gravity, drag, Magnus at velocities (B, 3) and spins (B, 3)."""
        k, km = self.ball.drag_k_per_m, self.ball.magnus_k
        a = -k * np.linalg.norm(v, axis=1, keepdims=True) * v + km * np.cross(w, v)
        a[:, 2] -= self.g
        return a

    def _rk4(self, x: FloatArray, w: FloatArray, dt: float) -> FloatArray:
        def f(s: FloatArray) -> FloatArray:
            return np.concatenate([s[:, 3:], self._accel(s[:, 3:], w)], axis=1)

        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def _first_contact(self, p0: FloatArray, v0: FloatArray, w: FloatArray, t_max: float) -> FloatArray:
        """(B, 4): time [s] and centre (3,) [m] where each flight first meets the contact plane
        moving down (NaN if not by `t_max`), wherever its foot is."""
        x = np.concatenate([p0, v0], axis=1)
        out = np.full((x.shape[0], 4), np.nan)
        open_ = np.ones(x.shape[0], dtype=bool)
        gap = self.table.gap(x[:, :3])
        t = 0.0
        while open_.any() and t < t_max:
            x1 = self._rk4(x, w, _DT_S)
            gap1 = self.table.gap(x1[:, :3])
            hit = open_ & (gap > 0.0) & (gap1 <= 0.0)
            if hit.any():
                f = gap[hit] / (gap[hit] - gap1[hit])
                out[hit, 0] = t + f * _DT_S
                out[hit, 1:] = x[hit, :3] + f[:, None] * (x1[hit, :3] - x[hit, :3])
                open_ &= ~hit
            x, gap, t = x1, gap1, t + _DT_S
        return out

    def solve(self, p0: FloatArray, speed: float, aim_xy: FloatArray, spin: FloatArray) -> FloatArray | None:
        """The release velocity (3,) [m/s] of `speed` whose first contact is at table (x, y) `aim_xy`,
        the lower of the two arcs; None when Newton's method does not get there."""
        target = self.table.to_world(np.array([aim_xy[0], aim_xy[1], 0.0]))
        d_xy = target[:2] - p0[:2]
        dist = float(np.hypot(*d_xy))
        azimuth = math.atan2(-d_xy[0], -d_xy[1])
        h = (target[2] + self.table.ball_radius_m) - p0[2]
        dir_h = np.array([d_xy[0], d_xy[1], 0.0]) / dist
        g_eff = self.g - self.ball.magnus_k * float(np.cross(spin, speed * dir_h)[2])
        g_eff = min(max(g_eff, 2.0), 40.0)
        disc = speed**4 - g_eff * (g_eff * dist**2 + 2.0 * h * speed**2)
        elevation = math.atan((speed**2 - math.sqrt(disc)) / (g_eff * dist)) if disc > 0 else math.radians(30.0)
        eps = 1.0e-4
        w = np.tile(spin, (3, 1))
        p = np.tile(p0, (3, 1))
        to_table = self.table.axes[:, :2]
        for _ in range(12):
            v = np.stack([release_velocity(speed, elevation, azimuth),
                          release_velocity(speed, elevation + eps, azimuth),
                          release_velocity(speed, elevation, azimuth + eps)])
            hit = self._first_contact(p, v, w, self.max_flight_s)
            if np.isnan(hit[:, 0]).any():
                return None
            xy = (hit[:, 1:] - self.table.point_m) @ to_table
            err = xy[0] - aim_xy
            if np.abs(err).max() < AIM_TOLERANCE_M:
                return v[0]
            J = np.column_stack([(xy[1] - xy[0]) / eps, (xy[2] - xy[0]) / eps])
            try:
                step = np.linalg.solve(J, -err)
            except np.linalg.LinAlgError:
                return None
            step = np.clip(step, -0.2, 0.2)
            elevation += float(step[0])
            azimuth += float(step[1])
            if not -1.2 < elevation < 1.2:
                return None
        return None

    def outcome(self, p0: FloatArray, v0: FloatArray, spin: FloatArray) -> StrokeOutcome:
        """The aiming model's whole flight of a stroke: net, first bounce, second contact, hitting plane."""
        table, plane = self.table, self.catch_plane
        half_length = 0.5 * table.size_m[0]
        x = np.concatenate([p0, v0])[None]
        w = np.asarray(spin, dtype=np.float64)[None].copy()
        t, bounced = 0.0, False
        clearance = math.inf
        t_b, p_b = math.nan, np.full(3, np.nan)
        q_prev = table.to_table(x[0, :3])
        gap, dist = float(table.gap(x[0, :3])), float(plane.signed_distance(x[0, :3]))
        while t < self.max_flight_s:
            x1 = self._rk4(x, w, _DT_S)
            q1 = table.to_table(x1[0, :3])
            gap1, dist1 = float(table.gap(x1[0, :3])), float(plane.signed_distance(x1[0, :3]))
            if q_prev[1] < 0.0 <= q1[1] and not bounced:  # over the net
                f = -q_prev[1] / (q1[1] - q_prev[1])
                z_net = q_prev[2] + f * (q1[2] - q_prev[2])
                clearance = z_net - table.ball_radius_m - self.net_height_m
                if clearance < NET_CLEARANCE_M:
                    return StrokeOutcome(False, "net", net_clearance_m=clearance)
            if gap > 0.0 >= gap1:
                f = gap / (gap - gap1)
                xc = x[0] + f * (x1[0] - x[0])
                qc = table.to_table(xc[:3])
                if table.on_table(xc[:3]):
                    if bounced:
                        return StrokeOutcome(False, "second bounce", t_b, p_b, net_clearance_m=clearance)
                    if not 0.0 < qc[1] <= half_length:
                        return StrokeOutcome(False, "own half" if qc[1] <= 0.0 else "long",
                                             net_clearance_m=clearance)
                    t_b, p_b, bounced = t + f * _DT_S, xc[:3].copy(), True
                    v_plus, w_plus = table.bounce.in_world(xc[3:], w[0], table.axes, table.ball_radius_m)
                    w = w_plus[None].copy()
                    x = np.concatenate([xc[:3], v_plus])[None]
                    # the rest of the step after the bounce
                    x1 = self._rk4(x, w, (1.0 - f) * _DT_S)
                    q1 = table.to_table(x1[0, :3])
                    gap1, dist1 = float(table.gap(x1[0, :3])), float(plane.signed_distance(x1[0, :3]))
                elif not bounced:
                    return StrokeOutcome(False, "missed the table", net_clearance_m=clearance)
            if dist < 0.0 <= dist1:
                if not bounced:
                    return StrokeOutcome(False, "no bounce", net_clearance_m=clearance)
                f = -dist / (dist1 - dist)
                p_pl = x[0, :3] + f * (x1[0, :3] - x[0, :3])
                if table.gap(p_pl) < 0.0:
                    return StrokeOutcome(False, "low at the hitting plane", t_b, p_b, net_clearance_m=clearance)
                return StrokeOutcome(True, "ok", t_b, p_b, t + f * _DT_S, p_pl, clearance)
            x, q_prev, gap, dist, t = x1, q1, gap1, dist1, t + _DT_S
        return StrokeOutcome(False, "slow", t_b, p_b, net_clearance_m=clearance)
