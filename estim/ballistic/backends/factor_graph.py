"""GTSAM factors of the ballistic dynamics, and graph utilities shared by batch and online smoothing.

Variables (one pair per frame k with a measurement, `gtsam.symbol_shorthand`)::

    P(k) : Point3  ball position in world [m]
    V(k) : Vector3 ball velocity in world [m/s]
    K(0) : double  drag constant k [1/m]          (only when estimated)
    W(0) : Vector3 spin omega in world [rad/s]    (only when estimated)

Measurement factors come from the sensor adapter (`gtsam_sensors.SensorFactors`:
native projection factors for pixels, a PriorFactorPoint3 for points).

The online graphs hold one Vector6 per frame instead, X(k) = [p; v]: their factors are
`online_factors`, built on the steps and helpers here.

Dynamics of the gravity-only model, native and linear. The exact discrete model
is ``x(k+1) = F(dt) x(k) + u(dt) + w`` (eq. 4.7-4.9 of Lund 2002) with the
white-noise-acceleration ``w ~ N(0, Q)``, ``Q = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I,
dt I]]`` over ``(r_p, r_v) = (P(k+1) - P(k) - V(k) dt + g dt^2/2 e_z, V(k+1) - V(k)
+ g dt e_z)``. Q couples position and velocity, so it is whitened exactly by
its block LDL^T with the velocity first::

    r_v          ~ N(0, q dt I)                          (marginal)
    r_p | r_v    ~ N(dt/2 r_v, q dt^3/12 I)               (conditional)
    r_p - dt/2 r_v = P(k+1) - P(k) - dt/2 (V(k) + V(k+1)) (trapezoid rule; g cancels)

Both rows are linear in the four states: whitened (``/ sigma_p``, ``/ sigma_v``), the
steps of `GRAVITY_CHUNK_STEPS` consecutive frames are one ``JacobianFactor`` (built
through ``GaussianConditional``, which takes any number of keys) wrapped in a
``LinearContainerFactor`` whose linearisation point is ZERO for all its keys: without
that point the container treats the factor as acting on the update delta and its
error is silently 0.

Dynamics with drag or spin (known or estimated): one ``CustomFactor`` per step
over (P(k), V(k), P(k+1), V(k+1)[, K(0)][, W(0)]) with the residual
``[P(k+1); V(k+1)] - f(P(k), V(k); k, omega)``, f the RK4 map of
`BallisticModel.propagate_state_jacobian` and its exact Jacobians, noise
``Gaussian.Covariance(Q)``.

Through a bounce (a model with a table) the spin is not constant: a bounce changes it. An
estimated spin is then one variable per frame, W(k), and each step's factor has the residual
``[P(k+1); V(k+1); W(k+1)] - f(P(k), V(k), W(k); k)`` (9,), f carrying the spin through any
bounce in the step (`chunked_spin_dynamics_factor`); W(0) takes the spin prior. The spin's
rows get the floor `SPIN_FLOOR_RAD2PS3` (a near-hard constant spin between bounces).

Process noise q [m^2/s^3] models unmodelled accelerations; q = 0 gets the floor
`Q_FLOOR_M2PS3` (1e-8 at the reference noise of the sensor, scaled with the
sensor noise squared) that keeps the dynamics near-hard but factorisable. The
floor's effect on the thesis throw's crossing is far below a micrometre (the
tests bound it). With it gtsam's Cholesky-based ``Marginals`` reports an "indeterminate
system", so every factorisation here is QR.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import gtsam
import numpy as np
from gtsam.symbol_shorthand import K, P, V, W

from estim.ballistic.models import BallisticModel, ParamLayout, process_noise
from estim.ballistic.priors import DEFAULT_PRIOR, ParamPrior
from estim.typing import FloatArray

Q_FLOOR_M2PS3 = 1e-8     # process-noise floor that keeps q = 0 dynamics nearly hard [m^2/s^3] ...
FLOOR_REFERENCE = {"px": 0.5, "m": 0.002}   # ... at these sensor noises; it scales with noise^2
_E_Z = np.array([0.0, 0.0, 1.0])
_I3 = np.eye(3)


def q_effective(process_noise_q: float, noise_scale: float, unit: str) -> float:
    """q with the floor [m^2/s^3].

    The floor scales with the sensor noise squared (it is `Q_FLOOR_M2PS3` at
    0.5 px, or 2 mm for points; as it is for a sensor in other units), so the weight of the dynamics relative to the
    measurements is the same at every noise level: with very precise
    measurements a fixed floor would start to bend the trajectory (6 um at
    0.001 px), with noisy ones it would be needlessly stiff.
    """
    reference = FLOOR_REFERENCE.get(unit)
    if reference is None:                    # a sensor in units of its own: the floor as it is
        return process_noise_q + Q_FLOOR_M2PS3
    return process_noise_q + Q_FLOOR_M2PS3 * (noise_scale / reference) ** 2


@functools.lru_cache(maxsize=1024)
def _zero_point(keys_p: tuple[int, ...], keys_v: tuple[int, ...]) -> gtsam.Values:
    """The zero linearisation point of a LinearContainerFactor (Point3 for P, Vector for V).
    Cached by its keys (a container factor keeps its own copy, so one Values serves all)."""
    zero = gtsam.Values()
    z3 = np.zeros(3)
    for key in keys_p:
        zero.insertPoint3(key, z3)
    for key in keys_v:
        zero.insert(key, z3)
    return zero


def gravity_dynamics_factors(k0: int, k1: int, dt_s: float, g: float, q_m2ps3: float) -> list:
    """The native factor of one gravity-only step k0 -> k1 (module docstring): ``[LinearContainerFactor]``."""
    return [gravity_chunk_factor([k0, k1], [dt_s], g, q_m2ps3)]


GRAVITY_CHUNK_STEPS = 4   # gravity steps per linear factor in batch graphs (a cheaper build than one
                          # factor per step, and the same elimination)


def gravity_chunk_factor(ks: list[int], dts_s: FloatArray, g: float,
                         q_m2ps3: float) -> gtsam.LinearContainerFactor:
    """The M = len(dts_s) gravity steps between the frames ks[0], ..., ks[M] as ONE linear factor.

    Each step's two rows of the module docstring, whitened, ``(r_p - dt/2 r_v) / sigma_p`` and
    ``r_v / sigma_v`` (`whitened_gravity_step`), stacked (6M rows) in a ``JacobianFactor``
    built through ``GaussianConditional`` (which takes any number of keys) and wrapped in a
    ``LinearContainerFactor`` linearised at ZERO: without that point the container treats the
    factor as acting on the update delta and its error is silently 0.
    """
    M = len(dts_s)
    rows = 6 * M
    Ab = np.zeros((rows, 6 * (M + 1)))                  # columns: the states of ks[0], ..., ks[M]
    b = np.zeros(rows)
    for j, dt in enumerate(dts_s):
        A1, A0, bj = _whitened_gravity_step_cached(float(dt), g, q_m2ps3)
        Ab[6 * j:6 * j + 6, 6 * j:6 * j + 6] = A0
        Ab[6 * j:6 * j + 6, 6 * j + 6:6 * j + 12] = A1
        b[6 * j:6 * j + 6] = bj
    terms = []
    for i in range(M, -1, -1):                          # the later states are the frontals
        terms.append((P(ks[i]), Ab[:, 6 * i:6 * i + 3]))
        terms.append((V(ks[i]), Ab[:, 6 * i + 3:6 * i + 6]))
    conditional = gtsam.GaussianConditional(terms, 2 * M, b, gtsam.noiseModel.Unit.Create(rows))
    return gtsam.LinearContainerFactor(gtsam.JacobianFactor(conditional), _zero_point(tuple(P(k) for k in ks),
                                                                                      tuple(V(k) for k in ks)))


@functools.lru_cache(maxsize=256)
def _whitened_gravity_step_cached(dt_s: float, g: float,
                                  q_m2ps3: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    return whitened_gravity_step(dt_s, g, q_m2ps3)


def read_parameters(x0: FloatArray, values: gtsam.Values, keys: list[int], first: int, layout: ParamLayout) -> None:
    """Write the estimated parameters (k, then omega) of a dynamics factor into the augmented
    state x0; their keys follow the state keys, from `keys[first]`."""
    j = first
    if layout.drag:
        x0[layout.k_index] = values.atDouble(keys[j])
        j += 1
    if layout.spin:
        x0[layout.spin_slice] = values.atVector(keys[j])


def put_parameter_jacobians(jacobians: list, Phi6: FloatArray, first: int, layout: ParamLayout) -> None:
    """The parameters' Jacobians of e = x1 - f(x0): -Phi[:6, k] and -Phi[:6, omega], from `first`."""
    j = first
    if layout.drag:
        jacobians[j] = -Phi6[:, layout.k_index:layout.k_index + 1]
        j += 1
    if layout.spin:
        jacobians[j] = -Phi6[:, layout.spin_slice]


