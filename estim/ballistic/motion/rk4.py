"""Classical RK4 on the flight of eq. (1) of `dynamics`, with the exact Jacobian of the discrete map.

The integrated state is the full state z = [p (3) [m], v (3) [m/s], k [1/m], omega (3) [rad/s]]
(`FULL_DIM` = 10): the ODE is dz/dt = [v, a(v; k, omega), 0, 0], the parameters constant.

The Jacobian is the forward-mode derivative of the same RK4 stages (the variational
equation d Phi/dt = F Phi + G integrated by the stages that integrate the state), so it is
the exact derivative of the map the estimators use, not of the ODE. It is carried as
phi = d[p, v]/d z0, shape (..., 6, 10); the parameter rows of the full 10 x 10 Jacobian are
[0 | I] (`full_jacobian`).

Two forms of the one integrator:

- `rk4_step`: numpy, any number of states at once (each with its own step), with or
  without phi;
- `rk4_one` (without phi) and `rk4_one_jacobian` (with it): one state, compiled by numba
  (`rk4_kernels`). The per-frame paths of the online filters, the numeric crossing search,
  a single flight's fit and the bounce search propagate one state thousands of times,
  where numpy's per-call overhead would dominate. They compute the same stages in the
  same order.

`propagate` carries states to a list of output times with either form.

Written by hand rather than with scipy.integrate: the Jacobian must be the derivative of
exactly this map, and solve_ivp's overhead per call is larger than a whole RK4 step.
"""

from __future__ import annotations

import math

import numpy as np

from estim.ballistic.motion import rk4_kernels
from estim.ballistic.motion.dynamics import DEFAULT_G, acceleration, acceleration_jacobians
from estim.typing import FloatArray

STATE_DIM = 6          # [p, v]
FULL_DIM = 10          # [p, v, k, omega]


def step_count(span_s: float, max_step_s: float) -> int:
    """The number of equal RK4 steps that cover `span_s` [s] with none longer than `max_step_s` [s]
    (0 for a span of 0; a span within 1e-9 steps of a multiple takes that multiple)."""
    return max(0, math.ceil(abs(span_s) / max_step_s - 1e-9))


def _dphi(v: FloatArray, k: FloatArray, w: FloatArray, V: FloatArray, magnus_k: float) -> FloatArray:
    """d(dv/dz0)/dt = (da/dv) V + [0 | da/dtheta] (M, 3, 10) at velocities v (M, 3), V = dv/dz0 (M, 3, 10)."""
    da_dv, da_dth = acceleration_jacobians(v, k, w, magnus_k)
    dV = da_dv @ V
    dV[:, :, STATE_DIM:] += da_dth
    return dV


def rk4_step(z: FloatArray, h_s: FloatArray | float, *, g: float = DEFAULT_G, magnus_k: float = 0.0,
             phi: FloatArray | None = None) -> tuple[FloatArray, FloatArray | None]:
    """One classical RK4 step of M full states.

    Parameters
    ----------
    z : (M, 10) full states [p, v, k, omega]
    h_s : float or (M,) step of each state [s] (may be negative: backwards)
    g, magnus_k : gravity [m/s^2] and Magnus constant [-]
    phi : (M, 6, 10), optional
        d[p, v]/d z0 at the start of the step (`initial_phi` for a first step); carried
        through the step when given.

    Returns
    -------
    z' : (M, 10);  phi' : (M, 6, 10) or None
    """
    h = np.broadcast_to(np.asarray(h_s, dtype=np.float64), z.shape[:1])[:, None]
    hh, h6 = 0.5 * h, h / 6.0
    p, v, k, w = z[:, 0:3], z[:, 3:6], z[:, 6], z[:, 7:10]
    # dz/dt = [v, a(v), 0, 0]: the stages move p and v only, and a depends on v alone
    a1 = acceleration(v, k, w, magnus_k, g)                     # k1 at z
    v2 = v + hh * a1
    a2 = acceleration(v2, k, w, magnus_k, g)                    # k2 at z + h/2 k1
    v3 = v + hh * a2
    a3 = acceleration(v3, k, w, magnus_k, g)                    # k3 at z + h/2 k2
    v4 = v + h * a3
    a4 = acceleration(v4, k, w, magnus_k, g)                    # k4 at z + h k3
    out = z.copy()
    out[:, 0:3] = p + h6 * (v + 2.0 * v2 + 2.0 * v3 + v4)
    out[:, 3:6] = v + h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    if phi is None:
        return out, None
    # the same stages on phi = [P; V]: dP/dt = V, dV/dt = (da/dv) V + [0 | da/dtheta]
    P, V = phi[:, 0:3], phi[:, 3:6]
    hh3, h63 = hh[:, :, None], h6[:, :, None]
    D1 = _dphi(v, k, w, V, magnus_k)
    V2 = V + hh3 * D1
    D2 = _dphi(v2, k, w, V2, magnus_k)
    V3 = V + hh3 * D2
    D3 = _dphi(v3, k, w, V3, magnus_k)
    V4 = V + h[:, :, None] * D3
    D4 = _dphi(v4, k, w, V4, magnus_k)
    phi_out = np.empty_like(phi)
    phi_out[:, 0:3] = P + h63 * (V + 2.0 * V2 + 2.0 * V3 + V4)
    phi_out[:, 3:6] = V + h63 * (D1 + 2.0 * D2 + 2.0 * D3 + D4)
    return out, phi_out


