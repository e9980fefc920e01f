"""The table-tennis data as another lab would have recorded it: another frame, rate, clock and stamps.

No other lab's flights are at hand, so these are made from the measured ones without inventing
any physics: the frame is turned about the vertical and moved (`reframe`: any yaw, origin and
table height; z stays up, as gravity must), and the rate is lowered by **keeping measured
frames only** (`resample`: about `rate_hz`, each gap drawn at random, with frames dropped at
random too), so every kept point is a real measurement at its real time, and the stamps are
uneven. `as_other_lab` does both to every shot. `estim flights evaluate` must find the same
figures on these as on the data itself (tests/test_flights_any_data.py, docs/flights.md).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from estim.errors import InvalidInputError
from estim.io.flights import Shot
from estim.tracks import PointTrack
from estim.typing import FloatArray
from estim.validation import as_float


def yaw_matrix(yaw_rad: float) -> FloatArray:
    """(3, 3) rotation by `yaw_rad` [rad] about z."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def reframe(track: PointTrack, yaw_rad: float = 0.0, offset_m: FloatArray = (0.0, 0.0, 0.0),
            clock_offset_s: float = 0.0) -> PointTrack:
    """`track` in a frame turned by `yaw_rad` [rad] about z and moved by `offset_m` (3,) [m]:
    p_new = R_z(yaw) p + offset; its clock moved by `clock_offset_s` [s]."""
    off = np.asarray(offset_m, dtype=np.float64)
    if off.shape != (3,) or not np.isfinite(off).all():
        raise InvalidInputError(f"offset_m must be 3 finite numbers [m], got {offset_m!r}")
    rot = yaw_matrix(as_float(yaw_rad, "yaw_rad"))
    return PointTrack(track.t_s + as_float(clock_offset_s, "clock_offset_s [s]"), track.p_world @ rot.T + off)


def resample(track: PointTrack, rng: np.random.Generator, rate_hz: float = 60.0, jitter: float = 0.3,
             drop: float = 0.05) -> PointTrack:
    """The measured frames of `track` kept at about `rate_hz` [Hz]: after each kept frame, the next is
    the measured one nearest to a period later, the period scaled by a uniform draw in
    [1 - jitter, 1 + jitter]; each kept frame is then dropped with probability `drop` (the first
    two frames are kept). Only real frames at their real times: the stamps are uneven."""
    rate_hz = as_float(rate_hz, "rate_hz [Hz]", positive=True)
    jitter = as_float(jitter, "jitter", min=0.0, max=0.9)
    drop = as_float(drop, "drop", min=0.0, max=0.5)
    ok = track.detected
    t, p = track.t_s[ok], track.p_world[ok]
    keep = [0]
    while True:
        target = t[keep[-1]] + rng.uniform(1.0 - jitter, 1.0 + jitter) / rate_hz
        j = int(np.argmin(np.abs(t - target)))
        j = max(j, keep[-1] + 1)
        if j >= t.shape[0] or t[j] < target - 0.75 / rate_hz:
            break
        keep.append(j)
    idx = np.array(keep)
    mask = rng.uniform(size=idx.shape[0]) >= drop
    mask[:2] = True
    idx = idx[mask]
    return PointTrack(t[idx], p[idx])


def as_other_lab(shots: Sequence[Shot], rng: np.random.Generator, *, yaw_rad: float = 0.0,
                 offset_m: FloatArray = (0.0, 0.0, 0.0), clock_offset_s: float = 0.0, rate_hz: float | None = None,
                 jitter: float = 0.3, drop: float = 0.05) -> list[Shot]:
    """Every shot `reframe`d and (with `rate_hz`) `resample`d; ids, folds and use kept."""
    out = []
    for s in shots:
        tr = s.track if rate_hz is None else resample(s.track, rng, rate_hz, jitter, drop)
        out.append(dataclasses.replace(s, track=reframe(tr, yaw_rad, offset_m, clock_offset_s)))
    return out