def nonlinear_error_function(model: BallisticModel, dt_s: float, layout: ParamLayout) -> Callable:
    """The residual of the drag / spin `CustomFactor` over (P(k), V(k), P(k+1), V(k+1)[, K(0)][, W(0)]).

    ``e = [P(k+1); V(k+1)] - f([P(k); V(k); k; omega])`` (6,) [m, m/s]; Jacobians
    ``-Phi[:, :3], -Phi[:, 3:6], [I; 0], [0; I], -Phi[:, params]``. gtsam whitens e.
    """
    top = np.vstack([_I3, np.zeros((3, 3))])
    bottom = np.vstack([np.zeros((3, 3)), _I3])

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> FloatArray:
        keys = this.keys()
        x0 = np.empty(layout.dim)
        x0[:3] = values.atPoint3(keys[0])
        x0[3:6] = values.atVector(keys[1])
        read_parameters(x0, values, keys, 4, layout)
        x1 = np.concatenate([values.atPoint3(keys[2]), values.atVector(keys[3])])
        if jacobians is None:
            return x1 - model.propagate_state(x0, dt_s, layout)[:6]
        pred, Phi = model.propagate_state_jacobian(x0, dt_s, layout)
        Phi = Phi[:6]
        jacobians[0] = -Phi[:, 0:3]
        jacobians[1] = -Phi[:, 3:6]
        jacobians[2] = top
        jacobians[3] = bottom
        put_parameter_jacobians(jacobians, Phi, 4, layout)
        return x1 - pred[:6]

    return error


