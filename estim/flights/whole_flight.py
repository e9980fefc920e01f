"""Whole-flight fits of measured shots: what the priors are learned from.

Each shot is cut at its first bounce on the table (`events.first_bounce_index`). The frames
before it and the frames after it (the first `MAX_FRAMES_AFTER`, but at least
`MIN_AFTER_S` and at most `MAX_AFTER_S` of flight, so that any rate sees a similar stretch)
are fitted separately with the drag + Magnus model
(`estim.ballistic.motion` with the ball's constants, `ball.propagate`), all shots at once
(`batch_lm`). The bounce is where the two fitted
flights meet: the time where their heights agree, between the last frame before and the
first frame after the lowest one. There the incoming and outgoing velocities are read
off, with the spin before and after: the samples of the bounce map.

`fit_whole_flights` refuses a track it cannot fit (`InsufficientDataError`);
`fit_whole_flights_or_skip` fits those it can and says why it skipped the others
(`SKIP_REASONS`), so that one short or odd shot never stops a file's run.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from estim.ballistic.motion import DEFAULT_G, FULL_DIM, PARAM_DIM, STATE_DIM
from estim.ballistic.motion.table import Table
from estim.errors import InsufficientDataError, InvalidInputError
from estim.flights.ball import propagate
from estim.flights.batch_lm import batch_lm
from estim.flights.events import BUNDLED_TABLE, first_bounce_index, heights_above
from estim.tracks import PointTrack
from estim.typing import FloatArray

FIT_SIGMA_M = 0.002  # whitening of the position residuals in the whole-flight fits [m]
K_REG = (0.13, 0.08)  # weak regularisation of drag in the whole-flight fits: mean, sigma [1/m]
SPIN_REG_RADPS = 800.0  # weak regularisation of each spin component [rad/s]
MAX_FRAMES_AFTER = 25  # frames after the bounce used for the outgoing flight ...
MIN_AFTER_S = 0.2      # ... but at least this much of it [s] (a fast camera) ...
MAX_AFTER_S = 0.4      # ... and at most this much [s] (a slow one)
MIN_FRAMES_EACH_SIDE = 4   # measured frames a whole-flight fit needs before and after the bounce
SKIP_REASONS = ("no_bounce", "short_before_bounce", "short_after_bounce", "fit_failed")


@dataclass(frozen=True)
class WholeFlightFit:
    """One shot's fitted flight before and after its first bounce.

    Attributes
    ----------
    x_in : (10,) [p (3), v (3), k, omega (3)] at ``t_in_s`` (the shot's first frame) [m, m/s, 1/m, rad/s]
    x_out : (10,) the same at ``t_out_s`` (the first frame after the lowest one)
    t_bounce_s : time [s] of the bounce;  p_bounce : (3,) ball centre there [m]
    v_in, v_out : (3,) velocities [m/s] just before / after;  omega_in, omega_out : (3,) spins [rad/s]
    residual_in_m, residual_out_m : (n, 3) measured minus fitted positions [m]
    """

    t_in_s: float
    x_in: FloatArray
    t_out_s: float
    x_out: FloatArray
    t_bounce_s: float
    p_bounce: FloatArray
    v_in: FloatArray
    v_out: FloatArray
    omega_in: FloatArray
    omega_out: FloatArray
    residual_in_m: FloatArray
    residual_out_m: FloatArray


def _initial(t_rel: FloatArray, p: FloatArray, n: int) -> FloatArray:
    """p, v at t_rel = 0 from a quadratic through the first `n` frames; drag and spin at their means."""
    m = min(n, t_rel.shape[0])
    c = np.polyfit(t_rel[:m], p[:m], 2)
    return np.r_[c[2], c[1], K_REG[0], 0.0, 0.0, 0.0]


def fit_segments(t_rel: FloatArray, p_m: FloatArray, mask: FloatArray, x0: FloatArray,
                 max_iterations: int = 40, *, g: float = DEFAULT_G) -> FloatArray:
    """Fit many free flights at once.

    Parameters
    ----------
    t_rel : (B, T) frame times [s] relative to each member's reference time (padded by repeats)
    p_m : (B, T, 3) measured positions [m];  mask : (B, T) 1 where a frame counts, 0 for padding
    x0 : (B, 10) starting parameters [p, v, k, omega] at the reference time
    g : gravity [m/s^2]

    Returns
    -------
    (B, 10) parameters minimising the whitened residuals plus the weak drag/spin regularisation.
    """
    w = mask[..., None] / FIT_SIGMA_M
    b = x0.shape[0]
    prior_sigma = np.r_[K_REG[1], [SPIN_REG_RADPS] * 3]
    prior_mean = np.r_[K_REG[0], 0.0, 0.0, 0.0]

    def fun(x: FloatArray) -> tuple[FloatArray, FloatArray]:
        s, phi = propagate(x[:, :STATE_DIM], x[:, STATE_DIM:], t_rel, sensitivities=True, max_step_s=0.0081, g=g)
        r_meas = ((s[..., :3] - p_m) * w).reshape(b, -1)
        j_meas = (phi[..., :3, :] * w[..., None]).reshape(b, -1, FULL_DIM)
        r_prior = (x[:, STATE_DIM:] - prior_mean) / prior_sigma
        j_prior = np.zeros((b, PARAM_DIM, FULL_DIM))
        j_prior[:, np.arange(PARAM_DIM), STATE_DIM + np.arange(PARAM_DIM)] = 1.0 / prior_sigma
        return np.concatenate([r_meas, r_prior], 1), np.concatenate([j_meas, j_prior], 1)

    return batch_lm(fun, x0, max_iterations=max_iterations).x


def _pad(rows: Sequence[tuple[FloatArray, FloatArray]]) -> tuple[FloatArray, FloatArray, FloatArray]:
    n = max(t.shape[0] for t, _ in rows)
    t_out = np.empty((len(rows), n))
    p_out = np.zeros((len(rows), n, 3))
    mask = np.zeros((len(rows), n))
    for i, (t, p) in enumerate(rows):
        k = t.shape[0]
        t_out[i, :k], t_out[i, k:] = t, t[-1]
        p_out[i, :k] = p
        mask[i, :k] = 1.0
    return t_out, p_out, mask


def _segments(tr: PointTrack, table: Table) -> tuple | str:
    """The pre- and post-bounce frames of one track and its reference times, or the reason to skip it."""
    ok = tr.detected
    t, p = tr.t_s[ok], tr.p_world[ok]
    ib = first_bounce_index(p[:, 2], t, heights_above(table, p))
    if ib < 0:
        return "no_bounce"
    if ib < MIN_FRAMES_EACH_SIDE:
        return "short_before_bounce"
    t_after = t[ib + 1:] - t[ib + 1]
    n_after = max(min(MAX_FRAMES_AFTER, int(np.sum(t_after <= MAX_AFTER_S + 1e-9))),
                  int(np.sum(t_after <= MIN_AFTER_S + 1e-9)))
    if min(n_after, len(t) - ib - 1) < MIN_FRAMES_EACH_SIDE:
        return "short_after_bounce"
    t_pre, p_pre = t[:ib], p[:ib]
    t_post, p_post = t[ib + 1: ib + 1 + n_after], p[ib + 1: ib + 1 + n_after]
    return ((t_pre - t_pre[0], p_pre), (t_post - t_post[0], p_post),
            (t_pre[0], t_post[0], t[ib - 1], t[ib + 1], t[ib], p[ib]))


def fit_whole_flights(tracks: Sequence[PointTrack], *, g: float = DEFAULT_G,
                      table: Table | None = None) -> list[WholeFlightFit]:
    """Fit every track's flight before and after its first bounce (all tracks at once), under gravity `g` [m/s^2].

    Parameters
    ----------
    tracks : PointTracks in a frame whose z is up [m, s]
    g : gravity [m/s^2]
    table : the table the first bounce is found on (`events.first_bounce_index`); default the
        table-tennis data's, level at z = 0

    Raises
    ------
    InsufficientDataError
        No track, a track without a first bounce, with fewer than `MIN_FRAMES_EACH_SIDE`
        measured frames on a side of it, or whose fit failed.
    """
    tracks = list(tracks)
    if not tracks:
        raise InsufficientDataError("fit_whole_flights needs at least one track")
    fits, reasons = fit_whole_flights_or_skip(tracks, g=g, table=table)
    for i, (fit, why) in enumerate(zip(fits, reasons, strict=True)):
        if fit is not None:
            continue
        ok = tracks[i].detected
        t, p = tracks[i].t_s[ok], tracks[i].p_world[ok]
        ib = first_bounce_index(p[:, 2], t, heights_above(BUNDLED_TABLE if table is None else table, p))
        if why == "no_bounce":
            raise InsufficientDataError(f"tracks[{i}] has no first bounce to fit around")
        if why in ("short_before_bounce", "short_after_bounce"):
            raise InsufficientDataError(f"tracks[{i}] has {ib} measured frame(s) before its first bounce and "
                                        f"{len(t) - ib - 1} after; a whole-flight fit needs {MIN_FRAMES_EACH_SIDE} "
                                        "on each side (and at least that many within its first "
                                        f"{MAX_AFTER_S:g} s after it)")
        raise InsufficientDataError(f"tracks[{i}]: the fit of its flight before and after its first bounce failed "
                                    "(no finite solution)")
    return fits


def fit_whole_flights_or_skip(tracks: Sequence[PointTrack], *, g: float = DEFAULT_G,
                              table: Table | None = None) -> tuple[list[WholeFlightFit | None], list[str]]:
    """`fit_whole_flights` of the tracks it can fit: each track's fit or None, and why (`SKIP_REASONS`; "" when fitted).

    A track without a bounce, with a short segment on a side of it (a shot whose first
    frames are already at the table), or whose fit holds NaN or inf, is skipped, never raised on.
    """
    tracks = list(tracks)
    table = BUNDLED_TABLE if table is None else table
    if not isinstance(table, Table):
        raise InvalidInputError(f"table must be an estim Table, got {type(table).__name__}")
    fits: list[WholeFlightFit | None] = [None] * len(tracks)
    reasons = [""] * len(tracks)
    pre, post, refs, idx = [], [], [], []
    for i, tr in enumerate(tracks):
        if not isinstance(tr, PointTrack):
            raise InvalidInputError(f"tracks[{i}] must be an estim.PointTrack, got {type(tr).__name__}")
        seg = _segments(tr, table)
        if isinstance(seg, str):
            reasons[i] = seg
            continue
        pre.append(seg[0])
        post.append(seg[1])
        refs.append(seg[2])
        idx.append(i)
    if not idx:
        return fits, reasons
    with np.errstate(all="ignore"):  # a member that goes wild is found below as non-finite
        batch = _fit_batch(pre, post, refs, g)
    for i, fit in zip(idx, batch, strict=True):
        if _finite(fit):
            fits[i] = fit
        else:
            reasons[i] = "fit_failed"
    return fits, reasons


def _finite(fit: WholeFlightFit) -> bool:
    return all(bool(np.isfinite(np.asarray(v, dtype=np.float64)).all()) for v in
               (fit.x_in, fit.x_out, fit.t_bounce_s, fit.p_bounce, fit.v_in, fit.v_out, fit.residual_in_m,
                fit.residual_out_m))


def _fit_batch(pre: list, post: list, refs: list, g: float) -> list[WholeFlightFit]:
    """The fits of the segments of `_segments` (all members at once)."""
    tp, pp, mp = _pad(pre)
    tq, pq, mq = _pad(post)
    x_in = fit_segments(tp, pp, mp, np.array([_initial(t, p, 12) for t, p in pre]), g=g)
    x_out = fit_segments(tq, pq, mq, np.array([_initial(t, p, 8) for t, p in post]), g=g)

    # the bounce: where the two fitted flights have the same height, on a 0.25 ms grid
    n_grid = 129
    frac = np.linspace(0.0, 1.0, n_grid)
    t_lo = np.array([r[2] for r in refs])
    t_hi = np.array([r[3] for r in refs])
    grid = t_lo[:, None] + frac[None, :] * (t_hi - t_lo)[:, None]
    s_in, _ = propagate(x_in[:, :STATE_DIM], x_in[:, STATE_DIM:], grid - np.array([r[0] for r in refs])[:, None],
                        max_step_s=0.002, g=g)
    # the outgoing fit is integrated backwards from its first frame
    s_out, _ = propagate(x_out[:, :STATE_DIM], x_out[:, STATE_DIM:],
                         (grid - np.array([r[1] for r in refs])[:, None])[:, ::-1], max_step_s=0.002, g=g)
    s_out = s_out[:, ::-1]
    gap = s_in[..., 2] - s_out[..., 2]
    fits = []
    for i in range(len(refs)):
        # first grid point where the incoming flight is below the outgoing one
        below = np.flatnonzero(gap[i] <= 0.0)
        j = int(below[0]) if below.size else int(np.nanargmin(np.abs(gap[i]))) if np.isfinite(gap[i]).any() else 0
        if 0 < j and below.size:
            w = gap[i, j - 1] / (gap[i, j - 1] - gap[i, j])
            st_in = s_in[i, j - 1] + w * (s_in[i, j] - s_in[i, j - 1])
            st_out = s_out[i, j - 1] + w * (s_out[i, j] - s_out[i, j - 1])
            t_b = grid[i, j - 1] + w * (grid[i, j] - grid[i, j - 1])
        else:
            st_in, st_out, t_b = s_in[i, j], s_out[i, j], grid[i, j]
        res_in = pp[i, mp[i] > 0] - propagate(x_in[i:i + 1, :STATE_DIM], x_in[i:i + 1, STATE_DIM:],
                                              tp[i, mp[i] > 0], g=g)[0][0, :, :3]
        res_out = pq[i, mq[i] > 0] - propagate(x_out[i:i + 1, :STATE_DIM], x_out[i:i + 1, STATE_DIM:],
                                               tq[i, mq[i] > 0], g=g)[0][0, :, :3]
        fits.append(WholeFlightFit(
            float(refs[i][0]), x_in[i], float(refs[i][1]), x_out[i], float(t_b),
            0.5 * (st_in[:3] + st_out[:3]), st_in[3:], st_out[3:], x_in[i, 7:], x_out[i, 7:], res_in, res_out))
    return fits
