"""A batch of flights rolled out through the first bounce to the rising crossing of a height.

Each member flies freely (the ballistic RK4 of `estim.ballistic.motion`, `rk4_step`, on its
full state [p, v, k, omega] with the ball's constants) until its ball centre meets
the table's contact plane going down (`Table.gap` = 0, the plane n . p = d of
`estim.ballistic.motion.table`); the impact time inside the RK4 step is found by Newton's
method on the gap along the cubic Hermite through the step's end states (exact for a
parabola); the bounce map (`estim.ballistic.motion.bounce`, in the table frame) turns
(v, omega) in to (v, omega) out:

    (v+, omega+)_world = axes bounce(axes^T v-, axes^T omega-)                  (1)

with `Table.axes` (columns: the table's x, y and normal in world); the flight goes on to
the first time z rises through `z_cross_m`, located the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estim.ballistic.motion import DEFAULT_G, rk4_step
from estim.ballistic.motion.bounce import BounceModel, LinearBounce
from estim.ballistic.motion.table import Table
from estim.errors import InvalidInputError
from estim.flights.ball import MAGNUS_K, full_states
from estim.typing import FloatArray

ROLLOUT_STEP_S = 0.008


@dataclass(frozen=True, eq=False)
class Rollout:
    """Events of a batch of B flights; times [s] are relative to the start states.

    NaN marks an event that did not happen before ``t_max_s``.

    Attributes
    ----------
    t_bounce_s : (B,);  p_bounce : (B, 3);  v_in, v_out : (B, 3)
    t_cross_s : (B,);  p_cross : (B, 3);  v_cross : (B, 3)
    path_t_s : (S,) and path : (B, S, 3): positions at every step (for drawing), or None
    """

    t_bounce_s: FloatArray
    p_bounce: FloatArray
    v_in: FloatArray
    v_out: FloatArray
    t_cross_s: FloatArray
    p_cross: FloatArray
    v_cross: FloatArray
    path_t_s: FloatArray | None
    path: FloatArray | None


def _hermite(s0: FloatArray, s1: FloatArray, a0: FloatArray, a1: FloatArray, h: float, f: FloatArray):
    """Position and velocity at fraction f of a step from the cubic Hermite through (p, v) at both ends."""
    p0, v0, p1, v1 = s0[:, :3], s0[:, 3:], s1[:, :3], s1[:, 3:]
    f = f[:, None]
    h00, h10, h01, h11 = 2 * f**3 - 3 * f**2 + 1, f**3 - 2 * f**2 + f, -2 * f**3 + 3 * f**2, f**3 - f**2
    d00, d10, d01, d11 = 6 * f**2 - 6 * f, 3 * f**2 - 4 * f + 1, -6 * f**2 + 6 * f, 3 * f**2 - 2 * f
    p = h00 * p0 + h10 * h * v0 + h01 * p1 + h11 * h * v1
    v = (d00 * p0 + d10 * h * v0 + d01 * p1 + d11 * h * v1) / h
    return p, v


def _locate(s0: FloatArray, s1: FloatArray, h: float, normal: FloatArray, offset_m: float,
            iterations: int = 6) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Fraction f in [0, 1] of a step where the plane normal . p = offset_m [m] is met, and (p, v) there.

    The flight inside the step is the cubic Hermite through its end states (exact for a
    parabola, O(h^4) otherwise); the root by Newton's method from the linear guess."""
    g0 = s0[:, :3] @ normal - offset_m
    g1 = s1[:, :3] @ normal - offset_m
    f = np.clip(g0 / np.where(g0 != g1, g0 - g1, 1.0), 0.0, 1.0)
    for _ in range(iterations):
        p, v = _hermite(s0, s1, None, None, h, f)
        g = p @ normal - offset_m
        dg = (v @ normal) * h
        f = np.clip(f - g / np.where(np.abs(dg) > 1e-12, dg, 1e-12), 0.0, 1.0)
    p, v = _hermite(s0, s1, None, None, h, f)
    return f, p, v


