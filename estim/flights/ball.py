"""The measured ball (a 40 mm table-tennis ball) and the flight physics with its constants.

The physics is `estim.ballistic.motion` (eq. 1 there: a = -k |v| v + k_M (omega x v) - g e_z);
the functions here bind the ball's Magnus constant and split the full state into the
flights' (s, theta): s = (p, v) (B, 6) [m, m/s] and theta = (k, omega) (B, 4) [1/m, rad/s],
a shot's own drag and spin as batched parameters.
"""

from __future__ import annotations

import numpy as np

from estim.ballistic import motion
from estim.ballistic.motion import DEFAULT_G
from estim.typing import FloatArray

BALL_RADIUS_M = 0.020
MAGNUS_K = 1.0e-3  # Magnus constant of a 40 mm, 2.7 g ball [-]: C_L rho A r / (2 m) with C_L ~ 0.2
FIT_STEP_S = 0.004  # default RK4 step bound of `propagate` [s]


def acceleration(v: FloatArray, k_per_m: FloatArray, omega_radps: FloatArray, magnus_k: float = MAGNUS_K,
                 g: float = DEFAULT_G) -> FloatArray:
    """`estim.ballistic.motion.acceleration` of this ball: v (B, 3), k (B,), omega (B, 3) -> (B, 3) [m/s^2]."""
    return motion.acceleration(v, k_per_m, omega_radps, magnus_k, g)


def acceleration_jacobians(v: FloatArray, k_per_m: FloatArray, omega_radps: FloatArray,
                           magnus_k: float = MAGNUS_K) -> tuple[FloatArray, FloatArray]:
    """da/dv (B, 3, 3) and da/dtheta (B, 3, 4) of this ball (`estim.ballistic.motion.acceleration_jacobians`)."""
    return motion.acceleration_jacobians(v, k_per_m, omega_radps, magnus_k)


def full_states(s: FloatArray, theta: FloatArray) -> FloatArray:
    """(B, 10) full states [p, v, k, omega] from s (B, 6) and theta (B, 4)."""
    return np.concatenate([np.asarray(s, dtype=np.float64), np.asarray(theta, dtype=np.float64)], axis=-1)


def propagate(s0: FloatArray, theta: FloatArray, t_rel_s: FloatArray, *, max_step_s: float = FIT_STEP_S,
              sensitivities: bool = False, magnus_k: float = MAGNUS_K,
              g: float = DEFAULT_G) -> tuple[FloatArray, FloatArray | None]:
    """Free flight (no bounce) of a batch from time 0 to the times `t_rel_s` (`estim.ballistic.motion.propagate`).

    Parameters
    ----------
    s0 : (B, 6) initial states;  theta : (B, 4)
    t_rel_s : (T,) or (B, T) output times [s] relative to s0, in order, possibly backwards or repeated
    max_step_s : RK4 step bound [s]
    sensitivities : also return ds(t)/d(s0, theta), (B, T, 6, 10)

    Returns
    -------
    states : (B, T, 6);  phi : (B, T, 6, 10) or None
    """
    return motion.propagate(full_states(s0, theta), t_rel_s, g=g, magnus_k=magnus_k, max_step_s=max_step_s,
                            sensitivities=sensitivities)

