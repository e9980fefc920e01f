"""Predict where a real flight crosses a height after its first bounce, with a covariance.

From the first ``n_frames`` of a shot (or its first ``window_s`` seconds, `window`):

1. **MAP fit** of x = (p0, v0, k, omega) at the first frame under the training shots' priors
   (`FlightPriors`): minimise

       sum_i || (p(t_i; x) - z_i) / sigma_i ||^2 + || L^-1 (theta - mu_world) ||^2        (1)

   with p(t; x) the drag + Magnus flight (`estim.ballistic.motion`, eq. 1 there, with the
   ball's constants and the priors' gravity `config.g`), sigma_i the learned noise of
   frame i (along the noise axes, `FlightPriors.noise_axes`), and (mu, L L^T) the population
   prior of theta = (k, omega) rotated into the world by the shot's heading. Backends:
   ``"gtsam"`` (the library's GTSAM smoother, `estim.estimate_ballistic` over a `PointModel`
   with the prior as a `ParamPrior`, `joint_prior`), ``"lm"`` (the same objective for all
   shots at once, vectorised, used by the fast paths) and ``"ukf"`` (the library's filterpy
   unscented Kalman filter, under the same prior).
2. **Unscented propagation** of the estimate's Gaussian, joined with the bounce map's
   residual noise (`LinearBounce.cov_v_out`), through the flight, the bounce on the table
   plane and on to the rising crossing of ``z_cross_m`` (`rollout`); the point prediction
   is the rollout of the mean, the covariance that of the sigma points (Julier & Uhlmann
   2004, symmetric set, 2n points).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from estim.ballistic import ParamPrior, PointModel, estimate_ballistic
from estim.ballistic.motion import FULL_DIM, STATE_DIM
from estim.errors import InsufficientDataError, InvalidInputError
from estim.flights.ball import MAGNUS_K, propagate
from estim.flights.batch_lm import batch_lm
from estim.flights.events import CROSSING_Z_M
from estim.flights.priors import FlightPriors
from estim.flights.rollout import Rollout, rollout
from estim.tracks import PointTrack
from estim.typing import FloatArray
from estim.validation import as_bool, as_float, as_int, readonly_copy

BACKENDS = ("gtsam", "lm", "ukf")
N_X = FULL_DIM  # the estimated x = (p, v, k, omega)
DEFAULT_N_FRAMES = 20  # frames a prediction sees unless told (the table-tennis data's protocol)
MAX_FRAME_GAP_S = 1.0  # a larger gap between a shot's frames is not a ball flight in seconds
MAX_FLIGHT_SPAN_S = 60.0  # nor is a window longer than this


@dataclass(frozen=True, eq=False)
class CrossingPrediction:
    """A predicted crossing (times on the track's clock).

    Attributes
    ----------
    status : ``ok`` or ``no_predicted_crossing`` (the mean flight never rises through the height)
    t_s : float, time of the crossing [s];  var_t_s : its variance [s^2]
    p_world : (3,) crossing point [m];  cov_p : (3, 3) its covariance [m^2]
    t_bounce_s, p_bounce : the predicted first bounce [s], (3,) [m]
    t_ref_s : time [s] of the estimated state `x`;  x : (10,) (p, v, k, omega);  cov_x : (10, 10)
    backend : the MAP backend;  n_frames : frames used;  rollout : the sigma points' `Rollout`
        (member 0 is the mean, with the drawn path)
    """

    status: str
    t_s: float
    var_t_s: float
    p_world: FloatArray
    cov_p: FloatArray
    t_bounce_s: float
    p_bounce: FloatArray
    t_ref_s: float
    x: FloatArray
    cov_x: FloatArray
    backend: str
    n_frames: int
    rollout: Rollout


def window(track: PointTrack, n_frames: int | None = None, *,
           window_s: float | None = None) -> tuple[FloatArray, FloatArray]:
    """Times (n,) [s] and points (n, 3) [m] of the measured rows a prediction sees: those among the
    first `n_frames` rows (default `DEFAULT_N_FRAMES`), or those within `window_s` [s] of the
    track's first row, so that data at any rate sees the same stretch of flight.

    Raises
    ------
    InvalidInputError
        A bad argument, both or neither of `n_frames` and `window_s`, or times that are no flight in seconds
    InsufficientDataError
        Fewer than 4 measured points in the window
    """
    if not isinstance(track, PointTrack):
        raise InvalidInputError(f"track must be an estim.PointTrack, got {type(track).__name__}")
    if n_frames is not None and window_s is not None:
        raise InvalidInputError(f"give n_frames or window_s, not both (got {n_frames!r} and {window_s!r})")
    if window_s is not None:
        window_s = as_float(window_s, "window_s [s]", positive=True)
        head = track.head(max(int(np.sum(track.t_s - track.t_s[0] <= window_s + 1e-9)), 1))
        what = f"the first {window_s:g} s"
    else:
        n_frames = as_int(DEFAULT_N_FRAMES if n_frames is None else n_frames, "n_frames", min=4)
        head = track.head(n_frames)
        what = f"the first {n_frames} frames"
    check_time_scale(head.t_s)
    ok = head.detected
    if ok.sum() < 4:
        raise InsufficientDataError(f"{what} hold {int(ok.sum())} measured points; need >= 4")
    return head.t_s[ok], head.p_world[ok]


def check_time_scale(t_s: FloatArray, name: str = "track") -> None:
    """Refuse frame times that cannot be a ball flight in seconds: a gap between frames over
    `MAX_FRAME_GAP_S` or a span over `MAX_FLIGHT_SPAN_S` (times in milliseconds, most likely)."""
    t = np.asarray(t_s, dtype=np.float64)
    if t.shape[0] < 2:
        return
    gap, span = float(np.max(np.diff(t))), float(t[-1] - t[0])
    if gap > MAX_FRAME_GAP_S or span > MAX_FLIGHT_SPAN_S:
        raise InvalidInputError(
            f"{name}'s times are not a ball flight in seconds: frames up to {gap:g} s apart, {span:g} s in all "
            f"(at most {MAX_FRAME_GAP_S:g} s and {MAX_FLIGHT_SPAN_S:g} s); were they given in milliseconds? "
            f"t_s must be in seconds")


def initial_guess(t_rel: FloatArray, p: FloatArray, priors: FlightPriors) -> FloatArray:
    """(10,) start of the fit: p0, v0 of a quadratic through the window, theta at the prior mean."""
    t_rel, p = np.asarray(t_rel, dtype=np.float64), np.asarray(p, dtype=np.float64)
    if t_rel.shape[0] < 3 or not (np.isfinite(t_rel).all() and np.isfinite(p).all()) or np.ptp(t_rel) <= 0.0:
        raise InsufficientDataError(f"a window of {t_rel.shape[0]} frames (finite, at distinct times) fixes no "
                                    "quadratic start")
    c = np.polyfit(t_rel, p, 2)
    mean_w, _ = priors.theta_prior_world(c[1])
    return np.r_[c[2], c[1], mean_w]


def _map_residuals(x: FloatArray, t_rel: FloatArray, p: FloatArray, sigma: FloatArray, mean_w: FloatArray,
                   l_inv: FloatArray, g: float, axes: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
    """Whitened residuals of eq. (1) and their Jacobian for a batch: x (B, 10) -> (B, 3n + 4), (B, 3n + 4, 10);
    `sigma` along the noise axes `axes` (3, 3) (None: the world's)."""
    b = x.shape[0]
    s, phi = propagate(x[:, :STATE_DIM], x[:, STATE_DIM:], t_rel, sensitivities=True, max_step_s=0.0081, g=g)
    d, dj = s[..., :3] - p, phi[..., :3, :]
    if axes is not None:  # into the noise frame: R^T d
        d, dj = d @ axes, np.einsum("ji,btjk->btik", axes, dj)
    r_meas = (d / sigma).reshape(b, -1)
    j_meas = (dj / sigma[..., None]).reshape(b, -1, N_X)
    r_prior = np.einsum("bij,bj->bi", l_inv, x[:, STATE_DIM:] - mean_w)
    j_prior = np.zeros((b, 4, N_X))
    j_prior[:, :, STATE_DIM:] = l_inv
    return np.concatenate([r_meas, r_prior], 1), np.concatenate([j_meas, j_prior], 1)


def fit_map_lm(windows: Sequence[tuple[FloatArray, FloatArray]], priors: FlightPriors) -> tuple[FloatArray, FloatArray]:
    """Eq. (1) for many shots at once: windows of (t_rel (n,), p (n, 3)) of equal n.

    Returns x (B, 10) at each window's first frame and the Laplace covariances (B, 10, 10)
    (NaN for a member whose curvature is singular)."""
    t_rel = np.array([w[0] for w in windows])
    p = np.array([w[1] for w in windows])
    if t_rel.ndim != 2:
        raise InvalidInputError("fit_map_lm needs windows with the same number of measured frames")
    sigma = np.broadcast_to(priors.sigma_for(t_rel.shape[1]), p.shape)
    x0 = np.array([initial_guess(t, q, priors) for t, q in zip(t_rel, p, strict=True)])
    means, l_invs = [], []
    for x in x0:
        m, c = priors.theta_prior_world(x[3:6])
        means.append(m)
        l_invs.append(np.linalg.inv(np.linalg.cholesky(c)))
    mean_w, l_inv = np.array(means), np.array(l_invs)
    g = priors.config.g
    axes = priors.noise_axes()
    sol = batch_lm(lambda x: _map_residuals(x, t_rel, p, sigma, mean_w, l_inv, g, axes), x0, max_iterations=40)
    jtj = np.einsum("bmi,bmj->bij", sol.jacobian, sol.jacobian)
    return sol.x, _inverse(jtj)


def _inverse(a: FloatArray) -> FloatArray:
    """Inverses of (B, n, n) matrices; NaN for a singular member (never an exception for the batch)."""
    try:
        return np.linalg.inv(a)
    except np.linalg.LinAlgError:
        out = np.full(a.shape, np.nan)
        for i in range(a.shape[0]):
            try:
                out[i] = np.linalg.inv(a[i])
            except np.linalg.LinAlgError:
                pass
        return out


def fit_map_lm_grouped(windows: Sequence[tuple[FloatArray, FloatArray]],
                       priors: FlightPriors) -> tuple[FloatArray, FloatArray]:
    """`fit_map_lm` of windows of any lengths: one vectorised solve per length, results in the windows' order."""
    xs = np.full((len(windows), N_X), np.nan)
    covs = np.full((len(windows), N_X, N_X), np.nan)
    for size in sorted({w[0].shape[0] for w in windows}):
        idx = [j for j, w in enumerate(windows) if w[0].shape[0] == size]
        x, c = fit_map_lm([windows[j] for j in idx], priors)
        xs[idx], covs[idx] = x, c
    return xs, covs


def fit_map_gtsam(t_rel: FloatArray, p: FloatArray, priors: FlightPriors) -> tuple[FloatArray, FloatArray]:
    """Eq. (1) for one shot by the library's GTSAM backend: `estim.estimate_ballistic` over a
    `PointModel` (each frame with its learned noise), estimating drag and spin under the
    population prior (`joint_prior`, the full Gaussian); x (10,) and its covariance (10, 10) at
    the window's first frame (the smoothed state carried back through the model)."""
    x0 = initial_guess(t_rel, p, priors)
    sigma = priors.sigma_for(t_rel.shape[0])
    cov = priors.noise_cov(t_rel.shape[0])
    est = estimate_ballistic(PointModel(sigma_m=float(sigma.mean())), PointTrack(t_rel, p, cov), "gtsam_drag_spin",
                             prior=joint_prior(priors, x0[3:6]), magnus_k=MAGNUS_K, g=priors.config.g)
    return est.full_state_at(float(t_rel[0]))


def joint_prior(priors: FlightPriors, v0: FloatArray) -> ParamPrior:
    """The population prior of (k, omega) for a shot whose first velocity is `v0` (3,) [m/s], as
    the library's `ParamPrior`: the full Gaussian of `FlightPriors.theta_prior_world`."""
    mean_w, cov_w = priors.theta_prior_world(v0)
    return ParamPrior.gaussian(mean_w, cov_w)


def fit_ukf(t_s: FloatArray, p: FloatArray, priors: FlightPriors) -> tuple[float, FloatArray, FloatArray]:
    """The library's filterpy UKF (`estim.estimate_ballistic(..., "ukf_drag_spin")`) over the window's
    points, each with its frame's noise, under `joint_prior`; returns the time [s] of the
    last frame, the filtered (p, v, k, omega) (10,) there and its covariance (10, 10)."""
    x0 = initial_guess(t_s - t_s[0], p, priors)
    sigma = priors.sigma_for(t_s.shape[0])
    cov = priors.noise_cov(t_s.shape[0])
    est = estimate_ballistic(PointModel(sigma_m=float(sigma.mean())), PointTrack(t_s, p, cov), "ukf_drag_spin",
                             prior=joint_prior(priors, x0[3:6]), magnus_k=MAGNUS_K, g=priors.config.g)
    return float(est.t_s), np.r_[est.mean, est.drag_k_per_m, est.spin_radps], np.asarray(est.cov_full)


def sigma_points(x: FloatArray, cov_x: FloatArray, cov_bounce_v: FloatArray, cov_scale: float = 1.0) -> FloatArray:
    """The symmetric unscented set (1 + 2n, n) of (x, bounce-frame velocity noise), n = 13.

    Row 0 is the mean; rows 1..2n are mean +- columns of sqrt(n C), C the joint covariance
    (`cov_scale` times the estimate's covariance, and the bounce map's residual covariance);
    rows 1..10 and 14..23 move the estimate only, the others the bounce noise only."""
    n_aug = N_X + 3
    root = np.zeros((n_aug, n_aug))
    # the two blocks are independent: their square roots are the columns (estimate first)
    for sl, c in ((slice(0, N_X), cov_scale * 0.5 * (cov_x + cov_x.T)), (slice(N_X, n_aug), cov_bounce_v)):
        evals, evecs = np.linalg.eigh(c)
        root[sl, sl] = evecs * np.sqrt(np.clip(evals, 0.0, None) * n_aug)
    mean = np.r_[x, np.zeros(3)]
    return np.vstack([mean, mean + root.T, mean - root.T])


def propagate_crossings(t_ref_s: Sequence[float], xs: FloatArray, covs: FloatArray, priors: FlightPriors, *,
                        z_cross_m: float = CROSSING_Z_M, backend: str = "gtsam", n_frames: int = 0,
                        keep_path: bool = False) -> list[CrossingPrediction]:
    """Step 2 for B estimates at once: one rollout of all their sigma points.

    Parameters
    ----------
    t_ref_s : (B,) times [s] of the estimates;  xs : (B, 10);  covs : (B, 10, 10)
    """
    pts = np.concatenate([sigma_points(x, c, priors.bounce.cov_v_out, priors.cov_scale)
                          for x, c in zip(xs, covs, strict=True)])
    n_pts = 2 * (N_X + 3) + 1
    ro_all = rollout(pts[:, :STATE_DIM], pts[:, STATE_DIM:N_X], priors.table, priors.bounce, z_cross_m=z_cross_m,
                     k_out_per_m=np.full(pts.shape[0], priors.k_out_per_m), bounce_noise_v=pts[:, N_X:],
                     keep_path=keep_path, g=priors.config.g)
    out = []
    for i, t_ref in enumerate(t_ref_s):
        sl = slice(i * n_pts, (i + 1) * n_pts)
        ro = Rollout(*(None if v is None else v[sl] for v in (ro_all.t_bounce_s, ro_all.p_bounce, ro_all.v_in,
                                                               ro_all.v_out, ro_all.t_cross_s, ro_all.p_cross,
                                                               ro_all.v_cross)),
                     ro_all.path_t_s, None if ro_all.path is None else ro_all.path[sl])
        x, cov_x, t_ref = xs[i], covs[i], float(t_ref)
        if not np.isfinite(ro.t_cross_s[0]):
            nan3 = np.full(3, np.nan)
            out.append(CrossingPrediction("no_predicted_crossing", np.nan, np.nan, nan3, np.full((3, 3), np.nan),
                                          float(t_ref + ro.t_bounce_s[0]), ro.p_bounce[0], t_ref, readonly_copy(x),
                                          readonly_copy(cov_x), backend, n_frames, ro))
            continue
        ok = np.isfinite(ro.t_cross_s[1:])  # a sigma point that never crosses is left out
        y = np.c_[ro.p_cross[1:], ro.t_cross_s[1:]][ok]
        dev = y - y.mean(0)
        cov_y = dev.T @ dev / max(y.shape[0], 1)
        out.append(CrossingPrediction("ok", float(t_ref + ro.t_cross_s[0]), float(cov_y[3, 3]),
                                      readonly_copy(ro.p_cross[0]), readonly_copy(cov_y[:3, :3]),
                                      float(t_ref + ro.t_bounce_s[0]), readonly_copy(ro.p_bounce[0]), t_ref,
                                      readonly_copy(x), readonly_copy(cov_x), backend, n_frames, ro))
    return out


def predict_crossing(track: PointTrack, priors: FlightPriors, *, n_frames: int | None = None, backend: str = "gtsam",
                     z_cross_m: float = CROSSING_Z_M, keep_path: bool = False,
                     window_s: float | None = None) -> CrossingPrediction:
    """Predict the rising crossing of `z_cross_m` after the first bounce from the first `n_frames`
    (or the first `window_s` seconds).

    Parameters
    ----------
    track : PointTrack in the priors' frame (z up) [m], any clock [s]
    priors : FlightPriors learned on other shots
    n_frames : frames (rows) of the track the prediction may see (default `DEFAULT_N_FRAMES`)
    window_s : or the seconds [s] from the track's first row that it may see (`window`)
    backend : ``"gtsam"`` | ``"lm"`` | ``"ukf"``
    z_cross_m : finite height [m] of the crossing

    Raises
    ------
    InvalidInputError
        A bad argument, or track times that are no flight in seconds (`check_time_scale`:
        milliseconds, most likely)
    InsufficientDataError
        Fewer than 4 measured points in the window
    """
    if backend not in BACKENDS:
        raise InvalidInputError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if not isinstance(track, PointTrack):
        raise InvalidInputError(f"track must be an estim.PointTrack, got {type(track).__name__}")
    if not isinstance(priors, FlightPriors):
        raise InvalidInputError(f"priors must be a FlightPriors (FlightPriors.learn), got {type(priors).__name__}")
    z_cross_m = as_float(z_cross_m, "z_cross_m")
    keep_path = as_bool(keep_path, "keep_path")
    t_s, p = window(track, n_frames, window_s=window_s)
    n_seen = window_rows(track, window_s) if window_s is not None else as_int(
        DEFAULT_N_FRAMES if n_frames is None else n_frames, "n_frames")
    if backend == "ukf":
        t_ref, x, cov_x = fit_ukf(t_s, p, priors)
    elif backend == "gtsam":
        t_ref = float(t_s[0])
        x, cov_x = fit_map_gtsam(t_s - t_ref, p, priors)
    else:
        t_ref = float(t_s[0])
        xs, covs = fit_map_lm([(t_s - t_ref, p)], priors)
        x, cov_x = xs[0], covs[0]
    if not (np.isfinite(x).all() and np.isfinite(cov_x).all()):
        raise InsufficientDataError(f"the fit of the window's {t_s.shape[0]} frames found no finite state")
    x = priors.corrected(x)
    return propagate_crossings([t_ref], x[None], cov_x[None], priors, z_cross_m=z_cross_m, backend=backend,
                               n_frames=n_seen, keep_path=keep_path)[0]


def window_rows(track: PointTrack, window_s: float) -> int:
    """How many rows of `track` lie within `window_s` [s] of its first one."""
    return int(np.sum(track.t_s - track.t_s[0] <= window_s + 1e-9))


def timed_predict(track: PointTrack, priors: FlightPriors, **kwargs) -> tuple[CrossingPrediction, float]:
    """`predict_crossing` and its wall time [s] (the latency of one prediction call)."""
    t0 = time.perf_counter()
    pred = predict_crossing(track, priors, **kwargs)
    return pred, time.perf_counter() - t0
