"""`Tracker`: a causal estimator assembled from parts (`parts`), as Stone Soup assembles its trackers.

    tracker = Tracker(sensor, Motion(model, layout, prior), FilterBackend("ukf", sensor, motion))
    for t_s, z in frames:
        est = tracker.update(t_s, z)       # None until the initiator finds a start

A tracker is fed one frame at a time. Before it has a state, each frame's 3-D point
goes to the `Initiator`; once that finds a consensus the `Backend` begins from it.
After that every frame is predicted (``backend.predict``), gated (`Gater`) and, for
the rows that pass, handed to the backend (``backend.update``). The `Restarts`
policy says when refused runs and gaps start it again. The tracker holds only this
sequence and the counters every estimate reports: info["outliers_rejected"],
info["reinitialised"], info["n_missing"], info["n_updates"] and info["nis_mean"].
"""

from __future__ import annotations

import abc
import math
from typing import Any

import numpy as np

from estim.ballistic.estimate import Anchor, BallisticEstimate
from estim.ballistic.gating import Gate, OutlierPolicy
from estim.ballistic.init import InitResult, RobustInitialiser
from estim.ballistic.init_pixels import MAX_WINDOW, PixelInitialiser
from estim.ballistic.models import MAX_PROPAGATION_S
from estim.ballistic.parts import Backend, Gater, Initiator, Motion, RestartPolicy, Restarts
from estim.ballistic.sensors import PixelModel
from estim.ballistic.sensors.base import Frame, SensorModel, sensor_model
from estim.errors import EstimError, InvalidInputError
from estim.typing import BoolArray, FloatArray
from estim.validation import as_float

FEW_FRAMES = 6   # fewer frames than the thesis's minimum (section 8.2) -> flag "few_frames"
_F64 = np.dtype(np.float64)


def default_initiator(motion: Motion, policy: OutlierPolicy, sensor: object = None) -> Initiator:
    """The shipped initiator: the minimal-set consensus of `init` with the policy's settings; for
    one camera, the start from pixels alone of `init_pixels`."""
    if is_monocular(sensor):
        return PixelInitialiser(sensor, motion.model, motion.layout, motion.prior, policy.n_init_frames,
                                policy.gate_probability)
    return RobustInitialiser(motion.model, motion.layout, motion.prior, policy.n_init_frames, policy.init_window,
                             policy.gate_probability)


def is_monocular(sensor: object) -> bool:
    """A pixel sensor of one camera: its frames give no 3-D point."""
    return isinstance(sensor, PixelModel) and sensor.n_cameras == 1


def default_restarts(policy: OutlierPolicy) -> RestartPolicy:
    """The shipped restart policy with the policy's settings."""
    return RestartPolicy(policy.max_refused_in_a_row, policy.max_gap_s)


