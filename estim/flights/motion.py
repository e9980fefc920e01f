"""Flight of a spinning ball with quadratic drag and the Magnus force, integrated by RK4.

Acceleration (Achterhold et al. 2023, eq. 1; z up as in docs/conventions.md):

    a(v) = -k |v| v + k_M (omega x v) - g e_z                         (1)

with drag k [1/m], spin omega [rad/s] (constant in flight) and the ball's Magnus
constant k_M [1/rad]. The state is s = (p, v) [m, m/s]; the flight parameters are
theta = (k, omega). `propagate` integrates a batch of states at once and, on request,
the sensitivities ds(t)/d(s0, theta) from the variational equations

    dPhi/dt = F Phi + G,   F = df/ds,  G = df/dtheta                      (2)

integrated by the same RK4 steps (so they are the exact derivatives of the
discrete flow, up to rounding).
"""

from __future__ import annotations

import numpy as np

from estim.typing import FloatArray

G_MPS2 = 9.81  # gravity [m/s^2]
K_MAGNUS = 1.0e-3  # Magnus constant of a 40 mm, 2.7 g ball [1/rad]: C_L rho A r / (2 m) with C_L ~ 0.2
BALL_RADIUS_M = 0.020
N_STATE = 6
N_THETA = 4  # k, omega_x, omega_y, omega_z


def _skew(v: FloatArray) -> FloatArray:
    """(..., 3) -> (..., 3, 3) cross-product matrices: skew(a) @ b = a x b."""
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def acceleration(v: FloatArray, k_per_m: FloatArray, omega_radps: FloatArray,
                 k_magnus: float = K_MAGNUS, g: float = G_MPS2) -> FloatArray:
    """Eq. (1) for a batch: v (B, 3) [m/s], k (B,) [1/m], omega (B, 3) [rad/s] -> (B, 3) [m/s^2]."""
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    wx, wy, wz = omega_radps[..., 0], omega_radps[..., 1], omega_radps[..., 2]
    ks = k_per_m * np.sqrt(vx * vx + vy * vy + vz * vz)
    # written out (numpy's cross and norm cost more than the arithmetic at these sizes)
    a = np.empty(v.shape)
    a[..., 0] = -ks * vx + k_magnus * (wy * vz - wz * vy)
    a[..., 1] = -ks * vy + k_magnus * (wz * vx - wx * vz)
    a[..., 2] = -ks * vz + k_magnus * (wx * vy - wy * vx) - g
    return a


def acceleration_jacobians(v: FloatArray, k_per_m: FloatArray, omega_radps: FloatArray,
                           k_magnus: float = K_MAGNUS) -> tuple[FloatArray, FloatArray]:
    """Derivatives of eq. (1): da/dv (B, 3, 3) and da/dtheta (B, 3, 4) with theta = (k, omega).

    da/dv = -k (|v| I + v v^T / |v|) + k_M [omega]x ;  da/dk = -|v| v ;  da/domega = -k_M [v]x
    """
    speed = np.sqrt(np.einsum("...i,...i->...", v, v))
    safe = np.maximum(speed, 1e-12)
    outer = v[..., :, None] * v[..., None, :] / safe[..., None, None]
    da_dv = -k_per_m[..., None, None] * (speed[..., None, None] * np.eye(3) + outer) + k_magnus * _skew(omega_radps)
    da_dth = np.concatenate([(-speed[..., None] * v)[..., None], -k_magnus * _skew(v)], axis=-1)
    return da_dv, da_dth


