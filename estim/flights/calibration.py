"""Second stage of the empirical Bayes: how window fits of training shots miss.

The population prior (`FlightPriors.learn`) describes the drag and spin of **whole**
flights. A fit to the first few frames of a flight, even under that prior, sees a ball
that does not quite follow eq. 1 of `estim.ballistic.motion` with constant parameters: on
the training shots of the data set its topspin comes out about 70 rad/s short on average
(shot frame), and its Laplace covariance is too small for the real misses. Both are measured on the
**training shots only**, by predicting each of them from its own first `n_frames` with
the first-stage priors:

- ``theta_offset_b``: the mean of (whole-flight theta - window-fit theta) in the shot frame;
- ``cov_scale``: the factor on the fit's covariance that makes the 95 % region of the
  predicted crossing (x, y) hold on 95 % of the training shots, found by bisection on the
  crossing covariance split into its estimate and bounce parts (one unscented propagation).

The windows are those the test shots get: the first `n_frames` rows (a training shot is used
when all of them are measured), or the first `window_s` seconds (one with 4 points or more);
a window that reaches the shot's bounce, or whose fit is not finite, is left out.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from estim.errors import InsufficientDataError
from estim.evaluation.stats import region_radius2
from estim.flights.events import CROSSING_Z_M, MeasuredEvents
from estim.flights.predictor import N_X, fit_map_lm_grouped, propagate_crossings, window
from estim.flights.priors import FlightPriors, shot_frame
from estim.flights.whole_flight import WholeFlightFit
from estim.tracks import PointTrack


def _theta_b(x: np.ndarray) -> np.ndarray:
    to_b = np.swapaxes(shot_frame(x[:, 3:6]), -1, -2)
    return np.c_[x[:, 6], np.einsum("bij,bj->bi", to_b, x[:, 7:])]


def _windows(tracks: Sequence[PointTrack], fits: Sequence[WholeFlightFit], n_frames: int | None,
             window_s: float | None) -> tuple[list[int], list[tuple[np.ndarray, np.ndarray]]]:
    """The training shots whose windows count, and those windows (times, points)."""
    keep, wins = [], []
    for i, tr in enumerate(tracks):
        try:
            t, p = window(tr, n_frames, window_s=window_s)
        except InsufficientDataError:
            continue
        if (window_s is None and t.shape[0] != n_frames) or t[-1] >= fits[i].t_bounce_s:
            continue
        keep.append(i)
        wins.append((t, p))
    return keep, wins


def calibrate(priors: FlightPriors, tracks: Sequence[PointTrack], fits: Sequence[WholeFlightFit],
              events: Sequence[MeasuredEvents], n_frames: int | None, *,
              window_s: float | None = None, z_cross_m: float = CROSSING_Z_M) -> FlightPriors:
    """`priors` with ``theta_offset_b`` and ``cov_scale`` measured on these training shots, from
    windows of their first `n_frames` rows (or, `n_frames` None, their first `window_s` seconds),
    predicted to the crossing of z = `z_cross_m` [m] that `events` measured.

    Raises
    ------
    InsufficientDataError
        No training shot has a window to calibrate on.
    """
    keep, wins = _windows(tracks, fits, n_frames, window_s)
    if not keep:
        raise InsufficientDataError(f"none of the {len(tracks)} training shots has a full window before its bounce "
                                    "to calibrate on")
    xs, covs = fit_map_lm_grouped([(t - t[0], p) for t, p in wins], priors)
    good = [j for j in range(len(keep)) if np.isfinite(xs[j]).all() and np.isfinite(covs[j]).all()]
    if not good:
        raise InsufficientDataError("no training window's fit is finite to calibrate on")
    keep, wins, xs, covs = [keep[j] for j in good], [wins[j] for j in good], xs[good], covs[good]
    x_whole = np.array([fits[i].x_in for i in keep])
    offset = np.mean(_theta_b(x_whole) - _theta_b(xs), axis=0)
    if not priors.config.spin:
        offset[1:] = 0.0
    if not priors.config.priors:
        offset[:] = 0.0  # "no priors": nothing learned about drag and spin reaches the fit
    stage = dataclasses.replace(priors, theta_offset_b=offset, cov_scale=1.0)
    xs_c = stage.corrected(xs)
    t_ref = [t[0] for t, _ in wins]
    ev = [events[i] for i in keep]

    # one unscented propagation at scale 1; the crossing covariance at scale c is then
    # c C_est + C_bounce (exact where the flight is linear in the sigma points' spread)
    preds = propagate_crossings(t_ref, xs_c, covs, stage, z_cross_m=z_cross_m)
    n = N_X + 3
    est = np.r_[np.arange(1, N_X + 1), np.arange(n + 1, n + N_X + 1)]
    bnc = np.r_[np.arange(N_X + 1, n + 1), np.arange(n + N_X + 1, 2 * n + 1)]
    parts, dev_meas = [], []
    for pr, e in zip(preds, ev, strict=True):
        if pr.status != "ok" or e.status != "ok":
            continue
        pc = pr.rollout.p_cross[1:, :2]
        ok = np.isfinite(pc).all(axis=1)  # a sigma point that never crosses is left out, as there
        dev = np.where(ok[:, None], pc - pc[ok].mean(axis=0), 0.0)  # centred as `propagate_crossings` does
        m = max(int(ok.sum()), 1)
        c_est = dev[est - 1].T @ dev[est - 1] / m
        c_bnc = dev[bnc - 1].T @ dev[bnc - 1] / m
        parts.append((c_est, c_bnc))
        dev_meas.append(pr.p_world[:2] - e.crossing_p_world[:2])

    if not parts:
        return stage  # no training shot crosses: the Laplace covariance as it is
    r2 = region_radius2(2)                                  # the crossing height is fixed: a 2-D region

    def coverage(scale: float) -> float:
        d2 = [d @ np.linalg.solve(scale * ce + cb, d) for (ce, cb), d in zip(parts, dev_meas, strict=True)]
        return float(np.mean(np.array(d2) <= r2))

    lo, hi = 0.1, 100.0
    for _ in range(30):  # bisection on log(scale): coverage grows with the scale
        mid = float(np.sqrt(lo * hi))
        if coverage(mid) < 0.95:
            lo = mid
        else:
            hi = mid
    return dataclasses.replace(stage, cov_scale=hi)
