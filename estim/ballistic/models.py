"""Ballistic motion models: gravity, quadratic drag and Magnus spin, with exact discrete Jacobians.

State vector x = [p_world (3) [m], v_world (3) [m/s]]; gravity is (0, 0, -g).
The acceleration (docs/sources.md, Achterhold et al. 2023 for the spin term) is

    a = -k |v| v + k_M (omega x v) - g e_z

with the drag constant k = rho Cd A / (2 m) [1/m], the Magnus constant k_M
(dimensionless, a constant of the ball) and the spin omega [rad/s], constant over
a flight.

- No drag and no spin (the thesis, eq. 4.7-4.9 of Lund 2002): exact propagation
  ``p(t+dt) = p + v dt - g dt^2/2 e_z``, ``v(t+dt) = v - g dt e_z``, i.e.
  ``x' = F(dt) x + u(dt)`` with the constant-velocity F.
- Otherwise classical RK4 in steps of at most `max_step_s` (`estim.ballistic.motion`,
  the one flight physics). The Jacobian of the discrete map is propagated through the
  same RK4 stages (forward-mode differentiation of the integrator), so it is exact for
  the map the estimators use.

Estimated parameters. An estimator that estimates k and/or omega holds them in
its state after [p, v]: the augmented state is x_aug = [p, v, (k), (omega)]
(`ParamLayout`: 6, 7, 9 or 10 entries, in that order). Internally every
propagation works on the full 10-vector z = [p, v, k, omega], the parameters
not estimated taken from the model, and selects the rows and columns of the
layout: one integrator and one Jacobian for every combination. One state takes
the compiled one-state forms (`rk4_one`, `rk4_one_jacobian`: the filters' per-frame path),
several states the numpy form (`rk4_step`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from estim.ballistic.motion import (
    DEFAULT_G,
    FULL_DIM,
    STATE_DIM,
    acceleration,
    events,
    full_jacobian,
    initial_phi,
    rk4_one,
    rk4_one_jacobian,
    rk4_step,
    step_count,
)
from estim.ballistic.motion.table import Table
from estim.errors import InvalidInputError
from estim.linalg import skew
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float, as_float_array, to_float

__all__ = [
    "DEFAULT_G", "DEFAULT_MAX_STEP_S", "DRAG_LAYOUT", "FULL_DIM", "GRAVITY_LAYOUT", "MAX_DRAG_K_PER_M",
    "MAX_PROPAGATION_S", "MAX_STEP_RANGE_S", "STATE_DIM", "BallisticModel", "ParamLayout", "check_dt",
    "check_process_noise", "gravity_input", "process_noise", "transition_matrix",
]
DEFAULT_MAX_STEP_S = 0.015   # RK4 step bound: 2 steps per 30 ms frame; error ~1e-10 m for sport balls
MAX_STEP_RANGE_S = (1e-4, 0.1)   # max_step_s allowed [s]: finer is round-off, coarser no longer RK4-accurate
MAX_DRAG_K_PER_M = 10.0      # [1/m]: a terminal speed of 1 m/s (a balloon falls faster); a ball is ~0.1
# Every propagation spans at most this [s] (either sign): no ball flight lasts a minute. It bounds the
# RK4 steps of one call (MAX_PROPAGATION_S / MAX_STEP_RANGE_S[0]) and refuses times in milliseconds.
# It is above twice `crossing.MAX_HORIZON_S`: a crossing search runs to that horizon from a state
# up to that horizon away from the first frame.
MAX_PROPAGATION_S = 60.0
E_Z = np.array([0.0, 0.0, 1.0])
_I3 = np.eye(3)


@dataclass(frozen=True)
class ParamLayout:
    """Which physical parameters an estimator holds in its state after [p, v].

    The augmented state is [p (3), v (3), k (1) if `drag`, omega (3) if `spin`].
    """

    drag: bool = False
    spin: bool = False

    @property
    def dim(self) -> int:
        return STATE_DIM + int(self.drag) + 3 * int(self.spin)

    @cached_property
    def full_index(self) -> np.ndarray:
        """Indices of the augmented state's entries in the full [p, v, k, omega]."""
        idx = list(range(6)) + ([6] if self.drag else []) + ([7, 8, 9] if self.spin else [])
        return np.array(idx)

    @property
    def k_index(self) -> int | None:
        return 6 if self.drag else None

    @property
    def spin_slice(self) -> slice | None:
        return slice(6 + int(self.drag), 9 + int(self.drag)) if self.spin else None

    @property
    def suffix(self) -> str:
        """The estimator-name suffix of this layout: "", "_drag", "_spin", "_drag_spin"."""
        return ("_drag" if self.drag else "") + ("_spin" if self.spin else "")

    @staticmethod
    def of_dim(dim: int) -> ParamLayout:
        """The layout of an augmented state of `dim` entries (6, 7, 9 or 10)."""
        try:
            return {6: ParamLayout(), 7: ParamLayout(True), 9: ParamLayout(False, True),
                    10: ParamLayout(True, True)}[dim]
        except KeyError:
            raise InvalidInputError(f"an augmented ballistic state has 6, 7, 9 or 10 entries, got {dim}") from None