def rollout(s0: FloatArray, theta: FloatArray, table: Table, bounce: BounceModel | None = None, *,
            z_cross_m: float, t_max_s: float = 1.0, k_out_per_m: FloatArray | None = None,
            bounce_noise_v: FloatArray | None = None, step_s: float = ROLLOUT_STEP_S, keep_path: bool = False,
            k_magnus: float = MAGNUS_K, g: float = DEFAULT_G) -> Rollout:
    """Fly B states through their first bounce to the rising crossing of `z_cross_m`.

    Parameters
    ----------
    s0 : (B, 6) [p, v] at time 0 [m, m/s];  theta : (B, 4) (k [1/m], omega [rad/s]) before the bounce
    table : the table (its contact plane `Table.gap`; its extent is not checked: every contact bounces)
    bounce : the bounce map in the table frame, eq. (1) (default ``table.bounce``)
    k_out_per_m : (B,) drag after the bounce (default: the same as before)
    bounce_noise_v : (B, 3) bounce-frame velocity noise added at the bounce (sigma points; a
        `LinearBounce` only)
    k_magnus, g : the ball's Magnus constant [-] and gravity [m/s^2]
    """
    s = np.array(s0, dtype=np.float64)
    th = np.array(theta, dtype=np.float64)
    b = s.shape[0]
    k_out = th[:, 0].copy() if k_out_per_m is None else np.asarray(k_out_per_m, dtype=np.float64)
    phase = np.zeros(b, dtype=int)  # 0 before the bounce, 1 after it, 2 crossed, 3 never will
    nan3 = np.full((b, 3), np.nan)
    t_b, p_b, v_in, v_out = np.full(b, np.nan), nan3.copy(), nan3.copy(), nan3.copy()
    t_c, p_c, v_c = np.full(b, np.nan), nan3.copy(), nan3.copy()
    n_steps = int(np.ceil(t_max_s / step_s))
    path = np.empty((b, n_steps + 1, 3)) if keep_path else None
    if keep_path:
        path[:, 0] = s[:, :3]
    bounce = table.bounce if bounce is None else bounce
    if bounce_noise_v is not None and not isinstance(bounce, LinearBounce):
        raise InvalidInputError(f"bounce_noise_v needs a LinearBounce, got {type(bounce).__name__}")
    with np.errstate(over="ignore", invalid="ignore"):
        # a sigma point far out in a wide prior (the "no priors" ablation) may overflow: it
        # then never bounces or crosses, and is left out like any member that does not cross
        _fly(full_states(s, th), k_out, phase, table, bounce, bounce_noise_v, z_cross_m, step_s, n_steps, path, (t_b, p_b, v_in, v_out, t_c, p_c, v_c), k_magnus, g)
    path_t = np.arange(n_steps + 1) * step_s if keep_path else None
    return Rollout(t_b, p_b, v_in, v_out, t_c, p_c, v_c, path_t, path)


def _fly(z, k_out, phase, table, bounce, bounce_noise_v, z_cross_m, step_s, n_steps, path, events,
         k_magnus, g) -> None:
    """The stepping loop of `rollout` on the full states z = [p, v, k, omega] (B, 10); writes the events
    into the arrays of `events` in place."""
    t_b, p_b, v_in, v_out, t_c, p_c, v_c = events
    keep_path = path is not None
    axes, radius_m = table.axes, table.ball_radius_m
    e_z = np.array([0.0, 0.0, 1.0])
    for i in range(n_steps):
        t0 = i * step_s
        live = phase < 2
        if not live.any():
            if keep_path:
                path[:, i + 1:] = path[:, i:i + 1]
            break
        z_new, _ = rk4_step(z, step_s, g=g, magnus_k=k_magnus)
        hit = (phase == 0) & (table.gap(z_new[:, :3]) <= 0.0) & (z_new[:, 5] < 0.0)
        if hit.any():
            idx = np.flatnonzero(hit)
            f, p_hit, v_hit = _locate(z[idx, :6], z_new[idx, :6], step_s, table.normal, table.contact_offset_m)
            t_b[idx], p_b[idx], v_in[idx] = t0 + f * step_s, p_hit, v_hit
            # eq. (1): the bounce in the table frame (row vectors: x_table = x_world @ axes)
            v_l, w_l = v_hit @ axes, z[idx, 7:10] @ axes
            if bounce_noise_v is None:
                vo_l, wo_l = bounce.local_batch(v_l, w_l, radius_m)
            else:
                vo_l, wo_l = bounce.local_batch(v_l, w_l, radius_m, noise_v_b=bounce_noise_v[idx])
            vo, wo = vo_l @ axes.T, wo_l @ axes.T
            v_out[idx] = vo
            # the rest of the step after the bounce, with the drag and spin after it
            z_after, _ = rk4_step(np.c_[p_hit, vo, k_out[idx], wo], (1.0 - f) * step_s, g=g, magnus_k=k_magnus)
            z_new[idx] = z_after
            phase[idx] = 1
        up = (phase == 1) & ~hit & (z[:, 2] < z_cross_m) & (z_new[:, 2] >= z_cross_m) & (z_new[:, 5] > 0.0)
        if up.any():
            idx = np.flatnonzero(up)
            f, p_up, v_up = _locate(z[idx, :6], z_new[idx, :6], step_s, e_z, z_cross_m)
            t_c[idx], p_c[idx], v_c[idx] = t0 + f * step_s, p_up, v_up
            phase[idx] = 2
        # hopeless: far below the table before a bounce, falling below the height after it, or overflowed
        lost = ((phase == 0) & (table.gap(z_new[:, :3]) < -0.5)) | ~np.isfinite(z_new[:, :6]).all(axis=1) | \
               ((phase == 1) & ~hit & (z_new[:, 5] < 0.0) & (z_new[:, 2] < z_cross_m))
        z = np.where(live[:, None], z_new, z)
        phase[lost & live] = 3
        if keep_path:
            path[:, i + 1] = z[:, :3]