def initial_phi(m: int) -> FloatArray:
    """(m, 6, 10): d[p, v]/d z0 at z = z0, the first 6 rows of the identity."""
    phi = np.zeros((m, STATE_DIM, FULL_DIM))
    phi[:, :, :STATE_DIM] = np.eye(STATE_DIM)
    return phi


def full_jacobian(phi: FloatArray) -> FloatArray:
    """The (..., 10, 10) Jacobian d z/d z0 from phi = d[p, v]/d z0 (..., 6, 10): parameter rows [0 | I]."""
    out = np.zeros(phi.shape[:-2] + (FULL_DIM, FULL_DIM))
    out[..., :STATE_DIM, :] = phi
    out[..., STATE_DIM:, STATE_DIM:] = _I_PARAMS
    return out


_I_PARAMS = np.eye(FULL_DIM - STATE_DIM)


def propagate(z0: FloatArray, t_rel_s: FloatArray, *, g: float = DEFAULT_G, magnus_k: float = 0.0,
              max_step_s: float, sensitivities: bool = False) -> tuple[FloatArray, FloatArray | None]:
    """M flights from time 0 to the output times `t_rel_s`, by `rk4_step` (one flight: by the
    compiled `rk4_one` / `rk4_one_jacobian`, the same map).

    Parameters
    ----------
    z0 : (M, 10) full states [p, v, k, omega] at time 0
    t_rel_s : (T,) or (M, T) output times [s] relative to z0, visited in order; they may go
        backwards (negative spans integrate back in time). Repeating a time (span 0) pads a
        member with fewer outputs.
    max_step_s : RK4 step bound [s]; each interval between output times is split into
        `step_count` equal steps (the count of the longest member's interval).
    sensitivities : also return d[p, v](t)/d z0.

    Returns
    -------
    states : (M, T, 6) [p, v] at the output times;  phi : (M, T, 6, 10) or None
    """
    z = np.array(z0, dtype=np.float64)
    m = z.shape[0]
    t_all = np.broadcast_to(np.asarray(t_rel_s, dtype=np.float64), (m, np.shape(t_rel_s)[-1]))
    phi = initial_phi(m) if sensitivities else None
    n_out = t_all.shape[1]
    out = np.empty((m, n_out, STATE_DIM))
    out_phi = np.empty((m, n_out, STATE_DIM, FULL_DIM)) if sensitivities else None
    t_now = np.zeros(m)
    if m == 1:
        return _propagate_one(z[0], t_all[0], g, magnus_k, max_step_s, sensitivities)
    for i in range(n_out):
        span = t_all[:, i] - t_now
        n = step_count(float(np.abs(span).max()), max_step_s)
        for _ in range(n):
            z, phi = rk4_step(z, span / n, g=g, magnus_k=magnus_k, phi=phi)
        t_now = t_all[:, i]
        out[:, i] = z[:, :STATE_DIM]
        if sensitivities:
            out_phi[:, i] = phi
    return out, out_phi


def _propagate_one(z: FloatArray, t_rel_s: FloatArray, g: float, magnus_k: float, max_step_s: float,
                   sensitivities: bool) -> tuple[FloatArray, FloatArray | None]:
    """`propagate` of one flight z (10,) to the times (T,): ((1, T, 6), (1, T, 6, 10) or None)."""
    n_out = t_rel_s.shape[0]
    out = np.empty((1, n_out, STATE_DIM))
    out_phi = np.empty((1, n_out, STATE_DIM, FULL_DIM)) if sensitivities else None
    phi = initial_phi(1)[0] if sensitivities else None
    t_now = 0.0
    for i, t in enumerate(t_rel_s.tolist()):
        span = t - t_now
        n = step_count(span, max_step_s)
        if n:
            if sensitivities:
                z, phi = rk4_one_jacobian(z, span / n, n, g, magnus_k, phi)
            else:
                z = rk4_one(z, span / n, n, g, magnus_k)
        t_now = t
        out[0, i] = z[:STATE_DIM]
        if sensitivities:
            out_phi[0, i] = phi
    return out, out_phi


def rk4_one(z: FloatArray, h_s: float, n_steps: int, g: float = DEFAULT_G, magnus_k: float = 0.0) -> FloatArray:
    """`rk4_step` `n_steps` times on one full state (10,): z after n_steps * h_s [s].

    The same stages as `rk4_step` (k1 at z, k2 at z + h/2 k1, k3 at z + h/2 k2, k4 at z + h k3),
    compiled (`rk4_kernels`)."""
    one = rk4_kernels.compiled().rk4_one
    return one(np.ascontiguousarray(z, dtype=np.float64), float(h_s), int(n_steps), float(g), float(magnus_k))


PHI_START = initial_phi(1)[0]          # phi at the start of a propagation; read only (kernels copy it)


def rk4_one_jacobian(z: FloatArray, h_s: float, n_steps: int, g: float = DEFAULT_G, magnus_k: float = 0.0,
                     phi: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
    """`rk4_step` with phi, `n_steps` times on one full state (10,), compiled (`rk4_kernels`).

    `phi` (6, 10) is d[p, v]/d z0 at the start, as this integrator makes it (default: the
    identity's first 6 rows).
    Returns z' (10,) and phi' (6, 10), the same stages and derivatives as `rk4_step`. The
    columns of p0 stay [I; 0] (the acceleration does not depend on p), so only the 7 columns
    of (v0, k, omega) are integrated."""
    jac = rk4_kernels.compiled().rk4_one_jacobian
    phi0 = PHI_START if phi is None else np.ascontiguousarray(phi, dtype=np.float64)
    return jac(np.ascontiguousarray(z, dtype=np.float64), float(h_s), int(n_steps), float(g), float(magnus_k), phi0)
