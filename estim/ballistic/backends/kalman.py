"""The filterpy filters of the ballistic state, each wrapping one in-place filterpy object.

- ``"kf"``: the linear `filterpy.kalman.KalmanFilter` on 3-D points: a measured
  point, or a frame triangulated by `PixelModel.point` with its covariance
  R_k = sigma^2 (J^T J)^-1. Gravity is part of the state, x = [p (3) [m], v (3)
  [m/s], a_z (1) [m/s^2]] with a_z = -g held constant (zero variance), because
  filterpy's `rts_smoother` ignores a control input B u. Needs the gravity-only
  model (it is linear).
- ``"ekf"``: `filterpy.kalman.ExtendedKalmanFilter` on the sensor's raw rows
  (pixels or points): H, h(x), R of the measured rows only; the state is
  predicted through `BallisticModel.propagate_state` and the covariance with
  its exact Jacobian F.
- ``"ukf"``: `filterpy.kalman.UnscentedKalmanFilter` (Van der Merwe's scaled
  sigma points) on the raw rows, f = `BallisticModel.propagate_state` on all
  sigma points at once.

The state may be augmented with estimated parameters (`models.ParamLayout`):
[p, v, (k), (omega)] for "ekf" and "ukf". A parameter is constant over a flight
(no process noise) and k is not clipped at 0 inside the filter: a clipped map
is flat in k below 0, so near k = 0 (a drag-free throw) the estimate of k would
drift negative unopposed and the filter become overconfident (mean 7-dof NEES
10.7 clipped, 7.4 unclipped, 30 drag-free throws). Estimates report k as
estimated; their crossings and `effective_model` clip it at 0.

Each backend has `predict(dt_s)`, `position()` (the predicted p and P_pp for the
gate), `update(frame, rows)` and `state()`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np
from filterpy.common import reshape_z
from filterpy.kalman import ExtendedKalmanFilter, KalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

from estim.ballistic.gating import nis, nis3_between
from estim.ballistic.models import BallisticModel, ParamLayout, process_noise, transition_matrix
from estim.ballistic.sensors.base import Frame, SensorModel, TriangulatedPoint
from estim.linalg import inv3_sym, inv3_sym_matrix, sym
from estim.typing import BoolArray, FloatArray

# Van der Merwe's scaled sigma points: spread alpha sqrt(n + kappa) standard
# deviations; beta = 2 is optimal for Gaussians. alpha = 0.5 keeps the central
# weight moderate (W0 = 1 - 1/alpha^2 = -3) while staying local.
UKF_ALPHA, UKF_BETA, UKF_KAPPA = 0.5, 2.0, 0.0
_F64 = np.dtype(np.float64)


def gravity_state_transition(dt_s: float) -> FloatArray:
    """Transition matrix, shape (7, 7), of the "kf" state x = [p (3) [m], v (3) [m/s], a_z [m/s^2]].

    p' = p + v dt + a_z dt^2/2 e_z, v' = v + a_z dt e_z, a_z' = a_z over `dt_s` [s] (negative
    runs it backwards). Public so that peers (a plain filterpy or pykalman filter in
    `estim.bench.estimators`) are given exactly the filter's own transition.
    """
    F = np.eye(7)
    F[:6, :6] = transition_matrix(dt_s)
    F[2, 6] = 0.5 * dt_s**2
    F[5, 6] = dt_s
    return F


@functools.lru_cache(maxsize=64)
def _transition_and_noise(dt_s: float, q: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """F (`gravity_state_transition`), Q and F^T of one step of `dt_s` with process noise `q`,
    read-only. Cached by the exact dt: frames come at a fixed rate, but the differences of
    their stamps vary in the last bits, so one instance's single cached step would miss
    often, and every new track would build them again."""
    F = gravity_state_transition(dt_s)
    Q = np.zeros((7, 7))
    Q[:6, :6] = process_noise(dt_s, q)
    F.flags.writeable = Q.flags.writeable = False            # shared by the recorded RTS steps
    return F, Q, F.T


def _inv_spd3(S: FloatArray) -> FloatArray:
    """S^-1 of the 3x3 innovation covariance for filterpy's update (its `inv` attribute): the
    cofactor inverse in scalars (`estim.linalg.inv3_sym`, cheaper than numpy's per-call cost
    on one 3x3 matrix), numpy's inverse when S is singular to working precision."""
    out = inv3_sym_matrix(S)
    return out if out is not None else np.linalg.inv(S)