def _rhs(s: FloatArray, phi: FloatArray | None, theta: FloatArray, k_magnus: float, g: float):
    v = s[:, 3:]
    ds = np.empty_like(s)
    ds[:, :3] = v
    ds[:, 3:] = acceleration(v, theta[:, 0], theta[:, 1:], k_magnus, g)
    if phi is None:
        return ds, None
    da_dv, da_dth = acceleration_jacobians(v, theta[:, 0], theta[:, 1:], k_magnus)
    # eq. (2): dPhi/dt = F Phi + G; F = [[0, I], [0, da/dv]], G = [[0], [0 | da/dtheta]]
    dphi = np.empty_like(phi)
    dphi[:, :3] = phi[:, 3:]
    dphi[:, 3:] = da_dv @ phi[:, 3:]
    dphi[:, 3:, N_STATE:] += da_dth
    return ds, dphi


def rk4_step(s: FloatArray, theta: FloatArray, dt_s: FloatArray, phi: FloatArray | None = None,
             k_magnus: float = K_MAGNUS, g: float = G_MPS2) -> tuple[FloatArray, FloatArray | None]:
    """One RK4 step of a batch.

    Parameters
    ----------
    s : (B, 6) states [m, m/s];  theta : (B, 4) (k [1/m], omega [rad/s]);  dt_s : (B,) or scalar [s]
    phi : (B, 6, 10) or None
        Sensitivity ds/d(s0, theta) at the start of the step, carried along if given.
    """
    h = np.broadcast_to(np.asarray(dt_s, dtype=np.float64), s.shape[:1])[:, None]
    k1, p1 = _rhs(s, phi, theta, k_magnus, g)
    k2, p2 = _rhs(s + 0.5 * h * k1, None if phi is None else phi + 0.5 * h[..., None] * p1, theta, k_magnus, g)
    k3, p3 = _rhs(s + 0.5 * h * k2, None if phi is None else phi + 0.5 * h[..., None] * p2, theta, k_magnus, g)
    k4, p4 = _rhs(s + h * k3, None if phi is None else phi + h[..., None] * p3, theta, k_magnus, g)
    s_next = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    if phi is None:
        return s_next, None
    return s_next, phi + h[..., None] / 6.0 * (p1 + 2 * p2 + 2 * p3 + p4)


def propagate(s0: FloatArray, theta: FloatArray, t_rel_s: FloatArray, *, max_step_s: float = 0.004,
              sensitivities: bool = False, k_magnus: float = K_MAGNUS,
              g: float = G_MPS2) -> tuple[FloatArray, FloatArray | None]:
    """Free flight (no bounce) of a batch from time 0 to the times `t_rel_s`.

    Parameters
    ----------
    s0 : (B, 6) initial states;  theta : (B, 4)
    t_rel_s : (T,) or (B, T) output times [s] relative to s0, visited in order; they may go
        backwards (negative spans integrate back in time). Repeating a time (span 0) pads a
        member with fewer frames.
    max_step_s : RK4 step bound [s]; each interval between output times is split evenly.
    sensitivities : also return ds(t)/d(s0, theta), (B, T, 6, 10).

    Returns
    -------
    states : (B, T, 6);  phi : (B, T, 6, 10) or None
    """
    s = np.array(s0, dtype=np.float64)
    th = np.asarray(theta, dtype=np.float64)
    b = s.shape[0]
    t_all = np.broadcast_to(np.asarray(t_rel_s, dtype=np.float64), (b, np.shape(t_rel_s)[-1]))
    phi = None
    if sensitivities:
        phi = np.zeros((b, N_STATE, N_STATE + N_THETA))
        phi[:, :, :N_STATE] = np.eye(N_STATE)
    n_out = t_all.shape[1]
    out = np.empty((b, n_out, N_STATE))
    out_phi = np.empty((b, n_out, N_STATE, N_STATE + N_THETA)) if sensitivities else None
    t_now = np.zeros(b)
    for i in range(n_out):
        span = t_all[:, i] - t_now
        n = int(np.ceil(np.abs(span).max() / max_step_s - 1e-9))
        for _ in range(n):
            s, phi = rk4_step(s, th, span / n, phi, k_magnus, g)
        t_now = t_all[:, i]
        out[:, i] = s
        if sensitivities:
            out_phi[:, i] = phi
    return out, out_phi
