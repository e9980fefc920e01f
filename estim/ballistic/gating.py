"""The one outlier policy of every ballistic backend.

Gate: each new frame is tested against the prediction before any backend uses
it. With the predicted position p^- and its covariance P_pp^-, the measured rows
z of the frame have the innovation y = z - h(p^-) and S = H P_pp^- H^T + R
(H = dh/dp at p^-); the frame passes when the normalised innovation squared
NIS = y^T S^-1 y is within chi2.ppf(gate_probability, dof = len(z)). When it
fails and the frame holds several independent observations (cameras), the
observation with the largest NIS of its own is refused and the rest re-tested,
until what is left passes or nothing is left: one wild camera costs that
camera, not the frame.

The same test in point space (`Gate.check_point`), for backends that use the
frame as a triangulated point X^ with covariance R_X (the linear "kf"): the
pixel NIS splits exactly, for a linear h, into the point's innovation and the
triangulation's own residual,
    y^T S^-1 y = (X^ - p^-)^T (P_pp^- + R_X)^-1 (X^ - p^-) + chi2_reprojection,
with 3 + (2n - 3) = 2n dof (for a nonlinear h it agrees to first order). The
triangulation is needed for the update anyway, so the frame is gated for the
cost of one 3x3 solve; a frame that fails it goes through the pixel gate above,
which finds the camera to refuse.

Restarts (`OutlierPolicy`): `max_refused_in_a_row` refused frames in a row mean
the estimate, not the frames, is wrong (a confident, wrong filter refuses
every later frame): the backend starts again from the latest frames through
the initialiser. A gap of more than `max_gap_s` between measured frames is a new
throw: the backend starts again from scratch.

Every result reports `info["outliers_rejected"]` (observations refused here,
plus points the initialiser refused) and `info["reinitialised"]` (restarts).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estim.ballistic.init import DEFAULT_INIT_WINDOW, DEFAULT_N_INIT_FRAMES, InitResult
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.sensors.base import Frame, SensorModel, TriangulatedPoint, chi2_gates
from estim.errors import InvalidInputError
from estim.linalg import inv3_sym
from estim.typing import BoolArray, FloatArray
from estim.validation import as_float, as_int

DEFAULT_GATE_PROBABILITY = 0.9999
# A batch estimate from which more than this share of the observations was refused is flagged
# "many_outliers": the data it kept may be the wrong half, and its covariance only speaks for them.
MANY_OUTLIERS_SHARE = 0.25


MAX_POLICY_COUNT = 10_000   # frames: a consensus window or a run of refusals beyond any one flight's

@dataclass(frozen=True)
class OutlierPolicy:
    """How every backend treats doubtful measurements (module docstring).

    Parameters
    ----------
    gate_probability : float
        Of the chi-square gates, in (0, 1]; 1 disables gating.
    max_refused_in_a_row : int
        Refused frames in a row that make the backend start again (>= 1).
    max_gap_s : float
        A gap between measured frames longer than this [s] starts a new throw.
    n_init_frames : int
        Agreeing points the initialiser needs (>= 3).
    init_window : int
        Points the initialiser's consensus looks at.
    """

    gate_probability: float = DEFAULT_GATE_PROBABILITY
    max_refused_in_a_row: int = 3
    max_gap_s: float = 0.5
    n_init_frames: int = DEFAULT_N_INIT_FRAMES
    init_window: int = DEFAULT_INIT_WINDOW

    def __post_init__(self) -> None:
        p = as_float(self.gate_probability, "gate_probability")
        if not 0.0 < p <= 1.0:
            raise InvalidInputError(f"gate_probability must be in (0, 1] (1 = no gating), got {self.gate_probability!r}")
        for name, low in (("max_refused_in_a_row", 1), ("n_init_frames", 3), ("init_window", 3)):
            # the consensus looks at init_window frames: beyond MAX_POLICY_COUNT it would never finish
            object.__setattr__(self, name, as_int(getattr(self, name), name, min=low, max=MAX_POLICY_COUNT))
        g = as_float(self.max_gap_s, "max_gap_s", finite=False)
        if not g > 0.0:
            raise InvalidInputError(f"max_gap_s must be > 0 [s] (inf: never), got {self.max_gap_s!r}")
        object.__setattr__(self, "gate_probability", p)
        object.__setattr__(self, "max_gap_s", g)


@dataclass(frozen=True, eq=False, init=False)
class GateResult:
    """Which rows of a frame passed (`rows`), their NIS and dof, and how many observations were refused."""

    rows: BoolArray
    nis: float
    dof: int
    n_refused: int

    def __init__(self, rows: BoolArray, nis: float, dof: int, n_refused: int) -> None:
        # what the generated __init__ of a frozen dataclass stores, without its object.__setattr__
        # per field: the gate makes one per frame
        d = self.__dict__
        d["rows"], d["nis"], d["dof"], d["n_refused"] = rows, nis, dof, n_refused

    @property
    def accepted(self) -> bool:
        return self.dof > 0


class Gate:
    """The chi-square innovation gate of `OutlierPolicy` for one sensor model."""

    def __init__(self, sensor: SensorModel, gate_probability: float) -> None:
        self.sensor = sensor
        self.gates = chi2_gates(gate_probability, range(sensor.dim + 1))

    def check(self, frame: Frame, rows: BoolArray, p_pred: FloatArray, P_pp: FloatArray) -> GateResult:
        """Gate the measured `rows` of `frame` against the predicted position p_pred (3,), cov P_pp (3, 3)."""
        sensor = self.sensor
        z = sensor.flat(frame)
        hx, H = sensor.h_and_jacobian(p_pred)
        R_full = sensor.noise_cov(frame, np.ones(sensor.dim, bool)) if _has_full_cov(frame, rows) else None
        if R_full is None and rows.all():                     # the common case, without the index copies
            value = nis(z - hx, H @ P_pp @ H.T + sensor.noise_cov(frame, rows))
            if value <= self.gates[sensor.dim]:
                return GateResult(rows, value, sensor.dim, 0)
        rows = rows.copy()
        n_refused = 0
        while rows.any():
            value = nis(z[rows] - hx[rows], H[rows] @ P_pp @ H[rows].T + _R(sensor, frame, rows, R_full))
            dof = int(rows.sum())
            if value <= self.gates[dof]:
                return GateResult(rows, value, dof, n_refused)
            groups = [g for g in sensor.groups if rows[g].all()]
            if len(groups) <= 1:
                break
            worst = max(groups, key=lambda g: nis(z[g] - hx[g], H[g] @ P_pp @ H[g].T
                                                   + _R(sensor, frame, _mask(sensor.dim, g), R_full)))
            rows[worst] = False
            n_refused += 1
        return GateResult(np.zeros_like(rows), math.inf, 0, n_refused + 1)


    def check_point(self, point: TriangulatedPoint, rows: BoolArray, p_pred: FloatArray,
                    P_pp: FloatArray) -> GateResult | None:
        """The gate in point space (module docstring) for the frame's `rows` triangulated
        as `point`; None when the frame fails it (then `check` decides which rows go)."""
        value = nis3_between(point.p_world, p_pred, P_pp, point.R) + point.chi2
        dof = 3 + point.dof
        return GateResult(rows, value, dof, 0) if value <= self.gates[dof] else None


def nis3(y: FloatArray, S: FloatArray) -> float:
    """`nis` of a 3-vector, with S inverted in scalar arithmetic (`estim.linalg`: this runs on
    every frame of the point filter)."""
    y0, y1, y2 = y.tolist()
    (a, b, c), (_, d, e), (_, _, f) = S.tolist()
    return _nis3(y0, y1, y2, a, b, c, d, e, f)


_F64 = np.dtype(np.float64)


def nis3_between(z: FloatArray, p: FloatArray, P: FloatArray, R: FloatArray) -> float:
    """``nis3(z - p, P + R)``: the NIS of a point z (3,) of covariance R (3, 3) against p (3,) of
    covariance P (3, 3). For float64 arrays the differences and sums are taken in scalars (the
    same IEEE operations as numpy's, so the same number, without four small array operations)."""
    if not (type(z) is np.ndarray and type(p) is np.ndarray and type(P) is np.ndarray and type(R) is np.ndarray
            and z.dtype is _F64 and p.dtype is _F64 and P.dtype is _F64 and R.dtype is _F64
            and z.shape == p.shape == (3,) and P.shape == R.shape == (3, 3)):
        return nis3(z - p, P + R)
    z0, z1, z2 = z.tolist()
    p0, p1, p2 = p.tolist()
    (a, b, c), (_, d, e), (_, _, f) = P.tolist()
    (ra, rb, rc), (_, rd, re), (_, _, rf) = R.tolist()
    return _nis3(z0 - p0, z1 - p1, z2 - p2, a + ra, b + rb, c + rc, d + rd, e + re, f + rf)


def _nis3(y0: float, y1: float, y2: float, a: float, b: float, c: float, d: float, e: float, f: float) -> float:
    """`nis3` of y = (y0, y1, y2) and the symmetric S of upper triangle a, b, c, d, e, f."""
    inv = inv3_sym(a, b, c, d, e, f)
    if inv is None:
        return math.inf
    i00, i01, i02, i11, i12, i22 = inv
    value = (i00 * y0 * y0 + i11 * y1 * y1 + i22 * y2 * y2
             + 2.0 * (i01 * y0 * y1 + i02 * y0 * y2 + i12 * y1 * y2))
    return value if math.isfinite(value) and value >= 0.0 else math.inf


def _mask(dim: int, idx: np.ndarray) -> BoolArray:
    m = np.zeros(dim, bool)
    m[idx] = True
    return m


def _has_full_cov(frame: Frame, rows: BoolArray) -> bool:
    return frame.cov is not None and bool(rows.all())


def _R(sensor: SensorModel, frame: Frame, rows: BoolArray, R_full: FloatArray | None) -> FloatArray:
    return R_full[np.ix_(rows, rows)] if R_full is not None else sensor.noise_cov(frame, rows)


def nis(y: FloatArray, S: FloatArray) -> float:
    """NIS = y^T S^-1 y; inf when the innovation or S is not finite (e.g. behind a camera)."""
    if not (np.isfinite(y).all() and np.isfinite(S).all()):
        return math.inf
    try:
        value = float(y @ np.linalg.solve(S, y))
    except np.linalg.LinAlgError:
        return math.inf
    return value if math.isfinite(value) else math.inf


def gate_against_start(sensor: SensorModel, frames: list[Frame], rows: list[BoolArray], model: BallisticModel,
                       layout: ParamLayout, start: InitResult, gate_probability: float) -> tuple[list[BoolArray], int]:
    """The batch side of the one outlier policy: each frame's rows gated (`Gate.check`) against
    the consensus start carried to the frame, with its covariance.

    The consensus (`init.RobustInitialiser`) agrees on a minimal set of frames; a batch solve
    started from all frames at once can settle on whichever half of the data dominates, and
    its kernel or gate then keeps that half. Gating against the consensus first keeps the
    frames that agree with it, as the online trackers do. Returns the kept rows per frame and
    the number of observations refused.
    """
    gate = Gate(sensor, gate_probability)
    out: list[BoolArray] = []
    n_refused = 0
    for frame, r in zip(frames, rows):
        if not r.any():
            out.append(r)
            continue
        x, Phi = model.propagate_state_jacobian(start.x, frame.t_s - start.t_ref_s, layout)
        J = Phi[:3]
        result = gate.check(frame, r, x[:3], J @ start.P @ J.T)
        out.append(result.rows if result.accepted else np.zeros_like(r))
        n_refused += result.n_refused
    return out, n_refused


def outlier_flags(n_refused: int, n_observations: int) -> tuple[tuple[str, ...], float]:
    """("many_outliers",) when more than `MANY_OUTLIERS_SHARE` of the observations were refused,
    and the refused share."""
    share = n_refused / n_observations if n_observations else 0.0
    return (("many_outliers",) if share > MANY_OUTLIERS_SHARE else ()), share


INCONSISTENT_SIGMAS = 20.0      # the "inconsistent" flag: chi-square this many sigmas over its dof


def chi2_inconsistent(chi2: float, dof: int) -> bool:
    """A fit far beyond what the noise explains: its chi-square over its degrees of freedom by
    more than `INCONSISTENT_SIGMAS` standard deviations (sqrt(2 dof)); NaN counts as beyond.
    The rule of every batch method's "inconsistent" flag (`backends.smoother`, `baselines`)."""
    dof = max(int(dof), 1)
    return not chi2 <= dof + INCONSISTENT_SIGMAS * math.sqrt(2.0 * dof)