def dynamics_factors(k0: int, k1: int, dt_s: float, model: BallisticModel, layout: ParamLayout,
                     q_m2ps3: float) -> list:
    """The dynamics factors of one step k0 -> k1: native for gravity only, else one CustomFactor."""
    if model.is_linear and layout.dim == 6:
        return gravity_dynamics_factors(k0, k1, dt_s, model.g, q_m2ps3)
    noise = gtsam.noiseModel.Gaussian.Covariance(process_noise(dt_s, q_m2ps3))
    keys = [P(k0), V(k0), P(k1), V(k1)] + ([K(0)] if layout.drag else []) + ([W(0)] if layout.spin else [])
    return [gtsam.CustomFactor(noise, keys, nonlinear_error_function(model, dt_s, layout))]


CHUNK_STEPS = 16   # steps per vectorised dynamics factor in batch graphs
SPIN_FLOOR_RAD2PS3 = 1e-6   # [rad^2/s^3] white noise of a spin held per frame (module docstring)


def spin_state_noise(dt_s: float, q_m2ps3: float) -> FloatArray:
    """The (9, 9) covariance of one step's [p, v, omega] residual when the spin is held per frame."""
    Q = np.zeros((9, 9))
    Q[:6, :6] = process_noise(dt_s, q_m2ps3)
    Q[6:, 6:] = SPIN_FLOOR_RAD2PS3 * abs(dt_s) * _I3
    return Q