class Tracker(metaclass=abc.ABCMeta):   # ABCMeta for `__subclasshook__` (docstring)
    """A causal estimator: sensor, motion and backend, with an initiator, a gater and restarts.

    ``isinstance(x, Tracker)`` is True for any causal estimator (``update``, ``estimate``,
    ``reset``: `registry.CausalEstimator`), e.g. `registry.BatchTracker`.

    Parameters
    ----------
    sensor : SensorModel
        Reads each frame (`estim.PixelModel`, `estim.PointModel` or a user's own).
    motion : Motion
        The flight physics: known and estimated parameters, priors.
    backend : Backend
        The estimator proper (`FilterBackend`, `SmootherBackend` or a user's own).
    initiator : Initiator, optional
        Default: `init.RobustInitialiser` with the settings of `policy`.
    gater : Gater, optional
        Default: `gating.Gate` at ``policy.gate_probability``.
    restarts : Restarts, optional
        Default: `parts.RestartPolicy` with the settings of `policy`; `parts.NO_RESTARTS`
        for one unbroken run.
    policy : OutlierPolicy
        The settings the default parts are built with.
    """

    def __init__(self, sensor: SensorModel, motion: Motion, backend: Backend, *, initiator: Initiator | None = None,
                 gater: Gater | None = None, restarts: Restarts | None = None,
                 policy: OutlierPolicy = OutlierPolicy()) -> None:
        if not isinstance(motion, Motion):
            raise InvalidInputError(f"motion must be an estim.ballistic.Motion, got {type(motion).__name__}")
        if not isinstance(policy, OutlierPolicy):
            raise InvalidInputError(f"policy must be an estim.ballistic.OutlierPolicy, got {type(policy).__name__}")
        for part, protocol in ((backend, Backend), (initiator, Initiator), (gater, Gater), (restarts, Restarts)):
            if part is not None and not isinstance(part, protocol):
                raise InvalidInputError(f"{type(part).__name__} is not a {protocol.__name__}: it lacks "
                                        f"{', '.join(_missing(part, protocol))} (see estim.ballistic.parts)")
        sensor = sensor_model(sensor)
        self.sensor, self.motion, self.backend, self.policy = sensor, motion, backend, policy
        self.initiator = initiator if initiator is not None else default_initiator(motion, policy, sensor)
        self.gater = gater if gater is not None else Gate(sensor, policy.gate_probability)
        self.restarts = restarts if restarts is not None else default_restarts(policy)
        self.name = motion.method_name(backend.name)
        self.reset()

    @classmethod
    def __subclasshook__(cls, other: type) -> bool:
        if cls is Tracker and all(any(m in base.__dict__ for base in other.__mro__)
                                  for m in ("update", "estimate", "reset")):
            return True
        return NotImplemented

    # ------------------------------------------------------------------ public
    @property
    def method(self) -> str:
        """The estimator's name ``<backend>[_drag][_spin]`` (passes back in as ``method=``)."""
        return self.name

    def reset(self) -> None:
        """Forget everything: the next frame starts a new track."""
        self.initiator.reset()
        self._window: list[Frame] = []          # frames offered to the initiator
        self._refused: list[Frame] = []         # the current run of refused frames (a restart starts from them)
        self._started = False
        self._t_last: float | None = None
        self._t_last_measured: float | None = None
        self._t_first: float | None = None
        self._n_outliers = 0
        self._init_refused_at_reset = self.initiator.n_refused
        self._n_reinitialised = 0
        self._n_missing = 0
        self._n_used = 0
        self._nis: list[float] = []
        self._nis_sum = 0.0
        self._pending: tuple | None = None      # what the latest estimate is made of, until it is asked for
        self._estimate_value: BallisticEstimate | None = None
        self._anchors: tuple[Anchor, ...] = ()     # the state before each bounce (estimate.Anchor)
        self._previous: tuple[tuple[FloatArray, FloatArray, float], ...] = ()   # the last two states
        self.backend.reset()

    @property
    def estimate(self) -> BallisticEstimate | None:
        """The estimate after the latest frame (None before initialisation)."""
        if self._pending is not None:
            self._estimate_value = self._build_estimate(*self._pending)
            self._pending = None
        return self._estimate_value

    def _set_estimate(self, value: BallisticEstimate | None) -> None:
        self._pending = None
        self._estimate_value = value

    @property
    def initialised(self) -> bool:
        return self._started

    @property
    def t_first_s(self) -> float | None:
        """Time of the first frame of the current run [s] (None before initialisation)."""
        return self._t_first

    @property
    def n_rejected(self) -> int:
        """Observations refused so far (gate and initiator)."""
        return self._n_outliers + self.initiator.n_refused - self._init_refused_at_reset

    @property
    def nis(self) -> tuple[float, ...]:
        """NIS of every accepted update, in order."""
        return tuple(self._nis)

    def update(self, t_s: Any, z: Any, cov: Any = None) -> BallisticEstimate | None:
        """Feed one frame and return the estimate after it (None until initialised).

        Parameters
        ----------
        t_s : float
            Frame time [s], strictly after the previous frame's.
        z : array
            The frame's measurement as the sensor reads it: (n, 2) pixels [px] for a
            `PixelModel` (NaN rows: a camera missed), (3,) point [m] for a `PointModel`.
        cov : array, shape (3, 3), optional
            The point's covariance [m^2] (`PointModel` only).
        """
        if type(t_s) is float or type(t_s) is np.float64:
            t = float(t_s)                                    # fast path: a finite float needs no more checks
            if not math.isfinite(t):
                t = as_float(t_s, "t_s")                      # raises, with the message
        else:
            t = as_float(t_s, "t_s")
        if self._t_last is not None and t <= self._t_last:
            raise InvalidInputError(f"t_s must increase strictly between updates: got {t} after {self._t_last}")
        return self.step(Frame(t, self.sensor.check_frame(z), self.sensor.check_cov(cov)))

    def step(self, frame: Frame) -> BallisticEstimate | None:
        """`update` for a frame that is already checked."""
        self.advance(frame)
        return self.estimate

    def advance(self, frame: Frame) -> None:
        """`step` without building the estimate value (batch drivers read `estimate` once, at
        the end: the value of every frame is built only when asked for)."""
        t = frame.t_s
        self._t_last = t
        backend = self.backend
        rows = self.sensor.rows(frame)
        if not _any(rows):
            self._n_missing += 1
            if self._started and not self._throw_over(t) and self._coasted(t):
                x, P, t_state, extra = backend.state()
                if _all_finite(x, P):          # else diverged without data: the estimate is held
                    self._defer_estimate(x, P, t_state, extra)
            return
        if self._throw_over(t):
            if self._started:
                self._new_throw()                             # a gap: a new throw begins
            else:                                             # the frames before it were another throw's
                self.initiator.reset()
                self._window = []
        previous, self._t_last_measured = self._t_last_measured, t
        if not self._started:
            self._offer(frame)
            return
        if previous is not None and abs(t - previous) > MAX_PROPAGATION_S:
            self._numerical_restart(frame)                    # no flight carries that far (restarts off)
            return
        try:
            p, P_pp = backend.predict(t)
            if not _all_finite(p, P_pp):
                self._numerical_restart(frame)
                return
            gate, point = self._gate_frame(frame, rows, p, P_pp)
            self._n_outliers += gate.n_refused
            accepted = gate.accepted
            nis = backend.update(frame, gate.rows, gate.nis, point) if accepted else None
        except np.linalg.LinAlgError:          # a covariance no longer positive definite (a UKF's sigma points)
            self._numerical_restart(frame)
            return
        except ValueError as exc:              # filterpy on diverged sigma points: "must not contain infs or NaNs"
            if isinstance(exc, EstimError):
                raise
            self._numerical_restart(frame)
            return
        backend.end_frame()
        x, P, t_state, extra = backend.state()                # read once: a smoother's marginal is not free
        if not _all_finite(x, P):
            self._numerical_restart(frame)
            return
        if nis is not None:
            if self._refused:
                self._refused = []
            self._n_used += 1
            value = float(nis)
            self._nis.append(value)
            self._nis_sum += value
        elif not accepted:
            self._refused.append(frame)
            if self.restarts.after_refused(len(self._refused)) and self._reinitialise():
                return
        self._defer_estimate(x, P, t_state, extra)

    def refine(self, iterations: int = 1) -> BallisticEstimate | None:
        """Iterations of the backend without new data, for a backend that offers them
        (``backend.refine``; the GTSAM smoothers: Gauss-Newton steps onto the optimum)."""
        refine = getattr(self.backend, "refine", None)
        if refine is None:
            raise InvalidInputError(f"the {self.backend.name!r} backend has no refine step")
        from estim.validation import as_int

        iterations = as_int(iterations, "iterations", min=0, max=100)
        if not self._started:
            return None
        refine(iterations)
        self._set_estimate(self.estimate_from(*self.backend.state()))
        return self.estimate

    def estimate_from(self, x: FloatArray, P: FloatArray, t_s: float, extra: dict[str, Any] | None = None, *,
                      smoothed: bool = False) -> BallisticEstimate:
        """The estimate of the state x, P at t_s, with this tracker's counters and flags."""
        if not (np.isfinite(x).all() and np.isfinite(P).all()):
            raise InvalidInputError(f"{self.name}: the state is non-finite (NaN or inf)")
        return self._build_estimate(x, P, t_s, extra or {}, smoothed, self._counters())

    # ------------------------------------------------------------------ policy
    def _gate_frame(self, frame: Frame, rows: BoolArray, p: FloatArray, P_pp: FloatArray):
        """Gate the frame; a point backend's frame is gated as its 3-D point first, and the
        point kept for the update (`gating` explains why the two tests agree)."""
        if self.backend.point_updates:
            point = self.sensor.point(frame, rows)
            if point is not None:
                gate = self.gater.check_point(point, rows, p, P_pp)
                if gate is not None:
                    return gate, point
        return self.gater.check(frame, rows, p, P_pp), None

    def _offer(self, frame: Frame) -> None:
        if getattr(self.initiator, "takes_frames", False):
            if self.initiator.add_frame(frame):
                self._window.append(frame)
                self._window = self._window[-MAX_WINDOW:]
            result = self.initiator.try_initialise()
            if result is not None:
                self._start(result)
            return
        point = self.sensor.point(frame)
        rows = self.sensor.rows(frame)
        if point is None and sum(bool(rows[g].all()) for g in self.sensor.groups) >= 2:
            self._n_outliers += 1               # seen by two or more cameras, yet no consistent point
        if self.initiator.add(frame.t_s, point):
            self._window.append(frame)
            self._window = self._window[-self.policy.init_window:]
        result = self.initiator.try_initialise()
        if result is not None:
            self._start(result)

    def _throw_over(self, t_s: float) -> bool:
        """Whether the restart policy's gap has passed since the last measured frame: the throw is
        over (its next detection starts a new one), so its estimate is held, not carried on."""
        return self._t_last_measured is not None and self.restarts.after_gap(t_s - self._t_last_measured)

    def _coasted(self, t_s: float) -> bool:
        """Predict the backend through a frame without detections; False (the estimate held) when it
        cannot be carried that far: beyond the model's horizon, or diverging (a filter's drag sigma
        points below zero grow without bound over a minute of coasting)."""
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                return bool(self.backend.coast(t_s))
        except (ValueError, np.linalg.LinAlgError):
            return False

    def _start(self, result: InitResult) -> None:
        times = set(result.inlier_times_s)
        frames = [f for f in self._window if f.t_s in times]
        self._n_outliers += result.n_outliers
        self._window = []
        self._anchors, self._previous = (), ()
        self._t_first = result.t_first_s
        self._n_used = len(frames)
        self._refused = []
        self._started = True
        self.backend.begin(result, frames)
        self._set_estimate(self.estimate_from(*self.backend.state()))

    def _reinitialise(self) -> bool:
        """Start again from the refused frames after the restart policy says so.

        A gate that refuses every frame means the estimate, not the frames, is
        wrong (e.g. biased detections got in earlier and made it confident and
        off); without this it would never accept a measurement again. The old
        state is kept when the latest frames do not agree either.
        """
        trial = self.initiator.fresh()
        frames = []
        takes_frames = getattr(trial, "takes_frames", False)
        for f in self._refused:
            if trial.add_frame(f) if takes_frames else trial.add(f.t_s, self.sensor.point(f)):
                frames.append(f)
        result = trial.try_initialise()
        if result is None:
            return False
        self._n_reinitialised += 1
        self.backend.reset()
        self._window = frames
        self._start(result)
        return True

    def _new_throw(self) -> None:
        """A new throw after a gap: start from scratch, keeping the counters."""
        self._n_reinitialised += 1
        self.backend.reset()
        self.initiator.reset()
        self._window = []
        self._refused = []
        self._started = False
        self._set_estimate(None)

    def _numerical_restart(self, frame: Frame) -> None:
        """The backend's state became non-finite (e.g. a filter fed a noise far beyond its model):
        start again from this frame on, as after a gap, rather than return a broken estimate."""
        self._new_throw()
        self._offer(frame)

    # ------------------------------------------------------------------ estimates
    def _counters(self) -> tuple:
        """What an estimate's info and flags are made of, as they are now (cheap: a tuple)."""
        return (self.n_rejected, self._n_reinitialised, self._nis_sum, len(self._nis), self._n_missing,
                self._n_used, float(self._t_first), self._anchors)

    def _defer_estimate(self, x: FloatArray, P: FloatArray, t: float, extra: dict[str, Any]) -> None:
        """Keep what the estimate of this frame is made of; `estimate` builds it when asked.

        x and P may be the backend's own arrays: the shipped backends replace theirs on
        every step instead of writing into them.
        """
        self._note_bounce(x, P, t)
        self._pending = (x, P, t, extra, False, self._counters())

    def _note_bounce(self, x: FloatArray, P: FloatArray, t: float) -> None:
        """Keep an anchor when the ball bounced since the previous state (`Table.bounced_between`). The anchor is the state
        of the frame before the previous one: the previous state's prediction may already have
        straddled the contact (a UKF's sigma points bounce or not, and its mean velocity mixes
        the two), the one before that was a full frame from it."""
        table = self.motion.model.table
        if table is None:
            return
        history = self._previous
        if history and history[-1][2] < t and table.bounced_between(history[-1][0][3:6], x[3:6]):
            a = history[0]
            self._anchors = self._anchors + (Anchor(a[2], np.array(a[0]), np.array(a[1])),)
        self._previous = (history + ((x, P, t),))[-2:]

    def _build_estimate(self, x: FloatArray, P: FloatArray, t: float, extra: dict[str, Any], smoothed: bool,
                        counters: tuple) -> BallisticEstimate:
        layout = self.motion.layout
        outliers, n_reinitialised, nis_sum, n_nis, n_missing, n_used, t_first, anchors = counters
        info = {"outliers_rejected": outliers, "n_rejected": outliers, "reinitialised": n_reinitialised,
                "nis_mean": nis_sum / n_nis if n_nis else math.nan, "n_updates": n_nis,
                "n_missing": n_missing, "gate_probability": self.policy.gate_probability}
        if extra:
            info.update(extra)
            time_offsets = info.pop("time_offsets", None)
        else:
            time_offsets = None
        info["smoothed"] = smoothed
        flags = ("few_frames",) if n_used < FEW_FRAMES else ()
        if n_reinitialised:
            flags += ("reinitialised",)
        if not (layout.drag or layout.spin) and type(x) is np.ndarray and type(P) is np.ndarray and x.shape == (6,) \
                and P.shape == (6, 6) and x.dtype is _F64 and P.dtype is _F64:
            P = P + P.T                                      # the symmetric part, as below: fresh arrays
            P *= 0.5
            return BallisticEstimate.of_checked(self.name, float(t), x.copy(), P, self.motion.model, None, None,
                                                 t_first, n_used, info, flags, None,
                                                 tuple(a for a in anchors if a.t_s <= t) if anchors else (),
                                                 time_offsets, fresh=True)
        P = 0.5 * (P + P.T)
        k = float(x[6]) if layout.drag else None
        spin = x[layout.spin_slice] if layout.spin else None
        return BallisticEstimate.of_checked(self.name, float(t), x[:6], P[:6, :6], self.motion.model, k,
                                             P if layout.dim > 6 else None, t_first, n_used, info, flags, spin,
                                             tuple(a for a in anchors if a.t_s <= t), time_offsets)