def _inv_innovation(P_pp: FloatArray, R: FloatArray) -> FloatArray:
    """`_inv_spd3` of S = P_pp + R, the sum taken in scalars for float64 (3, 3) arrays (the same
    numbers as numpy's sum; S as an array only when it is singular, for numpy's inverse)."""
    if not (type(R) is np.ndarray and R.dtype is _F64 and R.shape == (3, 3)):
        return _inv_spd3(P_pp + R)
    (a, b, c), (_, d, e), (_, _, f) = P_pp.tolist()
    (ra, rb, rc), (_, rd, re), (_, _, rf) = R.tolist()
    inv = inv3_sym(a + ra, b + rb, c + rc, d + rd, e + re, f + rf)
    if inv is None:
        return np.linalg.inv(P_pp + R)
    i00, i01, i02, i11, i12, i22 = inv
    return np.array([i00, i01, i02, i01, i11, i12, i02, i12, i22]).reshape(3, 3)


def _inv_pv_block(P: FloatArray) -> FloatArray:
    """The pseudoinverse of a predicted [p, v, a_z] covariance, for the RTS gain.

    a_z has zero variance, so its row and column of P are zero: P = [[A, 0], [0, 0]]
    and its pseudoinverse is exactly [[A^-1, 0], [0, 0]], one 6x6 inverse instead of
    the SVD of `np.linalg.pinv`. A singular A falls back to the pseudoinverse.
    """
    out = np.zeros_like(P)
    try:
        out[:6, :6] = np.linalg.inv(P[:6, :6])
    except np.linalg.LinAlgError:
        return np.linalg.pinv(P)
    if np.any(P[6]) or not np.isfinite(out).all():
        return np.linalg.pinv(P)
    return out


class KfBackend:
    """Linear KF on 3-D points, state [p, v, a_z] (a_z = -g, zero variance).

    The state lives in a filterpy `KalmanFilter` (``x``, ``P``; its `rts_smoother` smooths
    the recorded steps). Each frame runs that filter's predict and Joseph-form update
    equations, term for term as `KalmanFilter.predict` and `KalmanFilter.update` evaluate
    them (the same products in the same order: the same numbers, which the tests check
    against filterpy's own methods), without the per-call bookkeeping those methods add for
    a general filter and that nothing here reads (the prior and posterior copies, the deep
    copy of z, the reshape of z, the cleared likelihoods). With H = [I 0] the products H x,
    P H^T and H P H^T are exact selections of x and P (a product with ones and zeros adds
    nothing but zeros), so they are taken as slices; S^-1 is the cofactor inverse of the
    filter's `inv` hook (`_inv_spd3`, here of S summed in scalars); a zero Q is not added.
    """

    def __init__(self, x0: FloatArray, P0: FloatArray, model: BallisticModel, q: float, sensor: SensorModel,
                 record: bool) -> None:
        kf = KalmanFilter(dim_x=7, dim_z=3)
        kf.inv = _inv_spd3                                   # filterpy's documented hook for S^-1
        kf.x = np.append(x0[:6], -model.g)
        P = np.zeros((7, 7))
        P[:6, :6] = P0[:6, :6]
        kf.P = P
        kf.H = np.hstack([np.eye(3), np.zeros((3, 4))])     # z = p
        self._kf, self._q, self._sensor, self._record = kf, q, sensor, record
        self._I = np.eye(7)
        self.last_point: TriangulatedPoint | None = None
        # RTS inputs: Fs[k], Qs[k] lead from step k-1 to k (filterpy's convention).
        self._dts: list[float] = []                          # the time of each recorded step [s]
        self._dt_step = 0.0
        self.Xs: list[FloatArray] = [kf.x.copy()]
        self.Ps: list[FloatArray] = [kf.P.copy()]
        self.Fs: list[FloatArray] = [np.eye(7)]
        self.Qs: list[FloatArray] = [np.zeros((7, 7))]

    def state(self) -> tuple[FloatArray, FloatArray]:
        return self._kf.x[:6], self._kf.P[:6, :6]

    def position(self) -> tuple[FloatArray, FloatArray]:
        return self._kf.x[:3], self._kf.P[:3, :3]

    def predict(self, dt_s: float) -> None:
        F, Q, FT = _transition_and_noise(dt_s, self._q)
        self._F, self._Q = F, Q
        kf = self._kf
        # `KalmanFilter.predict` with this F and Q (no control input, fading memory 1)
        kf.x = F.dot(kf.x)                                   # x = F x
        FPFT = F.dot(kf.P).dot(FT)
        kf.P = FPFT + Q if self._q != 0.0 else FPFT          # P = F P F^T + Q (Q = 0: adds nothing)
        self._dt_step = dt_s

    def point(self, frame: Frame, rows: BoolArray) -> TriangulatedPoint | None:
        """The frame's point from the gate-accepted rows (None: fewer than two cameras)."""
        return self._sensor.point(frame, rows)

    def update(self, frame: Frame, rows: BoolArray, point: TriangulatedPoint | None = None,
               point_nis: float | None = None) -> float | None:
        """Update with the frame's point (given, or triangulated from `rows`); return its NIS
        (`point_nis` when the caller has it already, as the point-space gate does)."""
        pt = point if point is not None else self.point(frame, rows)
        if pt is None:
            return None
        kf = self._kf
        x, P, R = kf.x, kf.P, pt.R
        z = pt.p_world
        if type(z) is not np.ndarray or z.shape != (3,):
            z = reshape_z(z, 3, 1)                           # as `KalmanFilter.update` reads z
        # `KalmanFilter.update` with this z and R (class docstring: H = [I 0] as slices)
        y = z - x[:3]                                        # y = z - H x
        PHT = P[:, :3]                                       # P H^T
        value = point_nis if point_nis is not None else nis3_between(pt.p_world, x[:3], PHT[:3], R)
        K = PHT.dot(_inv_innovation(PHT[:3], R))             # K = P H^T S^-1, S = H P H^T + R
        kf.x = x + K.dot(y)                                  # x = x + K y
        I_KH = self._I - K.dot(kf.H)                         # I - K H
        kf.P = I_KH.dot(P).dot(I_KH.T) + K.dot(R).dot(K.T)   # Joseph form: (I-KH)P(I-KH)' + KRK'
        return value

    def end_step(self) -> None:
        """Record the step for RTS smoothing (after predict and any update)."""
        if self._record:
            self._dts.append(self._dt_step)
            if self._q == 0.0:
                return                                       # smoothed in closed form (`smoothed_first`)
            self.Xs.append(self._kf.x.copy())
            self.Ps.append(self._kf.P.copy())
            self.Fs.append(self._F)
            self.Qs.append(self._Q)

    def smoothed_first(self) -> tuple[FloatArray, FloatArray]:
        """RTS-smoothed [p, v] (6,), (6, 6) at the first step (the filter's start).

        Without process noise the RTS recursion has a closed form: with Q = 0 its
        gain is K_k = P_k F^T (F P_k F^T)^-1 = F^-1, so x_s,k = F^-1 x_s,k+1 and
        P_s,k = F^-1 P_s,k+1 F^-T: the smoothed start is the last filtered state
        carried back through the model, F(-T) with T the whole time (the
        transitions compose, F(a) F(b) = F(a + b)). That is exact and skips
        filterpy's backward pass, a third of a 20-frame batch; with process noise
        filterpy's `rts_smoother` runs.
        """
        if self._q == 0.0:
            F_back = gravity_state_transition(-sum(self._dts))
            x = F_back @ self._kf.x
            P = F_back @ self._kf.P @ F_back.T
            return x[:6], sym(P[:6, :6])
        Xs, Ps = np.array(self.Xs), np.array(self.Ps)
        xs, Ps_s, _, _ = self._kf.rts_smoother(Xs, Ps, self.Fs, self.Qs, inv=_inv_pv_block)
        return xs[0, :6], sym(Ps_s[0, :6, :6])