def chunked_spin_dynamics_factor(k0: int, dts_s: FloatArray, model: BallisticModel, layout: ParamLayout,
                                 q_m2ps3: float) -> gtsam.CustomFactor:
    """`chunked_dynamics_factor` with the spin held per frame (module docstring): one CustomFactor
    over (P(j), V(j), W(j)) of frames k0..k0 + M and K(0), residuals whitened and stacked (9M,)."""
    dts = np.asarray(dts_s, dtype=np.float64)
    M = dts.shape[0]
    L_inv = np.array([np.linalg.inv(np.linalg.cholesky(spin_state_noise(dt, q_m2ps3))) for dt in dts])  # (M, 9, 9)
    keys = [key for j in range(M + 1) for key in (P(k0 + j), V(k0 + j), W(k0 + j))]
    keys += [K(0)] if layout.drag else []
    k_idx, w_sl, dim = layout.k_index, layout.spin_slice, layout.dim
    sel = np.r_[0:6, np.arange(dim)[w_sl]]                   # the [p, v, omega] rows of the augmented state
    n_state_keys = 3 * (M + 1)
    steps = np.arange(M)
    memo: list = []

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> FloatArray:
        X = np.empty((M + 1, 9))
        for j in range(M + 1):
            X[j, :3] = values.atPoint3(keys[3 * j])
            X[j, 3:6] = values.atVector(keys[3 * j + 1])
            X[j, 6:] = values.atVector(keys[3 * j + 2])
        x0 = np.empty((M, dim))
        x0[:, :6] = X[:-1, :6]
        x0[:, w_sl] = X[:-1, 6:]
        if layout.drag:
            x0[:, k_idx] = values.atDouble(keys[n_state_keys])
        key = x0.tobytes() + X[-1].tobytes()
        if memo and memo[0] == key:
            e, Phi = memo[1], memo[2]
        else:
            pred, Phi = model.propagate_state_jacobian_batch(x0, dts, layout)
            e = np.einsum("mij,mj->mi", L_inv, X[1:] - pred[:, sel]).reshape(-1)
            memo[:] = [key, e, Phi]
        if jacobians is not None:
            LPhi = L_inv @ Phi[:, sel, :]                    # (M, 9, dim)
            # blocks[j, b, m]: the rows of step m in d e / d (P, V, W)(j) (b = 0, 1, 2)
            blocks = np.zeros((M + 1, 3, M, 9, 3))
            blocks[steps + 1, :, steps] = L_inv.reshape(M, 9, 3, 3).transpose(0, 2, 1, 3)   # frame j ends step j-1
            blocks[steps, :, steps] = 0.0 - LPhi[:, :, sel].reshape(M, 9, 3, 3).transpose(0, 2, 1, 3)  # j starts j
            for j in range(M + 1):
                for b in range(3):
                    jacobians[3 * j + b] = blocks[j, b].reshape(9 * M, 3)
            if layout.drag:
                jacobians[n_state_keys] = -LPhi[:, :, k_idx].reshape(9 * M, 1)
        return e

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(9 * M), keys, error)


def spin_per_frame(model: BallisticModel, layout: ParamLayout) -> bool:
    """Whether a graph holds the estimated spin per frame: through a bounce (module docstring)."""
    return model.table is not None and layout.spin