GRAVITY_LAYOUT = ParamLayout()
DRAG_LAYOUT = ParamLayout(drag=True)


@dataclass(frozen=True)
class BallisticModel:
    """Gravity `g` [m/s^2], drag constant `drag_k_per_m` [1/m] (0 = no drag), Magnus
    constant `magnus_k` (dimensionless) and spin `spin_radps` (3,) [rad/s] in world.

    `max_step_s` bounds the RK4 step used with drag or spin. `table`: the ball bounces on it
    (`estim.Table`, its bounce model; `motion.events`), in every propagation and Jacobian.
    The spin is the ball's angular velocity: a bounce changes it (held in the full state
    through one propagation; estimators that estimate the spin carry it on).
    """

    g: float = DEFAULT_G
    drag_k_per_m: float = 0.0
    max_step_s: float = DEFAULT_MAX_STEP_S
    magnus_k: float = 0.0
    spin_radps: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))
    table: Table | None = None

    def __post_init__(self) -> None:
        for name in ("g", "drag_k_per_m", "max_step_s", "magnus_k"):
            object.__setattr__(self, name, as_float(getattr(self, name), name, finite=False))
        if not (math.isfinite(self.g) and self.g >= 0.0):
            raise InvalidInputError(f"g must be finite and >= 0, got {self.g!r}")
        if not (math.isfinite(self.drag_k_per_m) and 0.0 <= self.drag_k_per_m <= MAX_DRAG_K_PER_M):
            raise InvalidInputError(f"drag_k_per_m must be in [0, {MAX_DRAG_K_PER_M:g}] [1/m] (a ball's is about "
                                    f"0.1), got {self.drag_k_per_m!r}")
        lo, hi = MAX_STEP_RANGE_S
        if not (math.isfinite(self.max_step_s) and lo <= self.max_step_s <= hi):
            raise InvalidInputError(f"max_step_s must be in [{lo:g}, {hi:g}] [s], got {self.max_step_s!r}")
        if not (math.isfinite(self.magnus_k) and self.magnus_k >= 0.0):
            raise InvalidInputError(f"magnus_k must be finite and >= 0, got {self.magnus_k!r}")
        w = as_float_array(self.spin_radps, "spin_radps [rad/s]", (3,))
        object.__setattr__(self, "spin_radps", tuple(float(c) for c in w))
        if self.table is not None and not isinstance(self.table, Table):
            raise InvalidInputError(f"table must be an estim.Table, got {type(self.table).__name__}")

    @property
    def has_drag(self) -> bool:
        return self.drag_k_per_m > 0.0

    @property
    def has_spin(self) -> bool:
        return self.magnus_k > 0.0 and any(self.spin_radps)

    @property
    def is_linear(self) -> bool:
        """Gravity only, no table: the exact linear map x' = F x + u."""
        return not (self.has_drag or self.has_spin or self.table is not None)

    @property
    def spin_world(self) -> FloatArray:
        return np.array(self.spin_radps)

    @property
    def gravity_world(self) -> FloatArray:
        return np.array([0.0, 0.0, -self.g])

    def with_drag(self, drag_k_per_m: float) -> BallisticModel:
        return replace(self, drag_k_per_m=drag_k_per_m)    # checked by __post_init__

    def with_spin(self, spin_radps: ArrayLike) -> BallisticModel:
        return replace(self, spin_radps=spin_radps)

    def with_table(self, table: Table | None) -> BallisticModel:
        """This model bouncing on `table` (None: in free flight)."""
        return replace(self, table=table)

    # ------------------------------------------------------------------ accelerations
    def acceleration(self, v_world: FloatArray, drag_k_per_m: float | None = None) -> FloatArray:
        """a = -k |v| v + k_M (omega x v) - g e_z [m/s^2] for velocities (..., 3)."""
        k = self.drag_k_per_m if drag_k_per_m is None else drag_k_per_m
        v = np.asarray(v_world, dtype=np.float64)
        return acceleration(v, k, self.spin_world, self.magnus_k if self.has_spin else 0.0, self.g)

    # ------------------------------------------------------------------ full state [p, v, k, omega]
    def full_state(self, x_aug: FloatArray, layout: ParamLayout) -> FloatArray:
        """[p, v, k, omega] (..., 10) from an augmented state, parameters not in it from the model."""
        x_aug = np.asarray(x_aug, dtype=np.float64)
        z = np.empty(x_aug.shape[:-1] + (FULL_DIM,))
        z[..., :6] = x_aug[..., :6]
        z[..., 6] = x_aug[..., layout.k_index] if layout.drag else self.drag_k_per_m
        z[..., 7:10] = x_aug[..., layout.spin_slice] if layout.spin else self.spin_world
        return z

    def propagate_state(self, x_aug: FloatArray, dt_s: float, layout: ParamLayout = GRAVITY_LAYOUT) -> FloatArray:
        """The augmented state (..., layout.dim) after `dt_s` [s] (parameters constant)."""
        dt_s = check_dt(dt_s)
        x_aug = np.asarray(x_aug, dtype=np.float64)
        z = self.full_state(x_aug, layout)
        if self._gravity_only(z):
            out = x_aug.copy()
            out[..., :6] = _propagate_gravity(x_aug[..., :6], dt_s, self.g)
            return out
        z_new = self._rk4(z, dt_s)
        return z_new[..., layout.full_index]

    def propagate_state_jacobian(self, x_aug: FloatArray, dt_s: float,
                                 layout: ParamLayout = GRAVITY_LAYOUT) -> tuple[FloatArray, FloatArray]:
        """(x_aug', d x_aug'/d x_aug) for one augmented state; exact for the discrete map."""
        dt_s = check_dt(dt_s)
        x_aug = np.asarray(x_aug, dtype=np.float64)
        z = self.full_state(x_aug, layout)
        if self._gravity_only(z):
            # Exact drag-free map; the parameter columns have closed forms at k = 0, omega = 0.
            dim = layout.dim
            Phi = np.eye(dim)
            Phi[:6, :6] = transition_matrix(dt_s)
            if layout.drag:
                Phi[:6, 6] = _drag_sensitivity_at_zero(z[:6], dt_s, self.g)
            if layout.spin:
                Phi[:6, layout.spin_slice] = _spin_sensitivity_at_zero(z[:6], dt_s, self.g, self.magnus_k)
            out = x_aug.copy()
            out[:6] = _propagate_gravity(x_aug[:6], dt_s, self.g)
            return out, Phi
        z_new, Phi = self._full_with_jacobian(z, float(dt_s))
        idx = layout.full_index
        return z_new[idx], Phi[np.ix_(idx, idx)]

    def propagate_state_jacobian_batch(self, x_aug: FloatArray, dt_s: FloatArray,
                                       layout: ParamLayout = GRAVITY_LAYOUT) -> tuple[FloatArray, FloatArray]:
        """`propagate_state_jacobian` for M states (M, layout.dim) over their own dt_s (M,) in one
        vectorised pass: ((M, dim), (M, dim, dim)). The same RK4 map and exact Jacobian; every
        state takes the step count of the longest dt (the step bound still holds for each)."""
        z = self.full_state(np.asarray(x_aug, dtype=np.float64), layout)
        dt = np.broadcast_to(_check_spans(dt_s, "dt_s"), z.shape[:1])
        z0 = z
        n_steps = self._steps(float(np.abs(dt).max()))
        h = dt / n_steps
        phi = initial_phi(z.shape[0])
        redo = np.zeros(z.shape[0], dtype=bool)
        for _ in range(n_steps):
            z_next, phi = rk4_step(z, h, g=self.g, magnus_k=self.magnus_k, phi=phi)
            if self.table is not None:
                redo |= events.crossing_mask(self.table, z[:, :3], z_next[:, :3])
            z = z_next
        Phi = full_jacobian(phi)
        for i in np.flatnonzero(redo):        # through the table: the event path (few members)
            z[i], Phi[i] = self._through_table(z0[i], float(dt[i]), jacobian=True)
        idx = layout.full_index
        return z[:, idx], Phi[:, idx][:, :, idx]

    def trajectory(self, x_aug: FloatArray, t_rel_s: FloatArray, layout: ParamLayout = GRAVITY_LAYOUT,
                   jacobian: bool = True) -> tuple[FloatArray, FloatArray | None]:
        """One augmented state carried to many times (T,) [s] relative to it (any order, either
        sign): the states (T, dim) and d state/d x_aug (T, dim, dim) when `jacobian`.

        One pass forward through the later times and one backward through the earlier, each
        time from the one before it, with the Jacobians chained: O(span) steps, where
        `propagate_state_jacobian_batch` of the same state repeated takes O(T x span) once
        members must take the table's event path one by one."""
        x_aug = np.asarray(x_aug, dtype=np.float64)
        tau = _check_spans(t_rel_s, "t_rel_s")
        dim = layout.dim
        if self.table is None:
            states, Phi = self.propagate_state_jacobian_batch(np.repeat(x_aug[None], tau.shape[0], axis=0), tau, layout)
            return states, (Phi if jacobian else None)
        z0 = self.full_state(x_aug, layout)
        idx = layout.full_index
        sub = np.ix_(idx, idx)
        out = np.empty((tau.shape[0], dim))
        jac = np.empty((tau.shape[0], dim, dim)) if jacobian else None
        orders = (np.flatnonzero(tau >= 0.0)[np.argsort(tau[tau >= 0.0], kind="stable")],
                  np.flatnonzero(tau < 0.0)[np.argsort(-tau[tau < 0.0], kind="stable")])
        if not jacobian:                      # the same passes, each in one call (`events.propagate_to_times`)
            for order in orders:
                if order.size:
                    out[order] = events.propagate_to_times(z0, tau[order], self.table, g=self.g,
                                                           magnus_k=self.magnus_k, max_step_s=self.max_step_s)[:, idx]
            return out, None
        for order in orders:
            z, t_now = z0, 0.0
            J = np.eye(FULL_DIM)
            for i in order:
                span = float(tau[i]) - t_now
                if span != 0.0:
                    z, Ji = self._through_table(z, span, True)
                    J = Ji @ J
                    t_now = float(tau[i])
                out[i] = z[idx]
                jac[i] = J[sub]
        return out, jac

    def _through_table(self, z: FloatArray, dt_s: float, jacobian: bool,
                       bounces: list | None = None) -> tuple[FloatArray, FloatArray | None]:
        """One full state carried `dt_s` through the bounces on the table (`motion.events`)."""
        return events.propagate_one(z, dt_s, self.table, g=self.g, magnus_k=self.magnus_k,
                                    max_step_s=self.max_step_s, jacobian=jacobian, events=bounces)

    def bounce_events(self, x_aug: FloatArray, dt_s: float,
                      layout: ParamLayout = GRAVITY_LAYOUT) -> list[events.BounceEvent]:
        """The bounces met carrying one augmented state `dt_s` [s] (either sign), with their
        derivatives with respect to the full state [p, v, k, omega] (`motion.events.BounceEvent`)."""
        if self.table is None:
            return []
        found: list[events.BounceEvent] = []
        self._through_table(self.full_state(np.asarray(x_aug, dtype=np.float64), layout), check_dt(dt_s), True, found)
        return found

    def _gravity_only(self, z: FloatArray) -> bool:
        if self.table is not None:
            return False
        return bool(np.all(z[..., 6] == 0.0) and (self.magnus_k == 0.0 or np.all(z[..., 7:10] == 0.0)))

    def _steps(self, span_s: float) -> int:
        """RK4 steps for a span [s]: at least one, none longer than `max_step_s`."""
        return max(1, step_count(span_s, self.max_step_s))

    def _full_with_jacobian(self, z: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
        if self.table is not None:
            return self._through_table(z, dt_s, jacobian=True)  # type: ignore[return-value]
        n_steps = self._steps(dt_s)
        z_new, phi = rk4_one_jacobian(z, dt_s / n_steps, n_steps, self.g, self.magnus_k)
        return z_new, full_jacobian(phi)

    def _rk4(self, z: FloatArray, dt_s: float) -> FloatArray:
        n_steps = self._steps(dt_s)
        h = dt_s / n_steps
        if z.ndim == 1:
            if self.table is not None:
                return self._through_table(z, dt_s, jacobian=False)[0]
            return rk4_one(z, h, n_steps, self.g, self.magnus_k)
        shape = z.shape
        z = z.reshape(-1, FULL_DIM)
        z0 = z
        redo = np.zeros(z.shape[0], dtype=bool)
        for _ in range(n_steps):
            z_next, _ = rk4_step(z, h, g=self.g, magnus_k=self.magnus_k)
            if self.table is not None:
                redo |= events.crossing_mask(self.table, z[:, :3], z_next[:, :3])
            z = z_next
        for i in np.flatnonzero(redo):
            z[i] = self._through_table(z0[i], dt_s, jacobian=False)[0]
        return z.reshape(shape)

    # ------------------------------------------------------------------ the [p, v] interface
    def propagate(self, x: FloatArray, dt_s: float, drag_k_per_m: float | None = None) -> FloatArray:
        """The state after `dt_s` [s] (may be negative: backwards; at most `MAX_PROPAGATION_S`
        either way). x: (6,) or (N, 6).

        `drag_k_per_m` overrides the model's k (any sign: filters that hold k in
        their state may pass it slightly below 0, see `_UkfBackend`).

        Raises
        ------
        InvalidInputError
            `dt_s` is not a finite real number (a string, a bool, None, an array or a complex
            is refused) or is beyond the horizon; or the RK4 result is not finite (steps of
            `max_step_s` too long for the drag at the ball's speed).
        """
        if drag_k_per_m is None:
            out = self.propagate_state(x, dt_s)
        else:
            x = np.asarray(x, dtype=np.float64)
            k = as_float(drag_k_per_m, "drag_k_per_m")
            aug = np.concatenate([x, np.full(x.shape[:-1] + (1,), k)], axis=-1)
            out = self.propagate_state(aug, dt_s, DRAG_LAYOUT)[..., :6]
        if self.drag_k_per_m or self.magnus_k or drag_k_per_m is not None:   # RK4: may be unstable
            self._check_result(out, x, dt_s, drag_k_per_m)
        return out

    def propagate_with_jacobian(
        self, x: FloatArray, dt_s: float, drag_k_per_m: float | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(x', dx'/dx (6, 6), dx'/dk (6,)) for one state x (6,).

        dx'/dk is the sensitivity to the drag constant, used by estimators that
        hold k in their state. At k = 0 (and no spin) the map is the exact
        drag-free one and dx'/dk has the closed form of `_drag_sensitivity_at_zero`.
        """
        k = self.drag_k_per_m if drag_k_per_m is None else as_float(drag_k_per_m, "drag_k_per_m")
        x_aug = np.append(np.asarray(x, dtype=np.float64), k)
        x_new, Phi = self.propagate_state_jacobian(x_aug, dt_s, DRAG_LAYOUT)
        self._check_result(x_new, x, dt_s, k)
        return x_new[:6], Phi[:6, :6], Phi[:6, 6]

    def _check_result(self, out: FloatArray, x: ArrayLike, dt_s: float, drag_k_per_m: float | None) -> None:
        """`InvalidInputError` if a state propagated by the [p, v] interface is not finite."""
        total = sum(out.tolist()) if out.ndim == 1 else out.sum()     # a Python sum: the cheapest test of one state
        if math.isfinite(total) or np.isfinite(out).all():
            return
        x = np.asarray(x, dtype=np.float64)
        if not np.isfinite(x).all():
            raise InvalidInputError(f"x holds NaN or inf: {x.tolist()}")
        k = self.drag_k_per_m if drag_k_per_m is None else drag_k_per_m
        speed = float(np.linalg.norm(x[..., 3:6], axis=-1).max())
        raise InvalidInputError(f"the state after dt_s = {float(dt_s):g} s is not finite: RK4 steps of max_step_s = "
                                f"{self.max_step_s:g} s are unstable for drag_k_per_m = {k:g} [1/m] at {speed:.3g} m/s "
                                "(give a smaller max_step_s)")


def check_dt(dt_s: object, name: str = "dt_s") -> float:
    """`dt_s` [s] of one propagation as a float, within +-`MAX_PROPAGATION_S`, or `InvalidInputError`
    (`as_float`'s rules: no bool, string, complex, array, NaN or inf). Cheap for a float: it is on
    the filters' per-frame path."""
    if isinstance(dt_s, float) and -MAX_PROPAGATION_S <= dt_s <= MAX_PROPAGATION_S:   # fast path (np.float64 too)
        return dt_s
    if isinstance(dt_s, np.ndarray) and dt_s.ndim > 0:
        raise InvalidInputError(f"{name} must be one time span [s], got an array of shape {dt_s.shape}")
    dt = as_float(dt_s, f"{name} [s]")
    if abs(dt) > MAX_PROPAGATION_S:
        raise InvalidInputError(f"{name} = {dt:g} s is beyond the {MAX_PROPAGATION_S:g} s a propagation may span "
                                "(no ball flight lasts as long: are the times in seconds?)")
    return dt


def _check_spans(dt_s: ArrayLike, name: str) -> FloatArray:
    """Time spans [s] as a float64 array, each finite and within +-`MAX_PROPAGATION_S` (`check_dt`)."""
    dt = to_float(dt_s, name)
    if dt.size and not float(np.abs(dt).max()) <= MAX_PROPAGATION_S:
        if not np.isfinite(dt).all():
            raise InvalidInputError(f"{name} holds NaN or inf")
        raise InvalidInputError(f"{name} reaches {float(np.abs(dt).max()):g} s, beyond the {MAX_PROPAGATION_S:g} s "
                                "a propagation may span (no ball flight lasts as long: are the times in seconds?)")
    return dt


def transition_matrix(dt_s: float) -> FloatArray:
    """F(dt) of the drag-free model: p' = p + v dt, v' = v (gravity enters as `gravity_input`)."""
    F = np.eye(STATE_DIM)
    F[0:3, 3:6] = dt_s * np.eye(3)
    return F


def gravity_input(dt_s: float, g: float) -> FloatArray:
    """u(dt) with x' = F x + u: (-g dt^2/2 e_z, -g dt e_z) (eq. 4.9 of Lund 2002)."""
    u = np.zeros(STATE_DIM)
    u[2] = -0.5 * g * dt_s**2
    u[5] = -g * dt_s
    return u


def process_noise(dt_s: float, q_m2ps3: float, dim: int = STATE_DIM) -> FloatArray:
    """Q(dt) of continuous white-noise acceleration with spectral density q [m^2/s^3] per axis.

    Q = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]] on [p, v] (the discretised
    Wiener-process acceleration model; it covers small unmodelled accelerations),
    zero on the parameters of an augmented state of `dim` entries (constant over
    a flight). The one place the process noise is written.
    """
    dt = abs(dt_s)
    Q = np.zeros((dim, dim))
    if q_m2ps3 == 0.0:
        return Q
    Q[0:3, 0:3] = dt**3 / 3.0 * _I3
    Q[0:3, 3:6] = Q[3:6, 0:3] = dt**2 / 2.0 * _I3
    Q[3:6, 3:6] = dt * _I3
    return q_m2ps3 * Q


def check_process_noise(process_noise_q: object) -> float:
    """`process_noise_q` as a float q >= 0 [m^2/s^3], or `InvalidInputError`."""
    q = as_float(process_noise_q, "process_noise_q [m^2/s^3]", finite=False)
    if not (math.isfinite(q) and 0.0 <= q <= MAX_PROCESS_NOISE_Q):
        raise InvalidInputError(f"process_noise_q must be in [0, {MAX_PROCESS_NOISE_Q:g}] [m^2/s^3] (beyond it the "
                                f"motion model says nothing), got {process_noise_q!r}")
    return q


MAX_PROCESS_NOISE_Q = 1e6     # [m^2/s^3]: a white acceleration of 1000 m/s^2 per root second


_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(8)


def _drag_sensitivity_at_zero(x: FloatArray, dt_s: float, g: float) -> FloatArray:
    """dx(dt)/dk at k = 0 along the drag-free parabola.

    At k = 0 the sensitivity s = dx/dk obeys s_p' = s_v, s_v' = -|v(t)| v(t)
    (the k-derivative of -k |v| v; the term in s_v vanishes with k), with
    v(t) = v0 - g t e_z. Hence s_v(T) = -int_0^T |v| v dt and
    s_p(T) = -int_0^T (T - t) |v| v dt, integrated by composite 8-point
    Gauss-Legendre quadrature on pieces of at most 0.05 s (|v| is smooth unless
    the throw is vertical).
    """
    T = float(dt_s)
    out = np.zeros(STATE_DIM)
    if T == 0.0:
        return out
    n_pieces = max(1, math.ceil(abs(T) / 0.05))
    edges = np.linspace(0.0, T, n_pieces + 1)
    half = 0.5 * (edges[1:] - edges[:-1])
    mid = 0.5 * (edges[1:] + edges[:-1])
    t = (mid[:, None] + half[:, None] * _GL_NODES[None, :]).ravel()
    w = (half[:, None] * _GL_WEIGHTS[None, :]).ravel()
    v = x[3:6][None, :] - g * t[:, None] * E_Z[None, :]
    f = np.linalg.norm(v, axis=1)[:, None] * v
    out[3:6] = -(w[:, None] * f).sum(axis=0)
    out[0:3] = -(w[:, None] * (T - t)[:, None] * f).sum(axis=0)
    return out


def _spin_sensitivity_at_zero(x: FloatArray, dt_s: float, g: float, magnus_k: float) -> FloatArray:
    """dx(dt)/d omega (6, 3) at k = 0, omega = 0 along the parabola, in closed form.

    s_v' = k_M d(omega x v)/d omega = -k_M [v(t)]x, so
    s_v(T) = -k_M [int_0^T v dt]x = -k_M [v0 T - g T^2/2 e_z]x and
    s_p(T) = -k_M [int_0^T (T - t) v dt]x = -k_M [v0 T^2/2 - g T^3/6 e_z]x.
    """
    T = float(dt_s)
    v0 = x[3:6]
    out = np.zeros((STATE_DIM, 3))
    out[3:6] = -magnus_k * skew(v0 * T - 0.5 * g * T**2 * E_Z)
    out[0:3] = -magnus_k * skew(0.5 * v0 * T**2 - g * T**3 / 6.0 * E_Z)
    return out


def _propagate_gravity(x: FloatArray, dt_s: float, g: float) -> FloatArray:
    x = np.asarray(x, dtype=np.float64)
    out = x.copy()
    out[..., 0:3] = x[..., 0:3] + dt_s * x[..., 3:6]
    out[..., 2] -= 0.5 * g * dt_s**2
    out[..., 5] -= g * dt_s
    return out
