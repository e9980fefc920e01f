"""`GatedTracker`: the causal driver every online backend shares, so none can break the policy.

A tracker is fed one frame at a time. Before it has a state, each frame goes to
the `RobustInitialiser`; once that finds a consensus the backend starts from it
(`_begin`). After that every frame is predicted (`_predict_position`), gated
(`gating.Gate`) and, for the rows that pass, handed to the backend (`_update`).
Refused runs and time gaps restart it (`gating.OutlierPolicy`). The backends
(filters in `backends/filter_tracker.py`, smoothers in `backends/smoother.py`)
only implement those hooks and `_state`.

Every estimate carries info["outliers_rejected"], info["reinitialised"],
info["n_missing"], info["n_updates"] and info["nis_mean"].
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from estim.ballistic.estimate import BallisticEstimate
from estim.ballistic.gating import Gate, GateResult, OutlierPolicy
from estim.ballistic.init import InitResult, RobustInitialiser
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.priors import ParamPrior
from estim.ballistic.sensors.base import Frame, SensorModel
from estim.errors import InvalidInputError
from estim.typing import BoolArray, FloatArray

FEW_FRAMES = 6   # fewer frames than the thesis's minimum (section 8.2) -> flag "few_frames"


class GatedTracker:
    """Initialiser, gate and restarts around a backend (module docstring).

    Subclasses implement `_begin(result, frames)`, `_predict_position(t_s)`,
    `_update(frame, rows, gate_nis)`, `_skip(t_s)` and `_state()`.
    """

    name: str

    def __init__(self, sensor: SensorModel, model: BallisticModel, layout: ParamLayout,
                 prior: ParamPrior | None, policy: OutlierPolicy) -> None:
        self.sensor, self.model, self.layout, self.prior, self.policy = sensor, model, layout, prior, policy
        self._gate = Gate(sensor, policy.gate_probability)
        self._point_gates = self._gate.gates
        self._allow_restarts = True
        self.reset()

    # ------------------------------------------------------------------ public
    def reset(self) -> None:
        """Forget everything: the next frame starts a new track."""
        self._initialiser = RobustInitialiser(self.model, self.layout, self.prior, self.policy.n_init_frames,
                                              self.policy.init_window, self.policy.gate_probability)
        self._window: list[Frame] = []          # frames offered to the initialiser
        self._refused: list[Frame] = []         # the current run of refused frames (a restart starts from them)
        self._started = False
        self._t_last: float | None = None
        self._t_last_measured: float | None = None
        self._t_first: float | None = None
        self._n_outliers = 0
        self._n_reinitialised = 0
        self._n_missing = 0
        self._n_used = 0
        self._nis: list[float] = []
        self._nis_sum = 0.0
        self._pending: tuple | None = None      # what the latest estimate is made of, until it is asked for
        self._estimate = None
        self._reset_backend()

    @property
    def estimate(self) -> BallisticEstimate | None:
        """The estimate after the latest frame (None before initialisation)."""
        return self._estimate

    @property
    def _estimate(self) -> BallisticEstimate | None:
        if self._pending is not None:
            self._estimate_value = self._build_estimate(*self._pending)
            self._pending = None
        return self._estimate_value

    @_estimate.setter
    def _estimate(self, value: BallisticEstimate | None) -> None:
        self._pending = None
        self._estimate_value = value

    @property
    def initialised(self) -> bool:
        return self._started

    @property
    def n_rejected(self) -> int:
        """Observations refused so far (gate and initialiser)."""
        return self._n_outliers + self._initialiser.n_refused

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
            The frame's measurement: (n, 2) pixels [px] for a `PixelModel` (NaN
            rows: a camera missed), (3,) point [m] for a `PointModel`.
        cov : array, shape (3, 3), optional
            The point's covariance [m^2] (`PointModel` only).
        """
        if isinstance(t_s, bool):
            raise InvalidInputError(f"t_s must be a number [s], got {t_s!r}")
        try:
            t = float(t_s)
        except (TypeError, ValueError):
            raise InvalidInputError(f"t_s must be a number [s], got {t_s!r}") from None
        if not math.isfinite(t):
            raise InvalidInputError(f"t_s must be finite, got {t_s!r}")
        if self._t_last is not None and t <= self._t_last:
            raise InvalidInputError(f"t_s must increase strictly between updates: got {t} after {self._t_last}")
        return self.step(Frame(t, self.sensor.check_frame(z), self.sensor.check_cov(cov)))

    def step(self, frame: Frame) -> BallisticEstimate | None:
        """`update` for a frame that is already checked."""
        self.advance(frame)
        return self._estimate

    def advance(self, frame: Frame) -> None:
        """`step` without building the estimate value (batch drivers read `estimate` once, at
        the end: the value of every frame is built only when asked for)."""
        t = frame.t_s
        self._t_last = t
        rows = self.sensor.rows(frame)
        if not rows.any():
            self._n_missing += 1
            if self._started and self._skip(t):
                x, P, t_state, extra = self._state()
                if not (np.isfinite(x).all() and np.isfinite(P).all()):
                    raise InvalidInputError(f"{self.name}: the state became non-finite (NaN or inf)")
                self._defer_estimate(x, P, t_state, extra)
            return
        if (self._started and self._allow_restarts and self._t_last_measured is not None
                and t - self._t_last_measured > self.policy.max_gap_s):
            self._new_throw()                                 # a gap: a new throw begins
        self._t_last_measured = t
        if not self._started:
            self._offer(frame)
            return
        p, P_pp = self._predict_position(t)
        if not (np.isfinite(p).all() and np.isfinite(P_pp).all()):
            self._numerical_restart(frame)
            return
        gate = self._gate_frame(frame, rows, p, P_pp)
        self._n_outliers += gate.n_refused
        nis = self._update(frame, gate.rows, gate.nis) if gate.accepted else None
        self._end_frame()
        x, P, t_state, extra = self._state()                 # read once: a smoother's marginal is not free
        if not (np.isfinite(x).all() and np.isfinite(P).all()):
            self._numerical_restart(frame)
            return
        if nis is not None:
            self._refused = []
            self._n_used += 1
            self._nis.append(float(nis))
            self._nis_sum += self._nis[-1]
        elif not gate.accepted:
            self._refused.append(frame)
            if len(self._refused) >= self.policy.max_refused_in_a_row and self._reinitialise():
                return
        self._defer_estimate(x, P, t_state, extra)

    # ------------------------------------------------------------------ policy
    def _offer(self, frame: Frame) -> None:
        point = self.sensor.point(frame)
        rows = self.sensor.rows(frame)
        if point is None and sum(bool(rows[g].all()) for g in self.sensor.groups) >= 2:
            self._n_outliers += 1               # seen by two or more cameras, yet no consistent point
        if self._initialiser.add(frame.t_s, point):
            self._window.append(frame)
            self._window = self._window[-self.policy.init_window:]
        result = self._initialiser.try_initialise()
        if result is not None:
            self._start(result)

    def _start(self, result: InitResult) -> None:
        times = set(result.inlier_times_s)
        frames = [f for f in self._window if f.t_s in times]
        self._n_outliers += result.n_outliers
        self._window = []
        self._t_first = result.t_first_s
        self._n_used = len(frames)
        self._refused = []
        self._started = True
        self._begin(result, frames)
        self._estimate = self._make_estimate()

    def _reinitialise(self) -> bool:
        """Start again from the refused frames after `max_refused_in_a_row` of them in a row.

        A gate that refuses every frame means the estimate, not the frames, is
        wrong (e.g. biased detections got in earlier and made it confident and
        off); without this it would never accept a measurement again. The old
        state is kept when the latest frames do not agree either.
        """
        if not self._allow_restarts:
            return False
        trial = RobustInitialiser(self.model, self.layout, self.prior, self.policy.n_init_frames,
                                  self.policy.init_window, self.policy.gate_probability)
        frames = []
        for f in self._refused:
            if trial.add(f.t_s, self.sensor.point(f)):
                frames.append(f)
        result = trial.try_initialise()
        if result is None:
            return False
        self._n_reinitialised += 1
        self._reset_backend()
        self._window = frames
        self._start(result)
        return True

    def _new_throw(self) -> None:
        """A new throw after a gap: start from scratch, keeping the counters."""
        self._n_reinitialised += 1
        self._reset_backend()
        self._initialiser.reset()
        self._window = []
        self._refused = []
        self._started = False
        self._estimate = None

    def _numerical_restart(self, frame: Frame) -> BallisticEstimate | None:
        """The backend's state became non-finite (e.g. a filter fed a noise far beyond its model):
        start again from this frame on, as after a gap, rather than return a broken estimate."""
        self._new_throw()
        self._offer(frame)
        return self._estimate

    # ------------------------------------------------------------------ estimates
    def _counters(self) -> tuple:
        """What an estimate's info and flags are made of, as they are now (cheap: a tuple)."""
        return (self.n_rejected, self._n_reinitialised, self._nis_sum, len(self._nis), self._n_missing,
                self._n_used, float(self._t_first))

    def _info(self, counters: tuple) -> dict[str, Any]:
        outliers, n_reinitialised, nis_sum, n_nis, n_missing, _, _ = counters
        return {"outliers_rejected": outliers, "n_rejected": outliers, "reinitialised": n_reinitialised,
                "nis_mean": nis_sum / n_nis if n_nis else math.nan, "n_updates": n_nis,
                "n_missing": n_missing, "gate_probability": self.policy.gate_probability}

    def _make_estimate(self, *, smoothed: bool = False) -> BallisticEstimate:
        x, P, t, extra = self._state()
        if not (np.isfinite(x).all() and np.isfinite(P).all()):
            raise InvalidInputError(f"{self.name}: the state became non-finite (NaN or inf)")
        return self._estimate_of(x, P, t, extra, smoothed=smoothed)

    def _estimate_of(self, x: FloatArray, P: FloatArray, t: float, extra: dict[str, Any], *,
                     smoothed: bool = False) -> BallisticEstimate:
        """The estimate of a finite state x, P (the callers check it)."""
        return self._build_estimate(*self._snapshot(x, P, t, extra, smoothed))

    def _defer_estimate(self, x: FloatArray, P: FloatArray, t: float, extra: dict[str, Any]) -> None:
        """Keep what the estimate of this frame is made of; `_estimate` builds it when asked.

        x and P may be the backend's own arrays: the filterpy filters and the
        smoothers replace theirs on every step instead of writing into them.
        """
        self._pending = self._snapshot(x, P, t, extra, False)

    def _snapshot(self, x: FloatArray, P: FloatArray, t: float, extra: dict[str, Any],
                  smoothed: bool) -> tuple:
        return x, P, t, extra, smoothed, self._counters()

    def _build_estimate(self, x: FloatArray, P: FloatArray, t: float, extra: dict[str, Any], smoothed: bool,
                        counters: tuple) -> BallisticEstimate:
        layout = self.layout
        info = self._info(counters)
        info.update(extra)
        info["smoothed"] = smoothed
        n_used, t_first = counters[5], counters[6]
        flags = ("few_frames",) if n_used < FEW_FRAMES else ()
        if counters[1]:
            flags += ("reinitialised",)
        P = 0.5 * (P + P.T)
        k = float(x[6]) if layout.drag else None
        spin = x[layout.spin_slice] if layout.spin else None
        return BallisticEstimate._of_checked(self.name, float(t), x[:6], P[:6, :6], self.model, k,
                                             P if layout.dim > 6 else None, t_first, n_used, info, flags, spin)

    # ------------------------------------------------------------------ backend hooks
    def _reset_backend(self) -> None:
        raise NotImplementedError

    def _begin(self, result: InitResult, frames: list[Frame]) -> None:
        raise NotImplementedError

    def _predict_position(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        raise NotImplementedError

    def _gate_frame(self, frame: Frame, rows: BoolArray, p: FloatArray, P_pp: FloatArray) -> GateResult:
        """Gate the frame against the predicted position (override to gate in another space)."""
        return self._gate.check(frame, rows, p, P_pp)

    def _update(self, frame: Frame, rows: BoolArray, gate_nis: float) -> float | None:
        """Use the gate-passed `rows`; return the update's NIS, or None if nothing was used."""
        raise NotImplementedError

    def _end_frame(self) -> None:
        """After a measured frame was gated (and used, if it passed)."""

    def _skip(self, t_s: float) -> bool:
        """A frame with no measurement: True when the state moved to `t_s` (filters predict
        through it), False when it stays at the last used frame (smoothers)."""
        return False

    def _state(self) -> tuple[FloatArray, FloatArray, float, dict[str, Any]]:
        raise NotImplementedError