def chunked_dynamics_factor(k0: int, dts_s: FloatArray, model: BallisticModel, layout: ParamLayout,
                            q_m2ps3: float) -> gtsam.CustomFactor:
    """One CustomFactor for the M = len(dts_s) consecutive steps k0 -> k0 + M (drag / spin models).

    The same residuals as M `dynamics_factors`, ``e_j = [P(j+1); V(j+1)] - f(P(j), V(j); k, omega)``,
    whitened by the inverse Cholesky factor of each Q_j and stacked (6M,), with one
    vectorised RK4 pass (`BallisticModel.propagate_state_jacobian_batch`) per
    linearisation: each Python factor call costs about as much as one step's, so
    a batch graph of N steps makes N / M calls instead of N. The exact problem
    is unchanged (a block-diagonal noise, whitened here, is what M factors add up to).
    """
    dts = np.asarray(dts_s, dtype=np.float64)
    M = dts.shape[0]
    L_inv = np.array([np.linalg.inv(np.linalg.cholesky(process_noise(dt, q_m2ps3))) for dt in dts])   # (M, 6, 6)
    keys = [key for j in range(M + 1) for key in (P(k0 + j), V(k0 + j))]
    keys += ([K(0)] if layout.drag else []) + ([W(0)] if layout.spin else [])
    k_idx, w_sl, dim = layout.k_index, layout.spin_slice, layout.dim
    n_state_keys = 2 * (M + 1)
    top = np.vstack([_I3, np.zeros((3, 3))])
    bottom = np.vstack([np.zeros((3, 3)), _I3])
    Lt, Lb = L_inv @ top, L_inv @ bottom                    # (M, 6, 3): whitened d e_j / d P(j+1), V(j+1)
    steps = np.arange(M)
    # The last evaluation (the RK4 pass computes the Jacobian anyway): Gauss-Newton asks for the
    # error at new values and then linearises there, which then costs no second pass.
    memo: list = []

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> FloatArray:
        X = np.empty((M + 1, 6))
        for j in range(M + 1):
            X[j, :3] = values.atPoint3(keys[2 * j])
            X[j, 3:] = values.atVector(keys[2 * j + 1])
        x0 = np.empty((M, dim))
        x0[:, :6] = X[:-1]
        i = n_state_keys
        if layout.drag:
            x0[:, k_idx] = values.atDouble(keys[i])
            i += 1
        if layout.spin:
            x0[:, w_sl] = values.atVector(keys[i])
        key = x0.tobytes() + X[-1].tobytes()
        if memo and memo[0] == key:                          # the same values again (error, then linearize)
            e, Phi = memo[1], memo[2]
        else:
            pred, Phi = model.propagate_state_jacobian_batch(x0, dts, layout)
            e = np.einsum("mij,mj->mi", L_inv, X[1:] - pred[:, :6]).reshape(-1)
            memo[:] = [key, e, Phi]
        if jacobians is not None:
            LPhi = L_inv @ Phi[:, :6, :]                     # (M, 6, dim): whitened d f_j / d x_aug(j)
            # blocks[j, b, m]: the rows of step m in d e / d (P, V)(j) (b = 0, 1)
            blocks = np.zeros((M + 1, 2, M, 6, 3))
            blocks[steps + 1, 0, steps] = Lt                 # x(j) is the 'next' state of step j-1
            blocks[steps + 1, 1, steps] = Lb
            blocks[steps, :, steps] = -LPhi[:, :, 0:6].reshape(M, 6, 2, 3).transpose(0, 2, 1, 3)   # x(j) starts j
            for j in range(M + 1):
                jacobians[2 * j] = blocks[j, 0].reshape(6 * M, 3)
                jacobians[2 * j + 1] = blocks[j, 1].reshape(6 * M, 3)
            i = n_state_keys
            if layout.drag:
                jacobians[i] = -LPhi[:, :, k_idx].reshape(6 * M, 1)
                i += 1
            if layout.spin:
                jacobians[i] = -LPhi[:, :, w_sl].reshape(6 * M, 3)
        return e

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(6 * M), keys, error)


