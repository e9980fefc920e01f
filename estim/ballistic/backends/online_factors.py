"""The factors of the online graphs (`online_smoother.SmootherBackend`): one Vector6 X(k) = [p; v] per frame.

The online smoothers take each frame as one factor that is linear in X(k) (module docstring of
`smoother`): the gravity-only graph is then linear, ISAM2 solves it exactly without
relinearising, and the marginal of the newest state is one 6x6 block of the root clique. The
dynamics steps, noise and parameter helpers are the batch graphs' (`factor_graph`).
"""

from __future__ import annotations

from collections.abc import Callable

import gtsam
import numpy as np
from gtsam.symbol_shorthand import K, W, X

from estim.ballistic.backends.factor_graph import (
    process_noise,
    put_parameter_jacobians,
    read_parameters,
    spin_per_frame,
    spin_state_noise,
    whitened_gravity_step,
)
from estim.ballistic.backends.gtsam_sensors import robust_noise
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.linalg import cholesky3_upper, solve_upper3
from estim.typing import FloatArray


def state_error_function(model: BallisticModel, dt_s: float, layout: ParamLayout) -> Callable:
    """The residual of the drag / spin `CustomFactor` over (X(k), X(k+1)[, K(0)][, W(0)]).

    ``e = X(k+1) - f([X(k); k; omega])`` (6,) [m, m/s] with f the RK4 map; Jacobians
    ``-Phi[:6, :6], I6, -Phi[:6, params]``. gtsam whitens e by Q.
    """
    eye6 = np.eye(6)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> FloatArray:
        keys = this.keys()
        x0 = np.empty(layout.dim)
        x0[:6] = values.atVector(keys[0])
        read_parameters(x0, values, keys, 2, layout)
        x1 = values.atVector(keys[1])
        if jacobians is None:
            return x1 - model.propagate_state(x0, dt_s, layout)[:6]
        pred, Phi = model.propagate_state_jacobian(x0, dt_s, layout)
        jacobians[0] = -Phi[:6, :6]
        jacobians[1] = eye6
        put_parameter_jacobians(jacobians, Phi[:6], 2, layout)
        return x1 - pred[:6]

    return error


def spin_state_error_function(model: BallisticModel, dt_s: float, layout: ParamLayout) -> Callable:
    """The residual of the online `CustomFactor` with the spin held per frame, over
    (X(k), W(k), X(k+1), W(k+1)[, K(0)]): ``[X(k+1); W(k+1)] - f([X(k); k; W(k)])`` (9,)."""
    dim, w_sl, k_idx = layout.dim, layout.spin_slice, layout.k_index
    sel = np.r_[0:6, np.arange(dim)[w_sl]]
    eye6, eye3 = np.eye(6), np.eye(3)
    top = np.vstack([eye6, np.zeros((3, 6))])
    bottom = np.vstack([np.zeros((6, 3)), eye3])

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> FloatArray:
        keys = this.keys()
        x0 = np.empty(dim)
        x0[:6] = values.atVector(keys[0])
        x0[w_sl] = values.atVector(keys[1])
        if layout.drag:
            x0[k_idx] = values.atDouble(keys[4])
        x1 = np.concatenate([values.atVector(keys[2]), values.atVector(keys[3])])
        if jacobians is None:
            return x1 - model.propagate_state(x0, dt_s, layout)[sel]
        pred, Phi = model.propagate_state_jacobian(x0, dt_s, layout)
        Phi = Phi[sel]
        jacobians[0] = -Phi[:, :6]
        jacobians[1] = -Phi[:, w_sl]
        jacobians[2] = top
        jacobians[3] = bottom
        if layout.drag:
            jacobians[4] = -Phi[:, k_idx:k_idx + 1]
        return x1 - pred[sel]

    return error


