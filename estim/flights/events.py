"""Events of a measured flight: the first bounce and the rising crossing of a height after it.

The benchmark's scored event (docs: the table-tennis data's metric, inferred from the
published files) is the **rising crossing of z = 250 mm after the first bounce**; the
measured crossing is interpolated linearly between the two frames that bracket it, which
reproduces the published ``crossing_t_s`` (see tests/estim/flights/test_events.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estim.tracks import PointTrack
from estim.typing import FloatArray

CROSSING_Z_M = 0.250  # height of the scored crossing [m]
BOUNCE_MAX_Z_M = 0.15  # a first-bounce frame lies below this ball-centre height [m]
MIN_FRAMES_AFTER_BOUNCE = 8  # fewer measured frames after the lowest one: not scored as a bounce
# (reproduces the source's statuses: shot_0143 has 7 frames after its lowest one and is "no_bounce")


@dataclass(frozen=True)
class MeasuredEvents:
    """Where a measured flight bounces first and crosses the scored height after it.

    Attributes
    ----------
    status : str
        ``ok``, ``no_bounce`` or ``no_z_e_crossing_after_bounce`` (the source's names).
    bounce_index : int
        Frame index of the lowest frame of the first bounce (-1 when there is none).
    crossing_t_s : float
        Time [s] of the rising crossing (NaN unless ``ok``).
    crossing_p_world : (3,) array
        Point [m] of the crossing, linear between the bracketing frames (NaN unless ``ok``).
    """

    status: str
    bounce_index: int
    crossing_t_s: float
    crossing_p_world: FloatArray


def first_bounce_index(z_m: FloatArray) -> int:
    """Index of the first strict local minimum of the ball height below `BOUNCE_MAX_Z_M`, or -1
    followed by at least `MIN_FRAMES_AFTER_BOUNCE` frames."""
    z = np.asarray(z_m, dtype=np.float64)
    for i in range(1, z.shape[0] - MIN_FRAMES_AFTER_BOUNCE):
        if z[i] < BOUNCE_MAX_Z_M and z[i] < z[i - 1] and z[i] < z[i + 1]:
            return i
    return -1


def measured_events(track: PointTrack, z_cross_m: float = CROSSING_Z_M) -> MeasuredEvents:
    """The first bounce and the rising crossing of `z_cross_m` after it in a measured track."""
    p = track.p_world
    ib = first_bounce_index(p[:, 2])
    nan3 = np.full(3, np.nan)
    if ib < 0:
        return MeasuredEvents("no_bounce", -1, np.nan, nan3)
    z = p[:, 2]
    for j in range(ib + 1, z.shape[0]):
        if z[j - 1] < z_cross_m <= z[j]:
            w = (z_cross_m - z[j - 1]) / (z[j] - z[j - 1])
            t = track.t_s[j - 1] + w * (track.t_s[j] - track.t_s[j - 1])
            return MeasuredEvents("ok", ib, float(t), p[j - 1] + w * (p[j] - p[j - 1]))
    return MeasuredEvents("no_z_e_crossing_after_bounce", ib, np.nan, nan3)
