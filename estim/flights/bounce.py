"""The bounce: a linear map of (velocity, spin) in to (velocity, spin) out.

Written in the **bounce frame** of each impact: e_t along the incoming horizontal velocity,
e_s = e_z x e_t to its left, e_z up. In that frame a bounce does not depend on the shot's
heading, so one map serves every direction across the table. With features
f = (v_in [m/s], r omega_in [m/s], 1) (spin scaled by the ball radius r to velocity units),

    v_out = A_v f ,   r omega_out = A_w f                                   (1)

as the learned linear bounce map of Achterhold et al. 2023 (their 6x6 map on (v, omega),
here with an offset column). `LinearBounce.physical` builds the classic rigid-ball map:
normal restitution e, and a friction impulse that removes a fraction kappa of the slip
of the contact point, u = v_tan + omega x (-r e_z), which also spins the ball (hollow
sphere, I = 2/3 m r^2):

    v_z' = -e v_z ;  v_tan' = v_tan - kappa u ;  omega' = omega - 3/(2 r) e_z x (v_tan' - v_tan)   (2)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estim.errors import InsufficientDataError, InvalidInputError
from estim.flights.ball import BALL_RADIUS_M
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float_array, readonly_copy

N_FEATURES = 7


def bounce_frame(v_in: FloatArray) -> FloatArray:
    """Rotations R (B, 3, 3) whose columns are (e_t, e_s, e_z) for incoming velocities (B, 3).

    World vectors map to the bounce frame by R^T x."""
    v = np.asarray(v_in, dtype=np.float64)
    h = np.linalg.norm(v[..., :2], axis=-1, keepdims=True)
    e_t = np.concatenate([v[..., :2] / np.maximum(h, 1e-9), np.zeros_like(h)], -1)
    e_z = np.broadcast_to(np.array([0.0, 0.0, 1.0]), e_t.shape)
    e_s = np.cross(e_z, e_t)
    return np.stack([e_t, e_s, e_z], -1)


def features(v_b: FloatArray, omega_b: FloatArray, radius_m: float = BALL_RADIUS_M) -> FloatArray:
    """(B, 7) features of eq. (1) from bounce-frame velocities and spins (B, 3)."""
    return np.concatenate([v_b, radius_m * omega_b, np.ones(v_b.shape[:-1] + (1,))], -1)


@dataclass(frozen=True, eq=False)
class LinearBounce:
    """Eq. (1): ``a_v`` (3, 7) and ``a_w`` (3, 7) in the bounce frame.

    ``cov_v_out`` (3, 3) [m^2/s^2] and ``cov_rw_out`` (3, 3) [m^2/s^2] are the residual
    covariances of the fit (what the map does not explain), used as bounce noise.
    """

    a_v: FloatArray
    a_w: FloatArray
    cov_v_out: FloatArray
    cov_rw_out: FloatArray
    radius_m: float = BALL_RADIUS_M

    def __post_init__(self) -> None:
        for name, shape in (("a_v", (3, N_FEATURES)), ("a_w", (3, N_FEATURES)), ("cov_v_out", (3, 3)),
                            ("cov_rw_out", (3, 3))):
            object.__setattr__(self, name, readonly_copy(as_float_array(getattr(self, name), name, shape)))

    @classmethod
    def physical(cls, restitution: float, kappa: float, radius_m: float = BALL_RADIUS_M) -> LinearBounce:
        """Eq. (2) written as eq. (1) (no noise)."""
        if not 0.0 <= restitution <= 1.0 or not 0.0 <= kappa <= 1.0:
            raise InvalidInputError(f"restitution and kappa must lie in [0, 1], got {restitution}, {kappa}")
        a_v = np.zeros((3, N_FEATURES))
        a_w = np.zeros((3, N_FEATURES))
        # slip of the contact point in the bounce frame: u_t = v_t - r w_s, u_s = v_s + r w_t
        a_v[0, 0], a_v[0, 4] = 1.0 - kappa, kappa
        a_v[1, 1], a_v[1, 3] = 1.0 - kappa, -kappa
        a_v[2, 2] = -restitution
        # r dw = -3/2 e_z x dv_tan: r dw_t = 3/2 dv_s, r dw_s = -3/2 dv_t
        dv_t = np.zeros(N_FEATURES)
        dv_t[0], dv_t[4] = -kappa, kappa
        dv_s = np.zeros(N_FEATURES)
        dv_s[1], dv_s[3] = -kappa, -kappa
        a_w[0, 3], a_w[1, 4], a_w[2, 5] = 1.0, 1.0, 1.0
        a_w[0] += 1.5 * dv_s
        a_w[1] -= 1.5 * dv_t
        return cls(a_v, a_w, np.zeros((3, 3)), np.zeros((3, 3)), radius_m)

    @classmethod
    def fit(cls, v_in: ArrayLike, omega_in: ArrayLike, v_out: ArrayLike, omega_out: ArrayLike, *,
            ridge: float = 1e-3, radius_m: float = BALL_RADIUS_M) -> LinearBounce:
        """Least squares of eq. (1) from world-frame samples (N, 3) each, N >= 8.

        `ridge` [-] shrinks the spin columns (relative to their scale), which real data
        pins down poorly."""
        vi, wi, vo, wo = (as_float_array(a, n, (None, 3)) for a, n in
                          ((v_in, "v_in"), (omega_in, "omega_in"), (v_out, "v_out"), (omega_out, "omega_out")))
        n = vi.shape[0]
        if n < N_FEATURES + 1 or not (wi.shape[0] == vo.shape[0] == wo.shape[0] == n):
            raise InsufficientDataError(f"need >= {N_FEATURES + 1} bounces of equal counts, got "
                                        f"{vi.shape[0]}, {wi.shape[0]}, {vo.shape[0]}, {wo.shape[0]}")
        r = bounce_frame(vi)
        to_b = np.swapaxes(r, -1, -2)
        f = features(np.einsum("bij,bj->bi", to_b, vi), np.einsum("bij,bj->bi", to_b, wi), radius_m)
        y_v = np.einsum("bij,bj->bi", to_b, vo)
        y_w = radius_m * np.einsum("bij,bj->bi", to_b, wo)
        # v_s is zero in the bounce frame by its definition: its column is not fitted (left zero)
        cols = np.array([0, 2, 3, 4, 5, 6])
        fc = f[:, cols]
        reg = np.diag(np.r_[0, 0, ridge, ridge, ridge, 0] * n * np.maximum(fc.var(0), 1e-6))
        gram = fc.T @ fc + reg
        a_v = np.zeros((3, N_FEATURES))
        a_w = np.zeros((3, N_FEATURES))
        a_v[:, cols] = np.linalg.solve(gram, fc.T @ y_v).T
        a_w[:, cols] = np.linalg.solve(gram, fc.T @ y_w).T
        dof = max(n - cols.size, 1)
        e_v, e_w = y_v - f @ a_v.T, y_w - f @ a_w.T
        return cls(a_v, a_w, e_v.T @ e_v / dof, e_w.T @ e_w / dof, radius_m)

    def apply(self, v_in: FloatArray, omega_in: FloatArray,
              noise_v_b: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
        """Outgoing (v, omega) in world, (B, 3) each, for incoming (B, 3) world vectors.

        `noise_v_b` (B, 3) [m/s] is added to the outgoing velocity in the bounce frame
        (sigma points of `cov_v_out` in the unscented propagation)."""
        r = bounce_frame(v_in)
        to_b = np.swapaxes(r, -1, -2)
        f = features(np.einsum("bij,bj->bi", to_b, v_in), np.einsum("bij,bj->bi", to_b, omega_in), self.radius_m)
        v_b = f @ self.a_v.T
        if noise_v_b is not None:
            v_b = v_b + noise_v_b
        w_b = f @ self.a_w.T / self.radius_m
        return np.einsum("bij,bj->bi", r, v_b), np.einsum("bij,bj->bi", r, w_b)