def batch_dynamics_factors(dts_s: FloatArray, model: BallisticModel, layout: ParamLayout, q_m2ps3: float,
                           chunk: int | None = None) -> list:
    """The dynamics of a whole batch graph over frames 0..N (N = len(dts_s) steps)."""
    if spin_per_frame(model, layout):
        chunk = CHUNK_STEPS if chunk is None else chunk
        return [chunked_spin_dynamics_factor(k, dts_s[k:k + chunk], model, layout, q_m2ps3)
                for k in range(0, len(dts_s), chunk)]
    if model.is_linear and layout.dim == 6:
        m = GRAVITY_CHUNK_STEPS if chunk is None else chunk
        return [gravity_chunk_factor(list(range(k, min(k + m, len(dts_s)) + 1)), dts_s[k:k + m], model.g, q_m2ps3)
                for k in range(0, len(dts_s), m)]
    chunk = CHUNK_STEPS if chunk is None else chunk
    return [chunked_dynamics_factor(k, dts_s[k:k + chunk], model, layout, q_m2ps3)
            for k in range(0, len(dts_s), chunk)]


def parameter_priors(layout: ParamLayout, prior: ParamPrior | None) -> list:
    """Priors on K(0) and W(0) for the estimated parameters."""
    prior = prior or DEFAULT_PRIOR
    if prior.joint_cov is not None:
        return [_joint_parameter_prior(layout, prior)]
    out = []
    if layout.drag:
        out.append(gtsam.PriorFactorDouble(K(0), prior.drag_mean_per_m,
                                           gtsam.noiseModel.Isotropic.Sigma(1, prior.drag_std_per_m)))
    if layout.spin:
        out.append(gtsam.PriorFactorVector(W(0), np.array(prior.spin_mean_radps),
                                           gtsam.noiseModel.Isotropic.Sigma(3, prior.spin_std_radps)))
    return out


def _joint_parameter_prior(layout: ParamLayout, prior: ParamPrior) -> gtsam.NonlinearFactor:
    """The correlated Gaussian prior of the estimated (k, omega) as one factor on K(0) and/or W(0).

    Written as a Python factor: GTSAM's prior factors take one key, and this one runs once
    per linearisation of the graph, not per frame."""
    mean, cov = prior.mean(layout), prior.cov(layout)
    keys = ([K(0)] if layout.drag else []) + ([W(0)] if layout.spin else [])
    jac = {K(0): np.eye(mean.size)[:, :1], W(0): np.eye(mean.size)[:, -3:]}

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> FloatArray:
        parts = ([np.array([values.atDouble(K(0))])] if layout.drag else []) + \
            ([np.asarray(values.atVector(W(0)))] if layout.spin else [])
        x = np.concatenate(parts)
        if jacobians is not None:
            for i, key in enumerate(keys):
                jacobians[i] = jac[key]
        return x - mean

    return gtsam.CustomFactor(gtsam.noiseModel.Gaussian.Covariance(cov), keys, error)


def insert_parameters(values: gtsam.Values, x_aug: FloatArray, layout: ParamLayout) -> None:
    if layout.drag:
        values.insert(K(0), float(x_aug[layout.k_index]))
    if layout.spin:
        values.insert(W(0), np.array(x_aug[layout.spin_slice]))


def insert_state(values: gtsam.Values, k: int, x: FloatArray) -> None:
    values.insertPoint3(P(k), np.asarray(x[:3], dtype=np.float64))
    values.insert(V(k), np.asarray(x[3:6], dtype=np.float64))


def read_state(values_or_solver: object, k: int, layout: ParamLayout, per_frame: bool = False) -> FloatArray:
    """[p, v, (k), (omega)] of frame k from gtsam Values or an incremental solver (`per_frame`:
    the spin of frame k, W(k))."""
    w_key = W(k) if per_frame else W(0)
    if isinstance(values_or_solver, gtsam.Values):
        v = values_or_solver
        parts = [v.atPoint3(P(k)), v.atVector(V(k))]
        if layout.drag:
            parts.append([v.atDouble(K(0))])
        if layout.spin:
            parts.append(v.atVector(w_key))
    else:
        s = values_or_solver
        parts = [s.calculateEstimatePoint3(P(k)), s.calculateEstimateVector(V(k))]
        if layout.drag:
            parts.append([s.calculateEstimateDouble(K(0))])
        if layout.spin:
            parts.append(s.calculateEstimateVector(w_key))
    return np.concatenate([np.asarray(p, dtype=np.float64) for p in parts])