class _ModelEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the state predicted through the ballistic model.

    `predict_x` is filterpy's documented extension point for a nonlinear
    prediction; the covariance prediction P = F P F^T + Q stays filterpy's.
    """

    x_next: FloatArray

    def predict_x(self, u: object = 0) -> None:
        self.x = self.x_next


class EkfBackend:
    """EKF on the sensor's raw rows, state [p, v, (k), (omega)]."""

    def __init__(self, x0: FloatArray, P0: FloatArray, model: BallisticModel, q: float, sensor: SensorModel,
                 layout: ParamLayout) -> None:
        ekf = _ModelEKF(dim_x=layout.dim, dim_z=sensor.dim)
        ekf.x = np.array(x0, dtype=np.float64)
        ekf.P = np.array(P0, dtype=np.float64)
        self._ekf, self._model, self._q, self._sensor, self._layout = ekf, model, q, sensor, layout

    def state(self) -> tuple[FloatArray, FloatArray]:
        return self._ekf.x, self._ekf.P

    def position(self) -> tuple[FloatArray, FloatArray]:
        return self._ekf.x[:3], self._ekf.P[:3, :3]

    def predict(self, dt_s: float) -> None:
        ekf, model = self._ekf, self._model
        if model.is_linear and self._layout.dim == 6:
            ekf.x_next, ekf.F = model.propagate_state(ekf.x, dt_s), transition_matrix(dt_s)
        else:
            ekf.x_next, ekf.F = model.propagate_state_jacobian(ekf.x, dt_s, self._layout)  # RK4 and its Jacobian
        ekf.Q = process_noise(dt_s, self._q, self._layout.dim)
        ekf.predict()                                        # x = f(x); P = F P F^T + Q

    def update(self, frame: Frame, rows: BoolArray) -> float | None:
        ekf, sensor = self._ekf, self._sensor
        z = sensor.flat(frame)[rows]
        hx = sensor.h(ekf.x[:3])[rows]
        H = np.zeros((z.shape[0], self._layout.dim))
        H[:, :3] = sensor.jacobian(ekf.x[:3])[rows]
        R = sensor.noise_cov(frame, rows)
        value = nis(z - hx, H @ ekf.P @ H.T + R)            # y = z - h(x), S = H P H^T + R
        ekf.update(z, HJacobian=lambda _x: H, Hx=lambda _x: hx, R=R)
        ekf.P = sym(ekf.P)
        return value


