"""Events of a measured flight: the first bounce and the rising crossing of a height after it.

The benchmark's scored event (docs: the table-tennis data's metric, inferred from the
published files) is the **rising crossing of z = 250 mm after the first bounce**; the
measured crossing is interpolated linearly between the two frames that bracket it, which
reproduces the published ``crossing_t_s`` (see tests/estim/flights/test_events.py).

Frame (docs/flights.md): a file's z axis is up (gravity along -z); its origin, its yaw and
the table's height are free. The crossing height is a z of the file's frame. The first
bounce is found **relative to the table**: a frame of the ball's centre less than
`BOUNCE_MAX_HEIGHT_M` above the playing surface (along the table's normal). The table is
given (a level one at a height) or found from the flights (`find_table`): each shot's
*kinks* (a frame of locally least z that the ball falls to and rises from by `KINK_DEPTH_M`
within `KINK_SPAN_S`, and fast, which an apex's noise never does, nor a smooth minimum of a
frame whose z points down), a plane through
those near their median height (`estim.ballistic.motion.table.Table.fit`), refused when it is
tilted more than `MAX_TABLE_TILT_DEG` from the file's z (a frame whose z is not up).
Every rule is in metres and seconds, none in frames, so it holds at any rate and for
uneven stamps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from estim.ballistic.motion.table import Table
from estim.errors import InsufficientDataError, InvalidInputError
from estim.flights.ball import BALL_RADIUS_M
from estim.tracks import PointTrack
from estim.typing import FloatArray
from estim.validation import as_float

CROSSING_Z_M = 0.250  # height of the table-tennis data's scored crossing (its table at z = 0) [m]
CROSSING_HEIGHT_M = 0.250  # default crossing height above the playing surface of any other file's table [m]
BOUNCE_MAX_HEIGHT_M = 0.15  # a first-bounce frame's ball centre lies below this height above the surface [m]
MIN_AFTER_BOUNCE_S = 0.070  # less measured flight after the lowest frame: not scored as a bounce [s]
# (reproduces the source's statuses: shot_0143 has 64.3 ms after its lowest frame and is "no_bounce";
# every shot the source scored has at least 72.3 ms)
KINK_DEPTH_M = 0.02  # a bounce candidate: the ball falls to it and rises from it by this much ...
KINK_SPAN_S = 0.10   # ... within this time on each side ...
KINK_SPEED_MPS = 0.8  # ... as fast as this on average over the frame nearest KINK_SLOPE_S away on each side
KINK_SLOPE_S = 0.04   # (a smooth minimum, as z's apex when z points down, turns at g: 0.2 m/s over 0.04 s)
TABLE_BAND_M = 0.10  # candidates farther than this from their median height are no bounces on the table
MAX_TABLE_TILT_DEG = 10.0  # a found table tilted more than this from the file's z: z is not up
MIN_TABLE_BOUNCES = 3  # candidates a found table needs
BUNDLED_TABLE = Table.level(0.0, size_m=(math.inf, math.inf), ball_radius_m=BALL_RADIUS_M)
# the table-tennis data's table: its playing surface is z = 0 of its frame (the source's README)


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


def heights_above(table: Table, p_world: FloatArray) -> FloatArray:
    """Heights [m] of points (..., 3) above the playing surface of `table` straight below them (along z)."""
    p = np.asarray(p_world, dtype=np.float64)
    n, q = table.normal, table.point_m
    if abs(n[2]) < 1e-9:
        raise InvalidInputError(f"the table's normal {n} lies in the xy plane: z is not up")
    surface_z = q[2] - (n[0] * (p[..., 0] - q[0]) + n[1] * (p[..., 1] - q[1])) / n[2]
    return p[..., 2] - surface_z


def first_bounce_index(z_m: FloatArray, t_s: FloatArray, height_m: FloatArray | None = None) -> int:
    """Index of the first strict local minimum of the ball's z whose centre lies less than
    `BOUNCE_MAX_HEIGHT_M` above the table (`height_m`) and that is followed by at least
    `MIN_AFTER_BOUNCE_S` of measured flight, or -1.

    Parameters
    ----------
    z_m : (N,) the ball centre's z [m] (NaN: not measured)
    t_s : (N,) frame times [s]
    height_m : (N,) its height [m] above the playing surface (`heights_above`); default `z_m`
        (a level table at z = 0)
    """
    z = np.asarray(z_m, dtype=np.float64)
    t = np.asarray(t_s, dtype=np.float64)
    h = z if height_m is None else np.asarray(height_m, dtype=np.float64)
    if t.shape != z.shape or h.shape != z.shape:
        raise InvalidInputError(f"z_m {z.shape}, t_s {t.shape} and height_m {h.shape} differ in shape")
    for i in range(1, z.shape[0] - 1):
        if h[i] < BOUNCE_MAX_HEIGHT_M and z[i] < z[i - 1] and z[i] < z[i + 1]:
            return i if t[-1] - t[i] >= MIN_AFTER_BOUNCE_S else -1
    return -1


def kink_indices(t_s: FloatArray, z_m: FloatArray) -> list[int]:
    """Frames where the ball's z has a kink that no free flight has: a strict local minimum that the
    flight falls to and rises from by `KINK_DEPTH_M` within `KINK_SPAN_S` on each side, at
    `KINK_SPEED_MPS` or faster (the slope to the frame nearest `KINK_SLOPE_S` away on each side):
    bounces, and hits of a falling ball. Needs no table."""
    t = np.asarray(t_s, dtype=np.float64)
    z = np.asarray(z_m, dtype=np.float64)
    ok = np.isfinite(z)
    t, z, rows = t[ok], z[ok], np.flatnonzero(ok)
    out = []
    for i in range(1, z.shape[0] - 1):
        if not (z[i] < z[i - 1] and z[i] < z[i + 1]):
            continue
        before = z[(t >= t[i] - KINK_SPAN_S) & (t < t[i])]
        after = z[(t > t[i]) & (t <= t[i] + KINK_SPAN_S)]
        if before.max() - z[i] < KINK_DEPTH_M or after.max() - z[i] < KINK_DEPTH_M:
            continue
        j0 = int(np.argmin(np.abs(t[:i] - (t[i] - KINK_SLOPE_S))))
        j1 = i + 1 + int(np.argmin(np.abs(t[i + 1:] - (t[i] + KINK_SLOPE_S))))
        if (z[j0] - z[i]) / (t[i] - t[j0]) >= KINK_SPEED_MPS and (z[j1] - z[i]) / (t[j1] - t[i]) >= KINK_SPEED_MPS:
            out.append(int(rows[i]))
    return out


def find_table(tracks: Sequence[PointTrack], *, what: str = "the flights") -> Table:
    """The table of a file of flights, found from their bounces (unbounded; ball centres at contact).

    Every kink of every track (`kink_indices`: bounces, and hits of a falling ball) is a
    candidate; those within `TABLE_BAND_M` of the candidates' median height are the table's
    bounces, and the table is the plane through them (`Table.fit`, ball centres a radius above
    the surface).

    Raises
    ------
    InsufficientDataError
        Fewer than `MIN_TABLE_BOUNCES` bounces, or bounces on one line.
    InvalidInputError
        The plane is tilted more than `MAX_TABLE_TILT_DEG` from the z axis: the file's z is not up.
    """
    pts = [tr.p_world[i] for tr in tracks for i in kink_indices(tr.t_s, tr.p_world[:, 2])]
    if len(pts) < MIN_TABLE_BOUNCES:
        raise InsufficientDataError(f"{what}: {len(pts)} bounces in {len(tracks)} shots to find the table from "
                                    f"(need {MIN_TABLE_BOUNCES}); is z up in this file? Or give the table: "
                                    "--table z=Z [m]")
    p = np.array(pts)
    near = np.abs(p[:, 2] - np.median(p[:, 2])) <= TABLE_BAND_M
    if near.sum() < MIN_TABLE_BOUNCES:
        raise InsufficientDataError(f"{what}: the bounces' heights scatter over {np.ptp(p[:, 2]):.2f} m; "
                                    f"fewer than {MIN_TABLE_BOUNCES} lie within {TABLE_BAND_M} m of their median")
    table = Table.fit(p[near], size_m=None, ball_centres=True, ball_radius_m=BALL_RADIUS_M)
    check_up(table, what=what)
    return table


def table_tilt_deg(table: Table) -> float:
    """The angle [deg] between the table's normal and the file's z axis."""
    return float(np.degrees(np.arccos(np.clip(table.normal[2], -1.0, 1.0))))


def check_up(table: Table, *, what: str = "the flights") -> None:
    """Refuse a table tilted more than `MAX_TABLE_TILT_DEG` from z (InvalidInputError): the flight physics
    takes gravity along -z of the file's frame."""
    tilt = table_tilt_deg(table)
    if tilt > MAX_TABLE_TILT_DEG:
        n = table.normal
        raise InvalidInputError(
            f"{what}: the table found from the bounces is tilted {tilt:.1f} deg from the z axis (normal "
            f"({n[0]:.3f}, {n[1]:.3f}, {n[2]:.3f})); estim takes the file's z as up (gravity along -z), and "
            f"a table within {MAX_TABLE_TILT_DEG:g} deg of level: rotate the points so that z points up")


def crossing_height(table: Table, z_cross_m: float | None) -> float:
    """`z_cross_m` [m] checked, or by default `CROSSING_HEIGHT_M` above the playing surface at the table's centre."""
    if z_cross_m is None:
        return float(table.point_m[2]) + CROSSING_HEIGHT_M
    return as_float(z_cross_m, "z_cross_m [m]")


def measured_events(track: PointTrack, z_cross_m: float = CROSSING_Z_M, table: Table | None = None) -> MeasuredEvents:
    """The first bounce on `table` (default `BUNDLED_TABLE`, the level z = 0 of the table-tennis data) and
    the rising crossing of z = `z_cross_m` [m] after it in a measured track."""
    if not isinstance(track, PointTrack):
        raise InvalidInputError(f"track must be an estim.PointTrack, got {type(track).__name__}")
    if table is not None and not isinstance(table, Table):
        raise InvalidInputError(f"table must be an estim Table or None, got {type(table).__name__}")
    z_cross_m = as_float(z_cross_m, "z_cross_m [m]")
    p = track.p_world
    table = BUNDLED_TABLE if table is None else table
    ib = first_bounce_index(p[:, 2], track.t_s, heights_above(table, p))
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