class StateFactors:
    """Factors of the online graphs over X(k) = [p; v] (Vector6), for one motion model and sensor.

    Through a bounce with the spin estimated, the spin is one W(k) per frame beside X(k)
    (module docstring; `per_frame`), and each step's factor is `spin_state_error_function`.

    `dynamics(k0, k1, dt)`: gravity only, a ``JacobianFactor`` of the whitened exact step
    (`whitened_gravity_step`) in a ``LinearContainerFactor`` linearised at zero (the
    pitfall of the module docstring); with drag or spin a ``CustomFactor`` with
    `state_error_function`. The whitened matrices are cached per dt (frames come at a
    fixed rate).

    `measurement(k, frame, rows, x_at)`: the frame's measured rows linearised at the state
    `x_at` (the prediction, as an EKF update: z - h(p^-) = H (p - p^-) + noise, H = dh/dp at p^-),
    whitened by R^-1/2 (``S = R^-1/2 H``, ``c = R^-1/2 (z - h(p^-))``), as one
    ``PriorFactorVector`` on X(k) whose noise is the 6x6 square-root information
    ``[[S, 0], [0, 0]]`` (S on the position, nothing on the velocity; ``smart=False`` keeps
    the zero rows) and whose mean solves ``S (mean - p^-) = c``. Three rows or more are
    first reduced to the three of the information form, ``U^T U = H^T R^-1 H`` and
    ``mean = p^- + (H^T R^-1 H)^-1 H^T R^-1 (z - h(p^-))`` (the same quadratic up to a constant). The
    linearisation error is second order in |p - p^-|: the online estimate sits ~1e-5 m from
    the batch optimum of the pixel factors on the thesis throw, as ISAM2 with projection
    factors and one Gauss-Newton step per frame did (`SmootherBackend.refine` relinearises).
    (A frame's triangulated point in its place is also exact to first order, but it is
    linearised at the triangulation, ~5 mm off in depth: 0.3 mm, 0.06 sigma, from the
    optimum on the same throw.)

    The measurement factor and the gravity step are linear in X(k): gtsam's error and
    Jacobians of them are exact wherever it linearises.
    """

    def __init__(self, sensor: object, model: BallisticModel, layout: ParamLayout, q_m2ps3: float,
                 robust: str | None) -> None:
        self.sensor, self.model, self.layout, self.q, self.robust = sensor, model, layout, q_m2ps3, robust
        self.linear = model.is_linear and layout.dim == 6
        self.per_frame = spin_per_frame(model, layout)
        self._steps: dict[float, tuple] = {}
        self._extra_keys = ([K(0)] if layout.drag else []) + ([W(0)] if layout.spin and not self.per_frame else [])
        self._unit6 = gtsam.noiseModel.Unit.Create(6)

    def dynamics(self, k0: int, k1: int, dt_s: float) -> gtsam.NonlinearFactor:
        step = self._steps.get(dt_s)
        if step is None:
            if len(self._steps) > 64:
                self._steps.clear()
            if self.linear:
                step = whitened_gravity_step(dt_s, self.model.g, self.q)
            elif self.per_frame:
                step = (gtsam.noiseModel.Gaussian.Covariance(spin_state_noise(dt_s, self.q)),
                        spin_state_error_function(self.model, dt_s, self.layout))
            else:
                step = (gtsam.noiseModel.Gaussian.Covariance(process_noise(dt_s, self.q)),
                        state_error_function(self.model, dt_s, self.layout))
            self._steps[dt_s] = step
        if self.linear:
            A1, A0, b = step
            zero = gtsam.Values()
            zero.insert(X(k0), _ZERO6)
            zero.insert(X(k1), _ZERO6)
            return gtsam.LinearContainerFactor(gtsam.JacobianFactor(X(k1), A1, X(k0), A0, b, self._unit6), zero)
        noise, error = step
        if self.per_frame:
            return gtsam.CustomFactor(noise, [X(k0), W(k0), X(k1), W(k1)] + self._extra_keys, error)
        return gtsam.CustomFactor(noise, [X(k0), X(k1)] + self._extra_keys, error)

    def measurement(self, k: int, frame: object, rows: np.ndarray, x_at: FloatArray) -> gtsam.NonlinearFactor | None:
        """The factor of the frame's `rows` on X(k), linearised at the state `x_at` (class docstring);
        None when h or H is not finite there (the position is behind a camera) or the rows do not
        fix the position they should (parallel rays)."""
        sensor = self.sensor
        p = np.asarray(x_at[:3], dtype=np.float64)
        h, H = sensor.h_and_jacobian(p)
        h, H = h[rows], H[rows]
        if not (np.isfinite(h).all() and np.isfinite(H).all()):
            return None
        R = sensor.noise_cov(frame, rows)
        y = sensor.flat(frame)[rows] - h
        d = np.diagonal(R)
        diagonal = np.count_nonzero(R) == d.shape[0]
        S6 = np.zeros((6, 6))
        mean = np.zeros(6)
        if y.shape[0] < 3:                                   # one camera: S = R^-1/2 H, mean p + S^+ c
            W = np.diag(1.0 / np.sqrt(d)) if diagonal else np.linalg.inv(np.linalg.cholesky(R))
            S, c = W @ H, W @ y
            SSt = S @ S.T
            if not abs(np.linalg.det(SSt)) > 0.0:
                return None
            S6[:S.shape[0], :3] = S
            mean[:3] = p + S.T @ np.linalg.solve(SSt, c)
        else:                                                # information form: U^T U = H^T R^-1 H
            HtRinv = (H / d[:, None]).T if diagonal else np.linalg.solve(R, H).T
            U = cholesky3_upper(HtRinv @ H)
            if U is None:
                return None
            S6[:3, :3] = U
            mean[:3] = p + solve_upper3(U, HtRinv @ y)
        noise = robust_noise(gtsam.noiseModel.Gaussian.SqrtInformation(S6, False), self.robust)
        return gtsam.PriorFactorVector(X(k), mean, noise)

    def keys(self, k: int) -> list[int]:
        """Keys of the augmented state of frame k, in the order [x, (k), (omega)]."""
        if self.per_frame:
            return [X(k)] + self._extra_keys + [W(k)]
        return [X(k)] + self._extra_keys

    def insert(self, values: gtsam.Values, k: int, x_aug: FloatArray) -> None:
        """The initial value of frame k's state (and of its spin, held per frame)."""
        insert_online_state(values, k, x_aug)
        if self.per_frame:
            values.insert(W(k), np.asarray(x_aug[self.layout.spin_slice], dtype=np.float64))


_ZERO6 = np.zeros(6)


def insert_online_state(values: gtsam.Values, k: int, x: FloatArray) -> None:
    values.insert(X(k), np.asarray(x[:6], dtype=np.float64))


def read_online_state(solver: object, k: int, layout: ParamLayout, per_frame: bool = False) -> FloatArray:
    """[p, v, (k), (omega)] of frame k from an ISAM2 / fixed-lag solver of an online graph
    (`per_frame`: the spin of frame k, W(k))."""
    x = solver.calculateEstimateVector(X(k))
    if layout.dim == 6:
        return np.asarray(x, dtype=np.float64)
    parts = [x]
    if layout.drag:
        parts.append([solver.calculateEstimateDouble(K(0))])
    if layout.spin:
        parts.append(solver.calculateEstimateVector(W(k) if per_frame else W(0)))
    return np.concatenate([np.asarray(p, dtype=np.float64) for p in parts])

