"""The bounce as an event of the flight: RK4 through a table contact, with the exact Jacobian.

The flight of `rk4` is integrated step by step. A step in which the ball centre meets the
table's contact plane moving towards it, with its contact point on the table (`Table`), is
split at the contact time tau: the RK4 step of length tau reaches the contact, the table's
bounce model resets (v, omega), and a step of the rest of the length continues. tau is the
root of the gap of that RK4 step of length tau (Newton, from the secant of the whole step),
so the event lies on the same discrete map the estimators use.

The Jacobian through the event is the saltation matrix of a hybrid system with guard
gamma(z) = n . p - c and reset z+ = R(z-) (Aizerman and Gantmacher 1958; Hiskens and Pai
2000, docs/sources.md):

    Xi = DR + (f+ - DR f-) (d gamma/dz) / ((d gamma/dz) f-)                       (1)

with f = dz/dt = [v, a(v), 0, 0] just before (f-) and after (f+) the reset: the contact time
moves with the initial state, and (1) is the derivative that accounts for it. The Jacobian of
a step with a bounce is Phi(h - tau) Xi Phi(tau).

Backwards in time the same event runs in reverse: a ball leaving the table (moving away
from it) that meets the contact plane going back is carried through the inverse bounce.

A state that starts already inside the contact plane (by less than the ball radius, moving
into it, over the table: an estimate a millimetre low) bounces at once, with Xi = DR.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estim.ballistic.motion import rk4_kernels
from estim.ballistic.motion.dynamics import DEFAULT_G, acceleration
from estim.ballistic.motion.rk4 import FULL_DIM, PHI_START, full_jacobian, rk4_one, rk4_one_jacobian, step_count
from estim.ballistic.motion.table import Table
from estim.typing import FloatArray

NEWTON_ITERATIONS = 8
CONTACT_TOL_M = 1e-10


@dataclass(frozen=True, eq=False)
class BounceEvent:
    """One bounce met while propagating: time from the start `t_rel_s` [s], the full states
    [p, v, k, omega] (10,) just before and after, and d(t_rel_s)/d z0 (10,) and
    d z_before/d z0 (10, 10) with respect to the propagation's initial full state."""

    t_rel_s: float
    z_before: FloatArray
    z_after: FloatArray
    dt_dz0: FloatArray | None = None
    dz_before_dz0: FloatArray | None = None


def _rate(z: FloatArray, g: float, magnus_k: float) -> FloatArray:
    """f = dz/dt = [v, a(v), 0, 0] (10,)."""
    out = np.zeros(FULL_DIM)
    out[0:3] = z[3:6]
    out[3:6] = acceleration(z[3:6], z[6], z[7:10], magnus_k, g)
    return out


def _reset(table: Table, z: FloatArray, inverse: bool, jacobian: bool = True) -> tuple[FloatArray, FloatArray | None]:
    """The bounce (or its inverse) on the full state z (10,) and its Jacobian DR (10, 10) (None
    unless `jacobian`)."""
    bounce, axes, r = table.bounce, table.axes, table.ball_radius_m
    out = z.copy()
    if inverse:
        v, w = bounce.inverse_world(z[3:6], z[7:10], axes, r)
    else:
        v, w = bounce.in_world(z[3:6], z[7:10], axes, r)
    out[3:6], out[7:10] = v, w
    if not jacobian:
        return out, None
    if inverse:
        J = np.linalg.pinv(bounce.jacobian_world(v, w, axes, r))
    else:
        J = bounce.jacobian_world(z[3:6], z[7:10], axes, r)
    DR = np.eye(FULL_DIM)
    idx = np.array([3, 4, 5, 7, 8, 9])
    DR[np.ix_(idx, idx)] = J
    return out, DR


def _towards(table: Table, z: FloatArray, h: float) -> bool:
    """The ball moves into the contact plane along the integration direction."""
    vn = float(table.normal @ z[3:6])
    return vn < 0.0 if h > 0.0 else vn > 0.0


