"""The acceleration of a ball in flight and its derivatives.

    a(v) = -k |v| v + k_M (omega x v) - g e_z                                   (1)

(docs/sources.md: quadratic drag, and the Magnus term of Achterhold et al. 2023), with
the drag constant k = rho C_D A / (2 m) [1/m], the ball's Magnus constant k_M
(dimensionless), the spin omega [rad/s] (constant over a flight) and gravity g [m/s^2]
along -e_z (world z up, docs/conventions.md). The flight parameters are
theta = (k, omega), 4 numbers.

The functions take arrays of any leading shape (one ball or many) and write the
components out: at these sizes numpy's `cross` and `norm` cost more than the arithmetic.
"""

from __future__ import annotations

import numpy as np

from estim.typing import FloatArray

DEFAULT_G = 9.82       # [m/s^2] the default gravity of every model (the value of Lund 2002); pass `g` to change it
PARAM_DIM = 4          # theta = (k, omega_x, omega_y, omega_z)
_DIAG = np.arange(3)


def acceleration(v: FloatArray, k_per_m: FloatArray, omega_radps: FloatArray, magnus_k: float = 0.0,
                 g: float = DEFAULT_G) -> FloatArray:
    """Eq. (1).

    Parameters
    ----------
    v : (..., 3) velocities in world [m/s]
    k_per_m : (...,) or float, drag constants [1/m]
    omega_radps : (..., 3) spins in world [rad/s]
    magnus_k : Magnus constant k_M [-]
    g : gravity [m/s^2]

    Returns
    -------
    (..., 3) accelerations in world [m/s^2]
    """
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    ks = k_per_m * np.sqrt(vx * vx + vy * vy + vz * vz)
    if magnus_k == 0.0:
        a = np.empty(v.shape)
        a[..., 0] = -ks * vx
        a[..., 1] = -ks * vy
        a[..., 2] = -ks * vz - g
        return a
    wx, wy, wz = omega_radps[..., 0], omega_radps[..., 1], omega_radps[..., 2]
    a = np.empty(v.shape if len(v.shape) >= len(omega_radps.shape) else omega_radps.shape)
    a[..., 0] = -ks * vx + magnus_k * (wy * vz - wz * vy)
    a[..., 1] = -ks * vy + magnus_k * (wz * vx - wx * vz)
    a[..., 2] = -ks * vz + magnus_k * (wx * vy - wy * vx) - g
    return a


def acceleration_jacobians(v: FloatArray, k_per_m: FloatArray, omega_radps: FloatArray,
                           magnus_k: float = 0.0) -> tuple[FloatArray, FloatArray]:
    """The derivatives of eq. (1) with respect to v and theta = (k, omega).

        da/dv = -k (|v| I + v v^T / |v|) + k_M [omega]x ;  da/dk = -|v| v ;  da/domega = -k_M [v]x

    Parameters
    ----------
    v, k_per_m, omega_radps, magnus_k : as in `acceleration`

    Returns
    -------
    da_dv : (..., 3, 3) [1/s];  da_dtheta : (..., 3, 4) [m^2/s^2, m/s]
    """
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    speed = np.sqrt(vx * vx + vy * vy + vz * vz)
    k = np.asarray(k_per_m, dtype=np.float64)
    # d(-k |v| v)/dv = -k (|v| I + v v^T / |v|); 0 at v = 0
    c = -k / np.where(speed > 0.0, speed, 1.0)
    da_dv = (c[..., None, None] * v[..., :, None]) * v[..., None, :]
    da_dv[..., _DIAG, _DIAG] -= (k * speed)[..., None]
    da_dth = np.zeros(da_dv.shape[:-1] + (PARAM_DIM,))
    da_dth[..., 0] = -speed[..., None] * v                        # d(-k |v| v)/dk
    if magnus_k != 0.0:
        wx, wy, wz = omega_radps[..., 0], omega_radps[..., 1], omega_radps[..., 2]
        # d(k_M omega x v)/dv = k_M [omega]x
        da_dv[..., 0, 1] -= magnus_k * wz
        da_dv[..., 0, 2] += magnus_k * wy
        da_dv[..., 1, 0] += magnus_k * wz
        da_dv[..., 1, 2] -= magnus_k * wx
        da_dv[..., 2, 0] -= magnus_k * wy
        da_dv[..., 2, 1] += magnus_k * wx
        # d(k_M omega x v)/domega = -k_M [v]x
        mx, my, mz = magnus_k * vx, magnus_k * vy, magnus_k * vz
        da_dth[..., 0, 2], da_dth[..., 0, 3] = mz, -my
        da_dth[..., 1, 1], da_dth[..., 1, 3] = -mz, mx
        da_dth[..., 2, 1], da_dth[..., 2, 2] = my, -mx
    return da_dv, da_dth