def covariance_keys(k: int, layout: ParamLayout, per_frame: bool = False) -> list[int]:
    """Keys of the augmented state of frame k, in the order [p, v, (k), (omega)] (`per_frame`: W(k))."""
    return [P(k), V(k)] + ([K(0)] if layout.drag else []) + ([W(k) if per_frame else W(0)] if layout.spin else [])


_D_CHR = gtsam.Symbol(gtsam.symbol_shorthand.D(0)).chr()


def key_dim(key: int) -> int:
    """The dimension of a batch graph's variable: 1 for the drag K(0) and a clock offset D(c), else 3."""
    return 1 if key == K(0) or gtsam.Symbol(key).chr() == _D_CHR else 3


def state_block(m_at: Callable[[int, int], FloatArray], keys: list[int]) -> FloatArray:
    """Assemble a joint covariance from blocks m_at(key_i, key_j) in the order of `keys`."""
    return np.block([[np.atleast_2d(m_at(a, b)) for b in keys] for a in keys])


def joint_marginal_covariance(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, keys: list[int]) -> FloatArray:
    """Joint marginal covariance of `keys` (blocks in that order) at `values`, by QR elimination.

    ``gtsam.Marginals`` factorises by Cholesky (its Factorization argument is not
    wrapped in Python) and reports the near-hard dynamics of the q floor as an
    "indeterminate linear system"; the QR elimination of the linearised graph
    onto `keys` (``marginalMultifrontalBayesNet(..., EliminateQR)``) is stable.
    """
    ordering = gtsam.Ordering(keys)
    bn = graph.linearize(values).marginalMultifrontalBayesNet(ordering, gtsam.EliminateQR)
    dims = {key: key_dim(key) for key in keys}
    frontals: list[int] = []
    for i in range(bn.size()):
        conditional = bn.at(i)
        n_rows, taken = conditional.R().shape[0], 0
        for key in conditional.keys():          # frontal keys come first
            if taken >= n_rows:
                break
            frontals.append(key)
            taken += dims[key]
    R, _ = bn.matrix()
    offsets = np.cumsum([0] + [dims[key] for key in frontals])
    perm = np.concatenate([np.arange(offsets[frontals.index(key)], offsets[frontals.index(key) + 1]) for key in keys])
    R_inv = np.linalg.inv(R)
    cov = R_inv @ R_inv.T
    return cov[np.ix_(perm, perm)]


def whitened_gravity_step(dt_s: float, g: float, q_m2ps3: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(A1, A0, b) of the whitened gravity step X(k+1) = F X(k) + u + w, w ~ N(0, Q(dt)):
    ``A1 X(k+1) + A0 X(k) - b ~ N(0, I6)``.

    The rows are the block LDL^T whitening of the module docstring: (r_p - dt/2 r_v) / sigma_p
    (the trapezoid rule, g cancels) and r_v / sigma_v, exact for constant gravity.
    """
    sp = math.sqrt(q_m2ps3 * dt_s**3 / 12.0)
    sv = math.sqrt(q_m2ps3 * dt_s)
    A1 = np.zeros((6, 6))
    A0 = np.zeros((6, 6))
    h = 0.5 * dt_s / sp
    for i in range(3):
        A1[i, i], A1[i, 3 + i], A1[3 + i, 3 + i] = 1.0 / sp, -h, 1.0 / sv
        A0[i, i], A0[i, 3 + i], A0[3 + i, 3 + i] = -1.0 / sp, -h, -1.0 / sv
    b = np.zeros(6)
    b[5] = -g * dt_s / sv                       # V(k+1) - V(k) = -g dt e_z (eq. 4.8, Lund 2002)
    return A1, A0, b
