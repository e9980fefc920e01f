"""Cameras without a shared clock: one constant offset per camera, known, ignored or estimated.

The convention (docs/conventions.md, "Clocks"): camera c stamps its frames on its own clock;
``delta_c`` [s] is added to its stamps to put them on the reference clock, the first camera's
(``delta_0 = 0``). A detection of camera c stamped ``s`` saw the ball at reference time
``s + delta_c``. Every observation enters the estimators at its own time: a track of such
cameras is the union of their stamps, one camera per frame (`shifted_track`), so no common
frame clock is needed. Rolling shutter (a time that varies over the image rows) is out of
scope: each detection has one exposure time.

``time_offsets="estimate"`` (batch gtsam, online isam2): each offset is a variable of the graph
with a Gaussian prior N(0, ``time_offset_sd_s``^2), and camera c's pixels are measured at the
ball's state carried from its frame by ``delta_c - base_c`` through the motion model
(`backends.clock_factors`); ``base_c`` is the offset the frame times were already shifted by, the
start of `initial_time_offsets`. The start is needed: with an offset of 20 ms a ball at 10 m/s is
20 cm from where the reference camera puts it, and the consensus start would take that camera's
rays for outliers.

`initial_time_offsets` finds each camera's offset against the reference from epipolar geometry
alone: the reference camera's detections against the other camera's pixels interpolated in time,
their Sampson distance scanned over the prior's range (on 30 throws of the tennis scenario, 33 Hz,
sigma 0.5 px: 0.8 ms RMS from 16 frames, against 1.6 ms with linear interpolation and the median). It is written here by hand because it is
a few lines of numpy over the two cameras' projection matrices (OpenCV would need the
fundamental matrix in the same way and has no time search).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estim.errors import InvalidInputError
from estim.geometry.camera import Rig
from estim.tracks import PixelTrack, StereoTrack
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float, as_float_array, readonly_copy

DEFAULT_TIME_OFFSET_SD_S = 0.02   # prior standard deviation of an unknown clock offset [s]
MAX_TIME_OFFSET_S = 1.0           # offsets (and their prior sd) beyond this are not one flight's clocks [s]
MIN_TIME_OFFSET_SD_S = 1e-9       # a prior sd below a nanosecond is a known offset (give it as one) [s]
MERGE_TOL_S = 1e-9                # stamps closer than this on the reference clock are one frame [s]
SCAN_SIGMAS = 3.0                 # the epipolar scan covers +-3 prior sd
SCAN_STEPS = 121                  # ... in this many steps
MIN_MATCHES = 5                   # epipolar pairs needed to trust a scan
FLAT_RATIO = 1.5                  # a scan whose worst cost is under this times its best tells nothing
GAP_PERIODS = 2.5                 # interpolate only between detections at most this many median periods apart
SCAN_KEEP = 0.8                   # the scan's cost: the mean of this share of the smallest distances


@dataclass(frozen=True)
class ClockOption:
    """What an estimator does with its cameras' clocks (checked arguments).

    Attributes
    ----------
    estimate : bool
        Estimate one offset per camera after the first.
    known_s : (n,) array
        Offsets [s] added to each camera's stamps before estimating (zeros when estimated:
        then the start comes from `initial_time_offsets`).
    prior_sd_s : float
        Prior standard deviation of each estimated offset [s].
    """

    estimate: bool
    known_s: FloatArray
    prior_sd_s: float = DEFAULT_TIME_OFFSET_SD_S


@dataclass(frozen=True, eq=False)
class TimeOffsets:
    """Estimated clock offsets of a rig's cameras (module docstring for the convention).

    Attributes
    ----------
    names : tuple of str
        The cameras, in the rig's order; the first is the reference.
    offsets_s : (n,) array
        Seconds added to each camera's stamps to reach the reference clock (``offsets_s[0] == 0``).
    cov_s2 : (n, n) array
        Their joint covariance [s^2] (row and column 0 are zero).
    """

    names: tuple[str, ...]
    offsets_s: FloatArray
    cov_s2: FloatArray

    def __post_init__(self) -> None:
        n = len(self.names)
        d = readonly_copy(as_float_array(self.offsets_s, "offsets_s", (n,)))
        c = readonly_copy(as_float_array(self.cov_s2, "cov_s2", (n, n)))
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "offsets_s", d)
        object.__setattr__(self, "cov_s2", c)

    @property
    def sd_s(self) -> FloatArray:
        """(n,) standard deviations [s]."""
        return np.sqrt(np.clip(np.diag(self.cov_s2), 0.0, None))

    def as_dict(self) -> dict[str, float]:
        """Camera name -> offset [s]."""
        return {n: float(d) for n, d in zip(self.names, self.offsets_s)}

    def sd_dict(self) -> dict[str, float]:
        """Camera name -> standard deviation [s]."""
        return {n: float(s) for n, s in zip(self.names, self.sd_s)}

    def __repr__(self) -> str:
        parts = ", ".join(f"{n}: {1e3 * d:+.3f} ± {1e3 * s:.3f} ms" for n, d, s in
                          zip(self.names, self.offsets_s, self.sd_s))
        return f"TimeOffsets({parts})"


def check_time_offset_sd(time_offset_sd_s: object) -> float:
    """The prior sd of an estimated clock offset [s], in [`MIN_TIME_OFFSET_SD_S`, `MAX_TIME_OFFSET_S`]."""
    sd = as_float(time_offset_sd_s, "time_offset_sd_s", positive=True)
    if not MIN_TIME_OFFSET_SD_S <= sd <= MAX_TIME_OFFSET_S:
        raise InvalidInputError(f"time_offset_sd_s must be in [{MIN_TIME_OFFSET_SD_S:g}, {MAX_TIME_OFFSET_S:g}] s "
                                f"(a nanosecond to the clocks of one flight), got {time_offset_sd_s!r}")
    return sd


def check_clock(time_offsets: object, time_offset_sd_s: object, n_cameras: int | None) -> ClockOption | None:
    """The checked ``time_offsets`` argument of the estimators: None (the frames as given: one clock,
    cameras exposed together), "zero" (one clock, each camera's detections at their own stamps:
    the same as n zeros), "estimate", or n known offsets [s]. `n_cameras` None: the sensor has no
    cameras (then only None)."""
    if time_offsets is None:
        return None
    if n_cameras is None:
        raise InvalidInputError("time_offsets are the clock offsets of a rig's cameras: give a Rig or "
                                "PixelModel sensor (3-D points carry one clock)")
    if isinstance(time_offsets, str) and time_offsets == "zero":
        return ClockOption(False, np.zeros(n_cameras))
    if isinstance(time_offsets, str):
        if time_offsets != "estimate":
            raise InvalidInputError(f"time_offsets must be None, 'zero', 'estimate' or {n_cameras} offsets [s], "
                                    f"got {time_offsets!r}")
        sd = check_time_offset_sd(time_offset_sd_s)
        if n_cameras < 2:
            raise InvalidInputError("time_offsets='estimate' needs two cameras or more: the first is the reference "
                                    "clock, so one camera has no offset to estimate")
        return ClockOption(True, np.zeros(n_cameras), sd)
    items = time_offsets.tolist() if isinstance(time_offsets, np.ndarray) else time_offsets
    if isinstance(items, (list, tuple)) and any(isinstance(c, (bool, str, np.bool_)) for c in items):
        raise InvalidInputError(f"time_offsets must be numbers [s], got {time_offsets!r}")
    known = as_float_array(time_offsets, "time_offsets", (n_cameras,))
    if np.abs(known).max() > MAX_TIME_OFFSET_S:
        raise InvalidInputError(f"time_offsets must be within +-{MAX_TIME_OFFSET_S:g} s (seconds, not "
                                f"milliseconds?), got {known.tolist()}")
    return ClockOption(False, known - known[0])


def shifted_track(track: PixelTrack, offsets_s: ArrayLike) -> PixelTrack:
    """The track on the reference clock: camera c's detections at their stamps + ``offsets_s[c]``.

    The frames are the union of the shifted stamps (stamps within `MERGE_TOL_S` are one
    frame); a camera without a detection at a frame is NaN there.
    """
    if not isinstance(track, PixelTrack):
        raise InvalidInputError(f"track must be an estim.PixelTrack, got {type(track).__name__}")
    n = track.n_cameras
    d = as_float_array(offsets_s, "offsets_s", (n,))
    seen = ~np.isnan(track.uv_px).any(axis=2)                        # (N, n)
    stamps = np.unique(np.concatenate([track.t_s[seen[:, c]] + d[c] for c in range(n)]))
    if stamps.size:
        stamps = stamps[np.concatenate([[True], np.diff(stamps) > MERGE_TOL_S])]
    uv = np.full((stamps.size, n, 2), np.nan)
    for c in range(n):
        t_c = track.t_s[seen[:, c]] + d[c]
        idx = np.clip(np.searchsorted(stamps, t_c - MERGE_TOL_S), 0, max(stamps.size - 1, 0))
        uv[idx, c] = track.uv_px[seen[:, c], c]
    return StereoTrack(stamps, uv) if n == 2 else PixelTrack(stamps, uv)


def _fundamental(P_ref: FloatArray, P_c: FloatArray) -> FloatArray:
    """F with x_c^T F x_ref = 0 for the two 3x4 projection matrices (Hartley & Zisserman eq. 9.1)."""
    _, _, vt = np.linalg.svd(P_ref)
    centre = vt[-1]                                                  # P_ref C = 0
    e = P_c @ centre
    ex = np.array([[0.0, -e[2], e[1]], [e[2], 0.0, -e[0]], [-e[1], e[0], 0.0]])
    return ex @ P_c @ np.linalg.pinv(P_ref)


def _sampson_sq(F: FloatArray, x_ref: FloatArray, x_c: FloatArray) -> FloatArray:
    """Squared Sampson distances [px^2] of pixel pairs (M, 2) (H&Z eq. 11.9)."""
    a = np.column_stack([x_ref, np.ones(len(x_ref))])
    b = np.column_stack([x_c, np.ones(len(x_c))])
    Fa = a @ F.T
    Ftb = b @ F
    num = np.einsum("ij,ij->i", b, Fa) ** 2
    den = Fa[:, 0] ** 2 + Fa[:, 1] ** 2 + Ftb[:, 0] ** 2 + Ftb[:, 1] ** 2
    return num / np.maximum(den, 1e-300)


def _scan_cost(F: FloatArray, t_ref: FloatArray, x_ref: FloatArray, t_c: FloatArray, x_c: FloatArray,
               delta_s: float, max_gap_s: float) -> tuple[float, int]:
    """The mean of the smallest `SCAN_KEEP` of the squared Sampson distances of the reference
    detections against camera c's pixels interpolated at stamps ``t_ref - delta_s`` (quadratically
    through the two detections that bracket it closely and the nearer next one; linearly where
    there is none: a ball's image path curves, and a straight chord biases the time by a
    millisecond at 30 Hz). Trimming keeps a wild detection from moving the minimum."""
    s = t_ref - delta_s
    n = len(t_c)
    j = np.searchsorted(t_c, s)
    ok = (j > 0) & (j < n)
    j = np.clip(j, 1, n - 1)
    t0, t1 = t_c[j - 1], t_c[j]
    ok &= (t1 - t0) <= max_gap_s
    if ok.sum() < MIN_MATCHES:
        return math.inf, int(ok.sum())
    w = ((s - t0) / (t1 - t0))[:, None]
    x = (1.0 - w) * x_c[j - 1] + w * x_c[j]
    after, before = np.clip(j + 1, 0, n - 1), np.clip(j - 2, 0, n - 1)
    use_after = (j + 1 < n) & ((j - 2 < 0) | (np.abs(t_c[after] - s) < np.abs(t_c[before] - s)))
    k = np.where(use_after, after, before)
    third = ((j + 1 < n) | (j - 2 >= 0)) & (np.abs(t_c[k] - s) <= 1.5 * max_gap_s) & (k != j) & (k != j - 1)
    tk = t_c[k]
    with np.errstate(divide="ignore", invalid="ignore"):
        la = (s - t1) * (s - tk) / ((t0 - t1) * (t0 - tk))
        lb = (s - t0) * (s - tk) / ((t1 - t0) * (t1 - tk))
        lk = (s - t0) * (s - t1) / ((tk - t0) * (tk - t1))
    quad = la[:, None] * x_c[j - 1] + lb[:, None] * x_c[j] + lk[:, None] * x_c[k]
    x = np.where(third[:, None], quad, x)
    d2 = np.sort(_sampson_sq(F, x_ref[ok], x[ok]))
    return float(np.mean(d2[:max(MIN_MATCHES, int(SCAN_KEEP * len(d2)))])), int(ok.sum())


def initial_time_offsets(rig: Rig, track: PixelTrack, prior_sd_s: float = DEFAULT_TIME_OFFSET_SD_S) -> FloatArray:
    """Each camera's clock offset against the first camera's [s], from epipolar geometry.

    For camera c the offset is scanned over +-`SCAN_SIGMAS` prior sd: the reference camera's
    detections against c's pixels interpolated at the matching stamps (`_scan_cost`); the best
    step refined by a parabola through its neighbours. A
    camera that shares too few frames with the reference, or whose scan is flat (a flight
    along the epipolar lines: the pixels do not tell the time), gets 0, and the estimator's
    motion model and prior decide. Distorted pixels are undistorted first.
    """
    if not isinstance(rig, Rig):
        raise InvalidInputError(f"rig must be an estim.Rig, got {type(rig).__name__}")
    if not isinstance(track, PixelTrack) or track.n_cameras != rig.n_cameras:
        raise InvalidInputError(f"track must be a PixelTrack of the rig's {rig.n_cameras} cameras")
    out = np.zeros(rig.n_cameras)
    seen = ~np.isnan(track.uv_px).any(axis=2)

    def pixels(c: int) -> tuple[FloatArray, FloatArray]:
        uv = track.uv_px[seen[:, c], c]
        cam = rig.cameras[c]
        return track.t_s[seen[:, c]], (cam.undistort_px(uv) if cam.dist is not None and len(uv) else uv)

    t_ref, x_ref = pixels(0)
    half = SCAN_SIGMAS * float(prior_sd_s)
    grid = np.linspace(-half, half, SCAN_STEPS)
    for c in range(1, rig.n_cameras):
        t_c, x_c = pixels(c)
        if len(t_c) < 2 or len(t_ref) < MIN_MATCHES:
            continue
        max_gap = GAP_PERIODS * float(np.median(np.diff(t_c)))
        F = _fundamental(rig.cameras[0].P, rig.cameras[c].P)
        cost = np.array([_scan_cost(F, t_ref, x_ref, t_c, x_c, d, max_gap)[0] for d in grid])
        finite = np.isfinite(cost)
        if finite.sum() < 3:
            continue
        i = int(np.nanargmin(np.where(finite, cost, np.nan)))
        if not cost[finite].max() > FLAT_RATIO * cost[i]:
            continue
        best = grid[i]
        if 0 < i < len(grid) - 1 and np.isfinite(cost[i - 1]) and np.isfinite(cost[i + 1]):
            c0, c1, c2 = cost[i - 1], cost[i], cost[i + 1]
            curv = c0 - 2.0 * c1 + c2
            if curv > 0:
                best += 0.5 * (c0 - c2) / curv * (grid[1] - grid[0])
        out[c] = best
    return out




MIN_CLOCK_FRAMES = 8     # detections per camera before a causal tracker scans the offsets


class ClockAligner:
    """The frames of cameras on their own clocks, put on the reference clock in time order for a
    causal tracker (`estim.OnlineTracker` with ``time_offsets=``).

    With known offsets each camera's detection is moved to its stamp + offset at once. With
    ``"estimate"`` the first frames are held until every camera that sees the ball has
    `MIN_CLOCK_FRAMES` detections (or the reference 3x as many); `initial_time_offsets` on them
    gives the start offsets, the backend is told (``set_clock``) and the frames go on. Moved
    frames can change order: a frame is released once no later stamp can move before it (its
    time is at most the newest stamp plus the smallest offset), so the tracker lags by at most
    the spread of the offsets (two cameras +-20 ms apart: up to 40 ms); `flush` releases the rest.

    `push` and `flush` return ``(t_s, z, camera)``: the reference-clock time, the frame's
    pixels (n, 2) with only its camera's row (NaN elsewhere), and the camera (None for frames of
    several cameras whose moved stamps coincide).
    """

    def __init__(self, rig: Rig, option: ClockOption, backend: object) -> None:
        self.rig, self.option, self.backend = rig, option, backend
        self.reset()

    def reset(self) -> None:
        self._raw: list[tuple[float, FloatArray]] = []
        self._pending: list[tuple[float, FloatArray, list[int]]] = []
        self._base: FloatArray | None = None if self.option.estimate else np.asarray(self.option.known_s, float)
        self._t_last: float | None = None
        if self.option.estimate and hasattr(self.backend, "set_clock"):
            self.backend.set_clock(None)

    @property
    def base_s(self) -> FloatArray | None:
        """The offsets the frames are moved by (None while the start is not known)."""
        return self._base

    def push(self, t_s: float, z_px: FloatArray) -> list[tuple[float, FloatArray, int | None]]:
        if self._t_last is not None and t_s <= self._t_last:
            raise InvalidInputError(f"t_s must increase strictly between updates: got {t_s} after {self._t_last}")
        self._t_last = t_s
        if self._base is None:
            self._raw.append((t_s, z_px))
            if not self._ready():
                return []
            self._start()
        else:
            self._queue(t_s, z_px)
        return self._release(t_s + float(np.min(self._base)))

    def flush(self) -> list[tuple[float, FloatArray, int | None]]:
        """Every frame still held (at the end of a track)."""
        if self._base is None and self._raw:
            self._start()
        return self._release(math.inf)

    def _ready(self) -> bool:
        seen = np.array([(~np.isnan(z).any(axis=1)) for _, z in self._raw]).sum(axis=0)
        others = seen[1:]
        if seen[0] >= 3 * MIN_CLOCK_FRAMES or others.max(initial=0) >= 3 * MIN_CLOCK_FRAMES:
            return True
        return bool(seen[0] >= MIN_CLOCK_FRAMES and (others >= MIN_CLOCK_FRAMES).any()
                    and ((others == 0) | (others >= MIN_CLOCK_FRAMES)).all())

    def _start(self) -> None:
        from estim.ballistic.backends.clock_factors import ClockSetup

        t = np.array([t for t, _ in self._raw])
        z = np.array([z for _, z in self._raw])
        self._base = initial_time_offsets(self.rig, PixelTrack(t, z), self.option.prior_sd_s)
        self.backend.set_clock(ClockSetup(self._base, self.option.prior_sd_s))
        for t_s, z_px in self._raw:
            self._queue(t_s, z_px)
        self._raw = []

    def _queue(self, t_s: float, z_px: FloatArray) -> None:
        assert self._base is not None
        for c in np.flatnonzero(~np.isnan(z_px).any(axis=1)):
            t_ref = t_s + float(self._base[c])
            times = [p[0] for p in self._pending]
            i = int(np.searchsorted(times, t_ref - MERGE_TOL_S))
            if i < len(self._pending) and abs(self._pending[i][0] - t_ref) <= MERGE_TOL_S:
                self._pending[i][1][c] = z_px[c]
                self._pending[i][2].append(int(c))
                continue
            z = np.full_like(z_px, np.nan)
            z[c] = z_px[c]
            self._pending.insert(i, (t_ref, z, [int(c)]))

    def _release(self, horizon_s: float) -> list[tuple[float, FloatArray, int | None]]:
        n = 0
        while n < len(self._pending) and self._pending[n][0] <= horizon_s:
            n += 1
        out, self._pending = self._pending[:n], self._pending[n:]
        return [(t, z, cams[0] if len(cams) == 1 else None) for t, z, cams in out]


__all__ = ["DEFAULT_TIME_OFFSET_SD_S", "ClockAligner", "ClockOption", "TimeOffsets", "check_clock",
           "initial_time_offsets", "shifted_track"]
