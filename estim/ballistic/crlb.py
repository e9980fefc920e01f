"""The Cramér-Rao lower bound on the crossing (`crlb_crossing`) and on the ball's positions over a
track (`crlb_track`), from any sensor's measurements through the model, with or without a bounce.

With the state x0 (and, optionally, the drag constant k and the spin omega) as
the unknown parameters theta, every measured row is
``z = h(x(t_k; theta)) + noise``, noise ~ N(0, R_k). The Fisher information is

    I(theta) = sum_k H_k^T R_k^-1 H_k,    H_k = dh/dp (p_k) . dp_k/dtheta,

with dh/dp from the sensor model (`PixelModel`: the cameras' projection
Jacobians; `PointModel`: the identity) and dp_k/dtheta from the model's exact
(RK4-differentiated) propagation. Any unbiased estimator of theta has
covariance >= I^-1; the crossing is a smooth function of theta, so its bound is
``J I^-1 J^T`` with J the crossing Jacobian (the delta method of `crossing.py`).
With `prior`, the prior's information on the estimated parameters is added
(the Bayesian Cramér-Rao bound of an estimator that uses that prior).

With a `table` the model bounces on it, and dp_k/dtheta is taken through each bounce (the
saltation matrix of `motion.events`): the bound of an estimator that knows the table and its
bounce model. It covers one camera: gravity and the table together fix the depth a single
view lacks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estim.ballistic.crossing import MAX_HORIZON_S, Crossing, crossing_of_state
from estim.ballistic.models import DEFAULT_G, BallisticModel, ParamLayout
from estim.ballistic.motion.table import Table
from estim.ballistic.priors import ParamPrior
from estim.ballistic.sensors import PixelModel, SensorModel, as_sensor
from estim.ballistic.sensors.base import Frame
from estim.errors import GeometryError, InvalidInputError
from estim.geometry.plane import Plane
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float, as_float_array


def fisher_information(
    sensor: SensorModel,
    t_s: FloatArray,
    state_true: FloatArray,
    model: BallisticModel,
    layout: ParamLayout,
    *,
    t_state_s: float,
    detected: FloatArray,
    cov_world: FloatArray | None = None,
    time_offsets: bool = False,
) -> FloatArray:
    """I(theta), (d, d), for the measured rows of each frame: d = layout.dim, plus one clock
    offset per camera after the first with `time_offsets` (a `PixelModel`'s camera c measured
    at t + delta_c: its rows' derivative by delta_c is dh_c/dp v(t))."""
    n_groups = len(sensor.groups)
    n_offsets = n_groups - 1 if time_offsets else 0
    info = np.zeros((layout.dim + n_offsets, layout.dim + n_offsets))
    for k, t in enumerate(t_s):
        mask = np.zeros(sensor.dim, bool)
        for g, group in enumerate(sensor.groups):
            mask[group] = detected[k] if n_groups == 1 else detected[k, g]
        if not mask.any():
            continue
        x_k, Phi = model.propagate_state_jacobian(state_true, float(t - t_state_s), layout)
        J = sensor.jacobian(x_k[:3])[mask]
        if not np.isfinite(J).all():
            raise GeometryError(f"the true ball is behind a camera at t = {t:.3f} s; mark that frame as not detected")
        H = J @ Phi[:3]
        if n_offsets:
            H_d = np.zeros((sensor.dim, n_offsets))
            for c in range(1, n_groups):
                H_d[sensor.groups[c], c - 1] = sensor.jacobian(x_k[:3])[sensor.groups[c]] @ x_k[3:6]
            H = np.hstack([H, H_d[mask]])
        frame = Frame(float(t), np.zeros(3), None if cov_world is None else cov_world[k])
        R = sensor.noise_cov(frame, mask)
        info += H.T @ np.linalg.solve(R, H)
    return info


@dataclass(frozen=True, eq=False)
class TrackBound:
    """The Cramér-Rao bound on the ball's positions at a track's frames.

    Attributes
    ----------
    t_s : (N,) frame times [s]
    p_world : (N, 3) the true positions [m]
    cov_p : (N, 3, 3) the bound on their covariance [m^2]
    """

    t_s: FloatArray
    p_world: FloatArray
    cov_p: FloatArray

    @property
    def rmse_m(self) -> float:
        """The bound on the 3-D position RMSE over the frames [m]: sqrt(mean trace cov_p)."""
        return float(np.sqrt(np.mean(np.trace(self.cov_p, axis1=1, axis2=2))))

    @property
    def sigma_m(self) -> FloatArray:
        """(N,) sqrt(trace cov_p) per frame [m]: the bound on each frame's 3-D error."""
        return np.sqrt(np.trace(self.cov_p, axis1=1, axis2=2))


def _bound(sensor: object, t_s: ArrayLike, state_true: ArrayLike, sigma_px: float | None, g: float,
           drag_k_per_m: float, estimate_drag: object, spin_radps: ArrayLike | None, magnus_k: float,
           estimate_spin: object, detected: ArrayLike | None, cov_world: ArrayLike | None,
           t_state_s: float | None, prior: ParamPrior | None, table: object,
           estimate_time_offsets: object = False, time_offset_sd_s: object = None):
    """The checked arguments and the inverse Fisher information of `crlb_crossing` / `crlb_track`:
    (times, model, layout, the true augmented state, its bound, t_state_s, the bound on the clock
    offsets (n, n) or None)."""
    s = as_sensor(sensor, sigma_px)
    t = as_float_array(t_s, "t_s", (None,))
    x0 = as_float_array(state_true, "state_true", (6,))
    for name, flag in (("estimate_drag", estimate_drag), ("estimate_spin", estimate_spin),
                       ("estimate_time_offsets", estimate_time_offsets)):
        if not isinstance(flag, (bool, np.bool_)):
            raise InvalidInputError(f"{name} must be True or False, got {flag!r}")
    if table is not None and not isinstance(table, Table):
        raise InvalidInputError(f"table must be an estim.Table or None, got {type(table).__name__}")
    model = BallisticModel(g, drag_k_per_m, magnus_k=magnus_k,
                           spin_radps=(0.0, 0.0, 0.0) if spin_radps is None else spin_radps, table=table)
    layout = ParamLayout(bool(estimate_drag), bool(estimate_spin))
    if t.size == 0:
        raise InvalidInputError("t_s is empty: a bound needs the frames' times [s]")
    if not (np.diff(t) > 0).all():
        raise InvalidInputError("t_s must increase strictly (frame times in order) [s]")
    shape = (t.shape[0], len(s.groups)) if len(s.groups) > 1 else (t.shape[0],)
    mask = np.ones(shape, bool) if detected is None else _detected(detected, shape)
    covs = None if cov_world is None else as_float_array(cov_world, "cov_world", (t.shape[0], 3, 3))
    if isinstance(t_state_s, np.ndarray) and t_state_s.ndim > 0:
        raise InvalidInputError(f"t_state_s must be one time [s], got an array of shape {t_state_s.shape}")
    t0 = float(t[0]) if t_state_s is None else as_float(t_state_s, "t_state_s [s]")
    with np.errstate(over="ignore"):
        far = float(np.abs(t - t0).max())
    if not far <= MAX_HORIZON_S:
        raise InvalidInputError(f"t_s reaches {far:g} s from the true state's time t_state_s = {t0:g} s; a bound "
                                f"propagates it at most {MAX_HORIZON_S:g} s (a ball flight lasts seconds: are the "
                                "times in seconds, not milliseconds?)")
    x_aug = model.full_state(x0, ParamLayout())[layout.full_index]
    n_offsets = 0
    if estimate_time_offsets:
        if not isinstance(s, PixelModel) or s.n_cameras < 2:
            raise InvalidInputError("estimate_time_offsets needs a rig of two cameras or more (the first is the "
                                    "reference clock)")
        n_offsets = s.n_cameras - 1
    info = fisher_information(s, t, x_aug, model, layout, t_state_s=t0, detected=mask, cov_world=covs,
                              time_offsets=bool(estimate_time_offsets))
    dim = layout.dim
    if prior is not None:
        if not isinstance(prior, ParamPrior):
            raise InvalidInputError(f"prior must be an estim.ballistic.ParamPrior, got {type(prior).__name__}")
        C0 = prior.cov(layout)
        if C0.size:
            info[6:dim, 6:dim] += np.linalg.inv(C0)
    if n_offsets and time_offset_sd_s is not None:
        from estim.ballistic.clock import check_time_offset_sd

        info[dim:, dim:] += np.eye(n_offsets) / check_time_offset_sd(time_offset_sd_s) ** 2
    # Rank on the diagonally scaled information: positions (~1e7 per m^2) and spin (~1e-3 per
    # (rad/s)^2) differ by ten orders of magnitude, which an absolute tolerance calls singular.
    d = np.sqrt(np.clip(np.diag(info), 0.0, None))
    try:
        singular = not (np.isfinite(info).all() and (d > 0).all()) or \
            np.linalg.matrix_rank(info / np.outer(d, d), tol=1e-9) < info.shape[0]
    except np.linalg.LinAlgError:
        singular = True
    if singular:
        raise GeometryError(f"the {int(mask.sum())} observation(s) do not determine the state: "
                            "the Fisher information is singular (too few frames?)")
    cov = np.linalg.inv(info)
    cov = 0.5 * (cov + cov.T)
    cov_offsets = None
    if n_offsets:
        cov_offsets = np.zeros((n_offsets + 1,) * 2)
        cov_offsets[1:, 1:] = cov[dim:, dim:]
    return t, model, layout, x_aug, cov[:dim, :dim], t0, cov_offsets


def _detected(detected: ArrayLike, shape: tuple[int, ...]) -> np.ndarray:
    """`detected` as a boolean array of `shape`: True where an observation (camera) saw the ball.
    Numbers and text are not booleans (1, "yes" are refused, as by `as_bool`)."""
    try:
        mask = np.asarray(detected)
    except (TypeError, ValueError):           # ragged nested lists
        raise InvalidInputError(f"detected must be a boolean array of shape {shape}, got "
                                f"{type(detected).__name__}") from None
    if mask.dtype.kind != "b":
        raise InvalidInputError(f"detected must be booleans (True where a camera saw the ball) of shape {shape}, "
                                f"got {mask.dtype} values")
    if mask.shape != shape:
        raise InvalidInputError(f"detected must have shape {shape}, got {mask.shape}")
    return mask


def crlb_crossing(
    sensor: object,
    t_s: ArrayLike,
    state_true: ArrayLike,
    sigma_px: float | None,
    plane: Plane,
    g: float = DEFAULT_G,
    *,
    drag_k_per_m: float = 0.0,
    estimate_drag: bool = False,
    spin_radps: ArrayLike | None = None,
    magnus_k: float = 0.0,
    estimate_spin: bool = False,
    detected: ArrayLike | None = None,
    cov_world: ArrayLike | None = None,
    t_state_s: float | None = None,
    prior: ParamPrior | None = None,
    table: Table | None = None,
    estimate_time_offsets: bool = False,
    time_offset_sd_s: float | None = None,
) -> Crossing:
    """Lower bound on the covariance of the predicted crossing (point and time).

    Parameters
    ----------
    sensor : Rig, StereoRig, PixelModel, PointModel or any `SensorModel`
    t_s : array, shape (N,)
        Frame times [s] of the measurements the estimator sees, increasing, each within
        `crossing.MAX_HORIZON_S` of `t_state_s` (times in milliseconds are refused).
    state_true : array, shape (6,)
        True [p_world, v_world] at `t_state_s` [s] (default ``t_s[0]``).
    sigma_px : float or None
        Pixel noise standard deviation [px] for a rig (None for a sensor model).
    plane : Plane
    g : float
        Gravity [m/s^2].
    drag_k_per_m, spin_radps, magnus_k : motion model
        True drag constant [1/m], spin [rad/s] (at `t_state_s`) and the ball's Magnus constant.
    estimate_drag, estimate_spin : bool
        Count k / omega as unknown too (the bound of estimators that estimate them).
    detected : array of bool, shape (N, n_groups), or (N,) for a sensor of one group, optional
        Which observation (camera) saw the ball in which frame (dropouts carry no information);
        booleans only (0/1 or text are refused).
    cov_world : array, shape (N, 3, 3), optional
        Per-frame point covariances (`PointModel`).
    prior : ParamPrior, optional
        Add the information of the estimated parameters' prior (the Bayesian
        bound of an estimator that uses that prior). Without it the bound is the
        data's alone, which for spin over a short flight is often singular: the
        component of omega along v does not act on the ball.
    table : estim.Table, optional
        The ball bounces on it (module docstring); the crossing is the first after the first frame.
    estimate_time_offsets : bool
        Count one clock offset per camera after the first as unknown too (cameras without a
        shared clock, `estim.ballistic.clock`): `t_s` are then the true (reference-clock) times
        of the frames, and each frame's cameras are those `detected` marks.
    time_offset_sd_s : float, optional
        The offsets' prior standard deviation [s] (its information is added).

    Returns
    -------
    Crossing
        The true crossing, with ``cov_p`` / ``var_t_s`` / ``cov_pt`` the
        Cramér-Rao bound.
    """
    if not isinstance(plane, Plane):
        raise InvalidInputError(f"plane must be an estim.Plane, got {type(plane).__name__}")
    t, model, _, x_aug, cov, t0, _ = _bound(sensor, t_s, state_true, sigma_px, g, drag_k_per_m, estimate_drag,
                                            spin_radps, magnus_k, estimate_spin, detected, cov_world, t_state_s,
                                            prior, table, estimate_time_offsets, time_offset_sd_s)
    return crossing_of_state(model, t0, x_aug, cov, plane, after_t_s=float(t[0]))


def crlb_track(
    sensor: object,
    t_s: ArrayLike,
    state_true: ArrayLike,
    sigma_px: float | None,
    g: float = DEFAULT_G,
    *,
    drag_k_per_m: float = 0.0,
    estimate_drag: bool = False,
    spin_radps: ArrayLike | None = None,
    magnus_k: float = 0.0,
    estimate_spin: bool = False,
    detected: ArrayLike | None = None,
    cov_world: ArrayLike | None = None,
    t_state_s: float | None = None,
    prior: ParamPrior | None = None,
    table: Table | None = None,
) -> TrackBound:
    """Lower bound on the covariance of the ball's 3-D position at every frame of a track,
    for an estimator that uses all of its frames (a smoother); arguments as `crlb_crossing`.

    ``crlb_track(...).rmse_m`` bounds the 3-D position RMSE over the flight.
    """
    t, model, layout, x_aug, cov, t0, _ = _bound(sensor, t_s, state_true, sigma_px, g, drag_k_per_m,
                                                 estimate_drag, spin_radps, magnus_k, estimate_spin, detected,
                                                 cov_world, t_state_s, prior, table)
    p = np.empty((t.shape[0], 3))
    c = np.empty((t.shape[0], 3, 3))
    for k, tk in enumerate(t):
        x_k, Phi = model.propagate_state_jacobian(x_aug, float(tk - t0), layout)
        p[k] = x_k[:3]
        c[k] = Phi[:3] @ cov @ Phi[:3].T
    return TrackBound(t, p, c)


def crlb_time_offsets(
    sensor: object,
    t_s: ArrayLike,
    state_true: ArrayLike,
    sigma_px: float | None,
    g: float = DEFAULT_G,
    *,
    drag_k_per_m: float = 0.0,
    estimate_drag: bool = False,
    spin_radps: ArrayLike | None = None,
    magnus_k: float = 0.0,
    estimate_spin: bool = False,
    detected: ArrayLike | None = None,
    t_state_s: float | None = None,
    prior: ParamPrior | None = None,
    table: Table | None = None,
    time_offset_sd_s: float | None = None,
) -> FloatArray:
    """Lower bound (n, n) [s^2] on the covariance of the cameras' clock offsets (row and column 0,
    the reference camera's, are zero), for an estimator that estimates them with the flight;
    arguments as `crlb_crossing` with ``estimate_time_offsets=True``."""
    out = _bound(sensor, t_s, state_true, sigma_px, g, drag_k_per_m, estimate_drag, spin_radps, magnus_k,
                 estimate_spin, detected, None, t_state_s, prior, table, True, time_offset_sd_s)
    return out[-1]