def _contact_time(table: Table, z0: FloatArray, h: float, gap0: float, gap1: float, g: float,
                  magnus_k: float) -> float:
    """tau in (0, h] (same sign as h) with gap(RK4 step of tau from z0) = 0."""
    n = table.normal
    c = table.contact_offset_m
    tau = h * gap0 / (gap0 - gap1)
    for _ in range(NEWTON_ITERATIONS):
        z = rk4_one(z0, tau, 1, g, magnus_k)
        d = float(n @ z[0:3]) - c
        if abs(d) < CONTACT_TOL_M:
            break
        rate = float(n @ z[3:6])
        if rate == 0.0:
            break
        tau = min(max(tau - d / rate, min(0.0, h)), max(0.0, h))
    return tau


def step(z0: FloatArray, h: float, table: Table, g: float = DEFAULT_G, magnus_k: float = 0.0,
         jacobian: bool = False) -> tuple[FloatArray, FloatArray | None, BounceEvent | None]:
    """One RK4 step of `h` [s] (either sign) on the full state z0 (10,) through a bounce on `table`.

    Returns z' (10,), the full Jacobian d z'/d z0 (10, 10) when `jacobian`, and the
    `BounceEvent` met in the step (None if none)."""
    n, c = table.normal, table.contact_offset_m
    gap0 = float(n @ z0[0:3]) - c
    if jacobian:
        z1, phi = rk4_one_jacobian(z0, h, 1, g, magnus_k)
    else:
        z1, phi = rk4_one(z0, h, 1, g, magnus_k), None
    gap1 = float(n @ z1[0:3]) - c
    inverse = h < 0.0
    immediate = -table.ball_radius_m < gap0 <= 0.0 and _towards(table, z0, h)
    if not immediate and not (gap0 > 0.0 >= gap1):
        return z1, (full_jacobian(phi) if jacobian else None), None
    if immediate:
        tau = 0.0
        zc, phic = z0.copy(), None
    else:
        tau = _contact_time(table, z0, h, gap0, gap1, g, magnus_k)
        if jacobian:
            zc, phic = rk4_one_jacobian(z0, tau, 1, g, magnus_k)
        else:
            zc, phic = rk4_one(z0, tau, 1, g, magnus_k), None
        if not _towards(table, zc, h):
            return z1, (full_jacobian(phi) if jacobian else None), None
    if not table.on_table(zc[0:3]):
        return z1, (full_jacobian(phi) if jacobian else None), None          # past the edge: no bounce
    z_plus, DR = _reset(table, zc, inverse, jacobian)
    rest = h - tau
    if jacobian:
        z2, phi2 = rk4_one_jacobian(z_plus, rest, 1, g, magnus_k) if rest != 0.0 else (z_plus, None)
        Phi_c = np.eye(FULL_DIM) if phic is None else full_jacobian(phic)
        if immediate:
            Xi = DR
            dtau = np.zeros(FULL_DIM)
        else:
            f_minus, f_plus = _rate(zc, g, magnus_k), _rate(z_plus, g, magnus_k)
            grad = np.zeros(FULL_DIM)
            grad[0:3] = n
            rate = float(grad @ f_minus)
            Xi = DR + np.outer(f_plus - DR @ f_minus, grad) / rate                 # eq. (1)
            dtau = -(grad @ Phi_c) / rate
        Phi_rest = np.eye(FULL_DIM) if phi2 is None else full_jacobian(phi2)
        J = Phi_rest @ Xi @ Phi_c
        return z2, J, BounceEvent(tau, zc, z_plus, dtau, Phi_c + np.outer(_rate(zc, g, magnus_k), dtau))
    z2 = rk4_one(z_plus, rest, 1, g, magnus_k) if rest != 0.0 else z_plus
    return z2, None, BounceEvent(tau, zc, z_plus)


EVENT_MARGIN_M = 1e-9   # [m] steps whose gap to the contact plane is within this of a decision go to `step`
_EYE = np.eye(FULL_DIM)