class _BatchUKF(UnscentedKalmanFilter):
    """filterpy's UKF with the sigma points propagated in one batch call.

    `compute_process_sigmas` is the step filterpy runs before the unscented
    transform of the prediction; the batch map is the same f on every point.
    `cross_variance` is filterpy's P_xz = sum_i W_c,i (X_i - x)(Z_i - z)^T as one
    matrix product instead of a Python loop of outer products (the state's and
    the pixels' residuals are plain differences here, as filterpy's defaults).
    """

    fx_batch: Callable[[FloatArray, float], FloatArray]

    def compute_process_sigmas(self, dt, fx=None, **fx_args):  # noqa: D401 - filterpy's signature
        sigmas = self.points_fn.sigma_points(self.x, self.P)
        self.sigmas_f = self.fx_batch(sigmas, dt)

    def cross_variance(self, x, z, sigmas_f, sigmas_h):  # noqa: D401 - filterpy's signature
        return ((sigmas_f - x) * self.Wc[:, None]).T @ (sigmas_h - z)


class UkfBackend:
    """UKF on the sensor's raw rows, state [p, v, (k), (omega)]."""

    def __init__(self, x0: FloatArray, P0: FloatArray, model: BallisticModel, q: float, sensor: SensorModel,
                 layout: ParamLayout) -> None:
        n = layout.dim
        points = MerweScaledSigmaPoints(n, alpha=UKF_ALPHA, beta=UKF_BETA, kappa=UKF_KAPPA)
        ukf = _BatchUKF(dim_x=n, dim_z=sensor.dim, dt=0.0, hx=lambda x: sensor.h(x[:3]),
                        fx=lambda x, dt: model.propagate_state(x, dt, layout), points=points)
        ukf.fx_batch = lambda X, dt: model.propagate_state(X, dt, layout)
        ukf.x = np.array(x0, dtype=np.float64)
        ukf.P = np.array(P0, dtype=np.float64)
        self._ukf, self._model, self._q, self._sensor, self._layout = ukf, model, q, sensor, layout

    def state(self) -> tuple[FloatArray, FloatArray]:
        return self._ukf.x, self._ukf.P

    def position(self) -> tuple[FloatArray, FloatArray]:
        return self._ukf.x[:3], self._ukf.P[:3, :3]

    def predict(self, dt_s: float) -> None:
        ukf = self._ukf
        ukf.Q = process_noise(dt_s, self._q, self._layout.dim)
        ukf.predict(dt=dt_s)                                 # unscented transform through f

    def _hx_rows(self, rows: BoolArray) -> Callable[[FloatArray], FloatArray]:
        """h(x) restricted to the measured rows, projecting all sigma points in one batch.

        filterpy calls hx once per sigma point, in order; the batch projection
        is looked up by position and used only when the point handed in is that
        sigma point, so the result never depends on filterpy's loop order.
        """
        sigmas = self._ukf.sigmas_f
        batch = self._sensor.h_batch(sigmas[:, :3])[:, rows]
        # Keyed by the sigma point's bytes: equal bytes are equal values (a NaN or a -0.0
        # that misses the table is projected on its own), and ~0.3 us against ~3 us for
        # np.array_equal per point.
        table = {sigma.tobytes(): h_i for sigma, h_i in zip(sigmas, batch)}
        h = self._sensor.h

        def hx(x: FloatArray) -> FloatArray:
            found = table.get(x.tobytes())
            return found if found is not None else h(x[:3])[rows]
        return hx

    def update(self, frame: Frame, rows: BoolArray) -> float | None:
        ukf = self._ukf
        z = self._sensor.flat(frame)[rows]
        R = self._sensor.noise_cov(frame, rows)
        ukf.update(z, R=R, hx=self._hx_rows(rows))          # S = sum W_c (Z - z)(Z - z)^T + R
        ukf.P = sym(ukf.P)
        return nis(ukf.y, ukf.S)                          # NIS = y^T S^-1 y