def _any(rows: BoolArray) -> bool:
    """``rows.any()``: through a list for a bool array (a numpy reduction costs a microsecond)."""
    if type(rows) is np.ndarray and rows.dtype == np.bool_:
        return any(rows.tolist())
    return bool(rows.any())


def _all_finite(a: FloatArray, b: FloatArray) -> bool:
    """Whether every entry of a and b is finite. A float sum of finite numbers is finite unless
    it overflows, and one non-finite entry makes it non-finite; a non-finite sum is decided
    entry by entry (cheaper than two numpy reductions on the small arrays of a frame)."""
    if (type(a) is np.ndarray and type(b) is np.ndarray and a.dtype is _F64 and b.dtype is _F64
            and a.ndim == 1 and b.ndim == 2 and math.isfinite(sum(a.tolist()) + sum(map(sum, b.tolist())))):
        return True                                           # (lists: no copy of a strided view)
    return bool(np.isfinite(a).all() and np.isfinite(b).all())


def _missing(part: object, protocol: type) -> list[str]:
    """The members of `protocol` that `part` lacks."""
    members = [m for m in dir(protocol) if not m.startswith("_")] + list(getattr(protocol, "__annotations__", {}))
    return sorted({m for m in members if not hasattr(part, m)}) or ["(nothing: check the signatures)"]