def propagate_one(z0: FloatArray, dt_s: float, table: Table, *, g: float = DEFAULT_G, magnus_k: float = 0.0,
                  max_step_s: float, jacobian: bool = False,
                  events: list[BounceEvent] | None = None) -> tuple[FloatArray, FloatArray | None]:
    """One full state z0 (10,) carried `dt_s` [s] through every bounce on `table`: z (10,) and
    d z/d z0 (10, 10) when `jacobian`. Bounces met are appended to `events` (times from z0;
    their derivatives with respect to z0 when `jacobian`)."""
    n_steps = max(1, step_count(dt_s, max_step_s))
    h = dt_s / n_steps
    z = np.ascontiguousarray(z0, dtype=np.float64)
    if not jacobian:
        return _propagate_free(z, h, n_steps, table, g, magnus_k, events), None
    # A step clear of the table (`rk4_kernels.clear_of_plane`) is the plain RK4 step `step` takes;
    # any other goes to `step`.
    jacobian_step = rk4_kernels.compiled().jacobian_step
    n, c, r = table.normal, table.contact_offset_m, table.ball_radius_m
    h, g, magnus_k = float(h), float(g), float(magnus_k)
    J = _EYE.copy()
    for i in range(n_steps):
        z1, J1, clear = jacobian_step(z, h, g, magnus_k, PHI_START, n, c, r, EVENT_MARGIN_M)
        if clear:
            z, Ji = z1, J1
        else:
            z, Ji, event = step(z, h, table, g, magnus_k, True)
            if event is not None and events is not None:
                events.append(BounceEvent(i * h + event.t_rel_s, event.z_before, event.z_after,
                                          event.dt_dz0 @ J, event.dz_before_dz0 @ J))
        J = Ji @ J
    return z, J


def _propagate_free(z: FloatArray, h: float, n_steps: int, table: Table, g: float, magnus_k: float,
                    events: list[BounceEvent] | None) -> FloatArray:
    """`propagate_one` without the Jacobian: the steps clear of the table in one compiled call
    (`rk4_kernels.free_steps_kernel`), each other step by `step`. The same map as `step` on
    every step: a clear step is the plain RK4 step `step` would take, and the margin leaves
    every step near a decision of `step` to it."""
    free = rk4_kernels.compiled().free_steps
    n, c, r = table.normal, table.contact_offset_m, table.ball_radius_m
    h, g, magnus_k = float(h), float(g), float(magnus_k)
    i = 0
    while i < n_steps:
        z, done = free(z, h, n_steps - i, g, magnus_k, n, c, r, EVENT_MARGIN_M)
        i += done
        if i < n_steps:                    # step i is not clear: `step` decides
            z, _, event = step(z, h, table, g, magnus_k, False)
            if event is not None and events is not None:
                events.append(BounceEvent(i * h + event.t_rel_s, event.z_before, event.z_after))
            i += 1
    return z


def propagate_to_times(z0: FloatArray, t_s: FloatArray, table: Table, *, g: float = DEFAULT_G,
                       magnus_k: float = 0.0, max_step_s: float) -> FloatArray:
    """One full state z0 (10,) at time 0 carried to the times t_s (T,) [s] in turn (each span as
    `propagate_one` takes it), through every bounce on `table`: the states (T, 10).

    `propagate_one` without the Jacobian, span after span, with the steps clear of the table
    of every span in one compiled call (`rk4_kernels.free_flight_kernel`): the same map."""
    flight = rk4_kernels.compiled().free_flight
    t_s = np.ascontiguousarray(t_s, dtype=np.float64)
    n, c, r = table.normal, table.contact_offset_m, table.ball_radius_m
    g, magnus_k, max_step_s = float(g), float(magnus_k), float(max_step_s)
    out = np.empty((t_s.shape[0], FULL_DIM))
    z, t_now, k = np.ascontiguousarray(z0, dtype=np.float64), 0.0, 0
    while True:
        z, t_now, k, i = flight(z, t_now, t_s, k, max_step_s, g, magnus_k, n, c, r, EVENT_MARGIN_M, out)
        if k >= t_s.shape[0]:
            return out
        span = float(t_s[k]) - t_now          # the rest of this span from step i: `step` first
        n_steps = max(1, step_count(span, max_step_s))
        z = _propagate_free(z, span / n_steps, n_steps - i, table, g, magnus_k, None)
        out[k] = z
        t_now = float(t_s[k])
        k += 1


def crossing_mask(table: Table, p_start: FloatArray, p_end: FloatArray) -> np.ndarray:
    """The members (M,) of one batched step without bounces, positions (M, 3) before and after,
    that met the contact plane or start inside it by less than the ball radius: the steps that
    `step` must redo."""
    c = table.contact_offset_m
    gap0 = p_start @ table.normal - c
    gap1 = p_end @ table.normal - c
    return ((gap0 > 0.0) & (gap1 <= 0.0)) | ((gap0 > -table.ball_radius_m) & (gap0 <= 0.0))


