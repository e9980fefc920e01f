"""What a bounce on a table does to the ball: two models of (v, omega) in -> (v, omega) out.

Both act in the table frame (`Table.axes`: x, y in the surface, z = n up) on the state at
contact, and give their 6 x 6 Jacobian d(v+, omega+)/d(v-, omega-); `in_world` and
`jacobian_world` rotate them into world.

**`PhysicalBounce`**: a rigid hollow sphere (I = 2/3 m r^2) hitting a rigid table, with
normal restitution e and Coulomb friction mu (the form of the impact model of Nakashima et
al. 2010 used by table-tennis robots; docs/sources.md). The contact point slips at

    u = v_t + omega x (-r n) = (v_x - r w_y, v_y + r w_x)                      (1)

The normal impulse per unit mass is (1 + e)|v_z|; friction opposes the slip with at most mu
times it, and stops the slip if that is enough (rolling):

    v_z+ = -e v_z
    v_t+ = v_t - alpha u,   alpha = min(mu (1 + e) |v_z| / |u|, 2/5)            (2)
    omega+ = omega + 3/(2 r) (-n x (v_t+ - v_t))                               (3)

(2/5 = the slip removed in full: d u = (1 + 1/(2/3)) d v_t.) The defaults: e = 0.89, the
middle of the 0.86-0.92 measured in the MPI table-tennis robot work; mu = 0.25, which gives
a spinless ball the tangential factor v_t+/v_t of 0.68-0.72 measured there at a typical
incidence (|v_z| about 3 m/s, |v_t| 4.5-5.5 m/s).

**`LinearBounce`**: the learned linear map of Achterhold et al. 2023 with an offset, in the
**bounce frame** of each impact (e_t along the incoming tangential velocity, e_s = n x e_t,
n), where a bounce does not depend on the shot's heading. With f = (v_b, r omega_b, 1):

    v_b+ = A_v f ,   r omega_b+ = A_w f                                         (4)

`LinearBounce.physical(e, kappa)` writes (2)-(3) with a fixed alpha = kappa as (4);
`LinearBounce.fit` learns (4) from measured bounces (estim.flights).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from estim.errors import InsufficientDataError, InvalidInputError
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float, as_float_array, readonly_copy

ROLLING_ALPHA = 0.4        # the slip removed in full, eq. (2), hollow sphere
SPIN_GAIN = 1.5            # 3/2 = m r^2 / I of a hollow sphere, eq. (3)
N_FEATURES = 7


class BounceModel(ABC):
    """A bounce map on (v, omega) in the table frame (module docstring)."""

    @abstractmethod
    def local(self, v: FloatArray, w: FloatArray, radius_m: float) -> tuple[FloatArray, FloatArray]:
        """(v+, omega+) (3,) each from (v-, omega-) (3,) in the table frame [m/s, rad/s]."""

    @abstractmethod
    def local_jacobian(self, v: FloatArray, w: FloatArray, radius_m: float) -> FloatArray:
        """d(v+, omega+)/d(v-, omega-) (6, 6) in the table frame."""

    def local_batch(self, v: FloatArray, w: FloatArray, radius_m: float) -> tuple[FloatArray, FloatArray]:
        """`local` for (B, 3) arrays (a loop; models override it with a vectorised form)."""
        out = [self.local(a, b, radius_m) for a, b in zip(v, w)]
        return np.array([o[0] for o in out]).reshape(v.shape), np.array([o[1] for o in out]).reshape(w.shape)

    def inverse_local(self, v_out: FloatArray, w_out: FloatArray, radius_m: float) -> tuple[FloatArray, FloatArray]:
        """(v-, omega-) whose bounce gives (v_out, w_out): Gauss-Newton on the map from the
        state with the normal velocity undone, least-norm where the map is not one-to-one
        (a rolling bounce forgets the incoming slip)."""
        x = np.concatenate([v_out, w_out])
        guess = x.copy()
        guess[2] = -abs(v_out[2])
        for _ in range(20):
            v1, w1 = self.local(guess[:3], guess[3:], radius_m)
            r = np.concatenate([v1, w1]) - x
            if np.abs(r).max() < 1e-12:
                break
            J = self.local_jacobian(guess[:3], guess[3:], radius_m)
            guess = guess - np.linalg.lstsq(J, r, rcond=1e-10)[0]
        return guess[:3], guess[3:]

    # ------------------------------------------------------------------ world frame
    def in_world(self, v_world: FloatArray, w_world: FloatArray, axes: FloatArray,
                 radius_m: float) -> tuple[FloatArray, FloatArray]:
        v1, w1 = self.local(axes.T @ v_world, axes.T @ w_world, radius_m)
        return axes @ v1, axes @ w1

    def jacobian_world(self, v_world: FloatArray, w_world: FloatArray, axes: FloatArray, radius_m: float) -> FloatArray:
        """d(v+, omega+)/d(v-, omega-) (6, 6) in world."""
        J = self.local_jacobian(axes.T @ v_world, axes.T @ w_world, radius_m)
        R = np.zeros((6, 6))
        R[:3, :3] = R[3:, 3:] = axes
        return R @ J @ R.T

    def inverse_world(self, v_world: FloatArray, w_world: FloatArray, axes: FloatArray,
                      radius_m: float) -> tuple[FloatArray, FloatArray]:
        v0, w0 = self.inverse_local(axes.T @ v_world, axes.T @ w_world, radius_m)
        return axes @ v0, axes @ w0


def _spin_change(dv_t: FloatArray, radius_m: float) -> FloatArray:
    """Eq. (3): omega+ - omega for a tangential velocity change (3,) (its z is 0), n = e_z:
    -n x dv = (dv_y, -dv_x, 0)."""
    c = SPIN_GAIN / radius_m
    return np.array([c * dv_t[1], -c * dv_t[0], 0.0])


@dataclass(frozen=True)
class PhysicalBounce(BounceModel):
    """Eqs. (1)-(3): normal restitution `restitution` [-] and Coulomb friction `friction` [-].

    ``restitution="estimate"``: the batch smoother estimates it, with the Gaussian prior
    (`restitution_mean`, `restitution_std`) (`estim.ballistic.backends.bounce_parameters`);
    until then the model uses the prior mean.
    """

    restitution: float | str = 0.89
    friction: float = 0.25
    restitution_mean: float = 0.89      # the prior of an estimated restitution (MPI: 0.86-0.92)
    restitution_std: float = 0.03

    @property
    def estimates_restitution(self) -> bool:
        return self._estimate

    def __repr__(self) -> str:
        e = (f"'estimate' (prior {self.restitution_mean:g} +- {self.restitution_std:g})" if self._estimate
             else f"{self.restitution:g}")
        return f"PhysicalBounce(restitution={e}, friction={self.friction:g})"

    def with_restitution(self, restitution: float) -> PhysicalBounce:
        """This model with a known restitution."""
        return PhysicalBounce(float(restitution), self.friction, self.restitution_mean, self.restitution_std)

    def __post_init__(self) -> None:
        estimate = isinstance(self.restitution, str)
        if estimate and self.restitution != "estimate":
            raise InvalidInputError(f"restitution must be a number in [0, 1] or 'estimate', got {self.restitution!r}")
        mean = as_float(self.restitution_mean, "restitution_mean")
        std = as_float(self.restitution_std, "restitution_std")
        if not (0.0 <= mean <= 1.0 and std > 0.0):
            raise InvalidInputError(f"the restitution prior needs a mean in [0, 1] and a std > 0, got {mean}, {std}")
        object.__setattr__(self, "_estimate", estimate)
        object.__setattr__(self, "restitution_mean", mean)
        object.__setattr__(self, "restitution_std", std)
        e = mean if estimate else as_float(self.restitution, "restitution")
        mu = as_float(self.friction, "friction")
        if not 0.0 <= e <= 1.0:
            raise InvalidInputError(f"restitution must lie in [0, 1], got {self.restitution!r}")
        if not 0.0 <= mu <= 10.0:
            raise InvalidInputError(f"friction must lie in [0, 10], got {self.friction!r}")
        object.__setattr__(self, "restitution", e)
        object.__setattr__(self, "friction", mu)

    def _alpha(self, v: FloatArray, w: FloatArray, r: float) -> tuple[float, FloatArray, float, bool]:
        u = np.array([v[0] - r * w[1], v[1] + r * w[0]])
        s = float(math.hypot(u[0], u[1]))
        beta = self.friction * (1.0 + self.restitution) * abs(float(v[2]))
        sliding = s > 0.0 and beta < ROLLING_ALPHA * s
        return (beta / s if sliding else ROLLING_ALPHA), u, beta, sliding

    def local(self, v: FloatArray, w: FloatArray, radius_m: float) -> tuple[FloatArray, FloatArray]:
        alpha, u, _, _ = self._alpha(v, w, radius_m)
        dv = np.array([-alpha * u[0], -alpha * u[1], 0.0])                      # eq. (2)
        v1 = np.array([v[0] + dv[0], v[1] + dv[1], -self.restitution * v[2]])
        return v1, np.asarray(w, dtype=np.float64) + _spin_change(dv, radius_m)  # eq. (3)

    def local_batch(self, v: FloatArray, w: FloatArray, radius_m: float) -> tuple[FloatArray, FloatArray]:
        r = radius_m
        u = np.stack([v[:, 0] - r * w[:, 1], v[:, 1] + r * w[:, 0]], axis=1)
        s = np.hypot(u[:, 0], u[:, 1])
        beta = self.friction * (1.0 + self.restitution) * np.abs(v[:, 2])
        alpha = np.where(beta < ROLLING_ALPHA * s, beta / np.where(s > 0.0, s, 1.0), ROLLING_ALPHA)
        dv = -alpha[:, None] * u
        v1 = np.stack([v[:, 0] + dv[:, 0], v[:, 1] + dv[:, 1], -self.restitution * v[:, 2]], axis=1)
        c = SPIN_GAIN / r
        w1 = w + np.stack([c * dv[:, 1], -c * dv[:, 0], np.zeros(len(v))], axis=1)
        return v1, w1

    def inverse_local(self, v_out: FloatArray, w_out: FloatArray, radius_m: float) -> tuple[FloatArray, FloatArray]:
        """Eqs. (1)-(3) undone in closed form. The normal velocity was v_z- = -v_z+ / e, so the
        friction bound beta = mu (1 + e) |v_z-| is known; a sliding bounce keeps the slip's
        direction (u+ = (|u-| - beta / (2/5)) u_hat), so dv_t = -beta u+ / |u+|. A bounce that
        ended rolling (u+ = 0) forgot the incoming slip: it is taken at the sliding limit along
        the outgoing velocity (any slip up to that gives the same bounce)."""
        r = radius_m
        v_out = np.asarray(v_out, dtype=np.float64)
        w_out = np.asarray(w_out, dtype=np.float64)
        e = self.restitution
        vz = -v_out[2] / e if e > 0.0 else -abs(v_out[2])
        beta = self.friction * (1.0 + e) * abs(vz)
        u_out = np.array([v_out[0] - r * w_out[1], v_out[1] + r * w_out[0]])
        s = float(np.hypot(*u_out))
        if s > 1e-9 * max(1.0, float(np.hypot(*v_out[:2]))):
            dv = -beta * u_out / s
        else:
            h = float(np.hypot(*v_out[:2]))                     # at the limit |u-| = beta / (2/5)
            dv = -beta * (v_out[:2] / h if h > 0.0 else np.zeros(2))
        dv3 = np.array([dv[0], dv[1], 0.0])
        v_in = np.array([v_out[0] - dv[0], v_out[1] - dv[1], vz])
        return v_in, w_out - _spin_change(dv3, r)

    def local_jacobian(self, v: FloatArray, w: FloatArray, radius_m: float) -> FloatArray:
        r = radius_m
        alpha, u, beta, sliding = self._alpha(v, w, r)
        # du/d(v, omega): u_x = v_x - r w_y, u_y = v_y + r w_x
        du = np.zeros((2, 6))
        du[0, 0], du[0, 4] = 1.0, -r
        du[1, 1], du[1, 3] = 1.0, r
        if sliding:
            # dv_t = -beta u/|u|: d = -u_hat dbeta - beta (I - u_hat u_hat^T)/|u| du
            s = float(np.hypot(*u))
            uh = u / s
            dbeta = np.zeros(6)
            dbeta[2] = self.friction * (1.0 + self.restitution) * math.copysign(1.0, float(v[2]))
            d_dv = -np.outer(uh, dbeta) - beta / s * (np.eye(2) - np.outer(uh, uh)) @ du
        else:
            d_dv = -alpha * du
        J = np.zeros((6, 6))
        J[0:2] = d_dv
        J[0, 0] += 1.0
        J[1, 1] += 1.0
        J[2, 2] = -self.restitution
        c = SPIN_GAIN / r
        J[3] = c * d_dv[1]
        J[4] = -c * d_dv[0]
        J[3, 3] += 1.0
        J[4, 4] += 1.0
        J[5, 5] = 1.0
        return J


def bounce_frame(v_local: FloatArray) -> FloatArray:
    """Rotations (..., 3, 3) whose columns are (e_t, e_s, n) in the table frame for incoming
    velocities (..., 3) in the table frame: a vector x maps to the bounce frame by R^T x."""
    v = np.asarray(v_local, dtype=np.float64)
    h = np.linalg.norm(v[..., :2], axis=-1, keepdims=True)
    e_t = np.concatenate([v[..., :2] / np.maximum(h, 1e-9), np.zeros_like(h)], -1)
    e_z = np.broadcast_to(np.array([0.0, 0.0, 1.0]), e_t.shape)
    e_s = np.cross(e_z, e_t)
    return np.stack([e_t, e_s, e_z], -1)


def features(v_b: FloatArray, omega_b: FloatArray, radius_m: float) -> FloatArray:
    """(..., 7) features of eq. (4) from bounce-frame velocities and spins (..., 3)."""
    return np.concatenate([v_b, radius_m * omega_b, np.ones(v_b.shape[:-1] + (1,))], -1)


@dataclass(frozen=True, eq=False)
class LinearBounce(BounceModel):
    """Eq. (4): ``a_v`` (3, 7) and ``a_w`` (3, 7) in the bounce frame.

    ``cov_v_out`` (3, 3) [m^2/s^2] and ``cov_rw_out`` (3, 3) [m^2/s^2] are the residual
    covariances of the fit (what the map does not explain), used as bounce noise.
    ``radius_m`` is the ball radius the spin features were scaled by.
    """

    a_v: FloatArray
    a_w: FloatArray
    cov_v_out: FloatArray
    cov_rw_out: FloatArray
    radius_m: float = 0.02

    def __post_init__(self) -> None:
        for name, shape in (("a_v", (3, N_FEATURES)), ("a_w", (3, N_FEATURES)), ("cov_v_out", (3, 3)),
                            ("cov_rw_out", (3, 3))):
            object.__setattr__(self, name, readonly_copy(as_float_array(getattr(self, name), name, shape)))

    @classmethod
    def physical(cls, restitution: float, kappa: float, radius_m: float = 0.02) -> LinearBounce:
        """Eqs. (2)-(3) with a fixed alpha = `kappa`, written as eq. (4) (no noise)."""
        if not 0.0 <= restitution <= 1.0 or not 0.0 <= kappa <= 1.0:
            raise InvalidInputError(f"restitution and kappa must lie in [0, 1], got {restitution}, {kappa}")
        a_v = np.zeros((3, N_FEATURES))
        a_w = np.zeros((3, N_FEATURES))
        # slip of the contact point in the bounce frame: u_t = v_t - r w_s, u_s = v_s + r w_t
        a_v[0, 0], a_v[0, 4] = 1.0 - kappa, kappa
        a_v[1, 1], a_v[1, 3] = 1.0 - kappa, -kappa
        a_v[2, 2] = -restitution
        # r dw = 3/2 (-n x dv_tan): r dw_t = 3/2 dv_s, r dw_s = -3/2 dv_t
        dv_t = np.zeros(N_FEATURES)
        dv_t[0], dv_t[4] = -kappa, kappa
        dv_s = np.zeros(N_FEATURES)
        dv_s[1], dv_s[3] = -kappa, -kappa
        a_w[0, 3], a_w[1, 4], a_w[2, 5] = 1.0, 1.0, 1.0
        a_w[0] += SPIN_GAIN * dv_s
        a_w[1] -= SPIN_GAIN * dv_t
        return cls(a_v, a_w, np.zeros((3, 3)), np.zeros((3, 3)), radius_m)

    @classmethod
    def fit(cls, v_in: ArrayLike, omega_in: ArrayLike, v_out: ArrayLike, omega_out: ArrayLike, *,
            ridge: float = 1e-3, radius_m: float = 0.02) -> LinearBounce:
        """Least squares of eq. (4) from table-frame samples (N, 3) each, N >= 8.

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

    def local_batch(self, v: FloatArray, w: FloatArray, radius_m: float | None = None,
                    noise_v_b: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
        """(v+, omega+) (B, 3) each for (B, 3) table-frame inputs; `noise_v_b` (B, 3) [m/s] is
        added to the outgoing velocity in the bounce frame (sigma points of `cov_v_out`)."""
        r = bounce_frame(v)
        to_b = np.swapaxes(r, -1, -2)
        f = features(np.einsum("bij,bj->bi", to_b, v), np.einsum("bij,bj->bi", to_b, w), self.radius_m)
        v_b = f @ self.a_v.T
        if noise_v_b is not None:
            v_b = v_b + noise_v_b
        w_b = f @ self.a_w.T / self.radius_m
        return np.einsum("bij,bj->bi", r, v_b), np.einsum("bij,bj->bi", r, w_b)

    def local(self, v: FloatArray, w: FloatArray, radius_m: float | None = None) -> tuple[FloatArray, FloatArray]:
        v1, w1 = self.local_batch(np.asarray(v, dtype=np.float64)[None], np.asarray(w, dtype=np.float64)[None])
        return v1[0], w1[0]

    def local_jacobian(self, v: FloatArray, w: FloatArray, radius_m: float | None = None) -> FloatArray:
        """Eq. (4) differentiated, with the heading psi of the bounce frame:
        out = B(psi) M(psi)^T x + B(psi) c, B = blockdiag(R, R / r), M = blockdiag(R, r R), so
        d out = B L M^T dx + (dB/dpsi ...) dpsi, dpsi/dv = (-v_y, v_x, 0)/h^2."""
        r = self.radius_m
        v = np.asarray(v, dtype=np.float64)
        w = np.asarray(w, dtype=np.float64)
        R = bounce_frame(v)
        K = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])       # dR/dpsi = K R
        A = np.vstack([self.a_v, self.a_w])                                       # (6, 7): [v_b; r w_b]
        L = A[:, :6]
        S_in = np.diag([1.0, 1.0, 1.0, r, r, r])                                  # features from (v_b, w_b)
        S_out = np.diag([1.0, 1.0, 1.0, 1.0 / r, 1.0 / r, 1.0 / r])
        Rb = np.zeros((6, 6))
        Rb[:3, :3] = Rb[3:, 3:] = R
        J = Rb @ S_out @ L @ S_in @ Rb.T
        h2 = v[0] ** 2 + v[1] ** 2
        if h2 > 1e-18:
            Kb = np.zeros((6, 6))
            Kb[:3, :3] = Kb[3:, 3:] = K
            x = np.concatenate([v, w])
            f = A @ np.concatenate([S_in @ Rb.T @ x, [1.0]])
            # d out/d psi = K Rb S_out f + Rb S_out L S_in (K Rb)^T x
            d_psi = Kb @ Rb @ S_out @ f + Rb @ S_out @ L @ S_in @ (Kb @ Rb).T @ x
            g = np.zeros(6)
            g[0], g[1] = -v[1] / h2, v[0] / h2
            J = J + np.outer(d_psi, g)
        return J
