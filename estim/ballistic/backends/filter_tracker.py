"""The filterpy filters as trackers (`FilterTracker`) and over whole tracks (`estimate_filter`).

The initialiser, the gate and the restarts are `tracking.GatedTracker`'s; this
module only starts a filter from the consensus (`_begin`), predicts it to each
frame, and updates it with the rows the gate passed. Batch use runs the same
tracker over every frame; "kf" then smooths with filterpy's `rts_smoother`
and returns the smoothed state at the first frame used (restarts are off for
it: RTS needs one unbroken run).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from estim.ballistic.backends.kalman import EkfBackend, KfBackend, UkfBackend
from estim.ballistic.estimate import BallisticEstimate
from estim.ballistic.gating import GateResult, OutlierPolicy
from estim.ballistic.init import InitResult, insufficient_data
from estim.ballistic.models import BallisticModel, ParamLayout, check_process_noise
from estim.ballistic.priors import ParamPrior
from estim.ballistic.sensors.base import Frame, SensorModel
from estim.ballistic.tracking import GatedTracker
from estim.errors import InvalidInputError
from estim.typing import BoolArray, FloatArray

FILTERS = ("kf", "ekf", "ukf")


class FilterTracker(GatedTracker):
    """A causal filterpy filter over a stream of frames.

    Parameters
    ----------
    sensor : SensorModel
        `PixelModel` or `PointModel`.
    backend : {"kf", "ekf", "ukf"}
        See `backends.kalman`.
    model : BallisticModel
        Gravity, drag, spin ("kf": gravity only).
    layout : ParamLayout
        Parameters estimated in the state ("ekf", "ukf").
    prior : ParamPrior or None
        Their priors (default `priors.DEFAULT_PRIOR`).
    process_noise_q : float
        Spectral density of white acceleration noise [m^2/s^3] per axis (0: none).
    policy : OutlierPolicy
        Gate, restarts and initialiser settings.
    """

    def __init__(self, sensor: SensorModel, backend: str = "ukf", *, model: BallisticModel = BallisticModel(),
                 layout: ParamLayout = ParamLayout(), prior: ParamPrior | None = None,
                 process_noise_q: float = 0.0, policy: OutlierPolicy = OutlierPolicy()) -> None:
        if backend not in FILTERS:
            raise InvalidInputError(f"backend must be one of {', '.join(FILTERS)}, got {backend!r}")
        if backend == "kf" and not (model.is_linear and layout.dim == 6):
            raise InvalidInputError("the 'kf' is linear: it takes neither drag nor spin; use 'ekf' or 'ukf'")
        self.backend = backend
        self.name = backend + layout.suffix
        self._q = check_process_noise(process_noise_q)
        self._record = False
        super().__init__(sensor, model, layout, prior, policy)

    @property
    def method(self) -> str:
        return self.name

    def _reset_backend(self) -> None:
        self._filter: KfBackend | EkfBackend | UkfBackend | None = None
        self._gated_point = None
        self._t_state: float | None = None

    def _begin(self, result: InitResult, frames: list[Frame]) -> None:
        args = (result.x, result.P, self.model, self._q, self.sensor)
        if self.backend == "kf":
            self._filter = KfBackend(*args, self._record)
        elif self.backend == "ekf":
            self._filter = EkfBackend(*args, self.layout)
        else:
            self._filter = UkfBackend(*args, self.layout)
        self._t_state = result.t_ref_s

    def _predict_position(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        self._filter.predict(t_s - self._t_state)
        self._t_state = t_s
        return self._filter.position()

    def _gate_frame(self, frame: Frame, rows: BoolArray, p: FloatArray, P_pp: FloatArray) -> GateResult:
        """The "kf" uses the frame as a triangulated point: gate it in point space first
        (`Gate.check_point`), and keep the point for the update."""
        self._gated_point = None
        if self.backend == "kf":
            point = self.sensor.point(frame, rows)
            if point is not None:
                gate = self._gate.check_point(point, rows, p, P_pp)
                if gate is not None:
                    self._gated_point = point
                    return gate
        return self._gate.check(frame, rows, p, P_pp)

    def _update(self, frame: Frame, rows: BoolArray, gate_nis: float) -> float | None:
        if self._gated_point is not None:                    # the gate's NIS is the point's plus its own chi2
            return self._filter.update(frame, rows, self._gated_point, gate_nis - self._gated_point.chi2)
        return self._filter.update(frame, rows)

    def _skip(self, t_s: float) -> bool:
        """A frame with no detection: the filter is predicted through it."""
        self._predict_position(t_s)
        self._end_frame()
        return True

    def _end_frame(self) -> None:
        if isinstance(self._filter, KfBackend):
            self._filter.end_step()

    def _state(self) -> tuple[FloatArray, FloatArray, float, dict[str, Any]]:
        x, P = self._filter.state()
        return x, P, self._t_state, {}

    def smoothed_estimate(self) -> BallisticEstimate:
        """RTS-smoothed state at the first frame used ("kf" run with recording on)."""
        assert isinstance(self._filter, KfBackend) and self._record
        x, P = self._filter.smoothed_first()
        if not (np.isfinite(x).all() and np.isfinite(P).all()):
            raise InvalidInputError(f"{self.name}: the smoothed state is non-finite (NaN or inf)")
        at_start = self._estimate_of(x, P, self._filter_start, {}, smoothed=True)
        # Back from the filter's start (the last init frame) to the first init
        # frame through the model; the init fit assumed no process noise there.
        x_first, P_first = at_start.state_at(self._t_first)
        return BallisticEstimate(self.name, self._t_first, x_first, P_first, self.model,
                                 t_first_s=self._t_first, n_frames=at_start.n_frames,
                                 info=dict(at_start.info), flags=at_start.flags)

    def _start(self, result: InitResult) -> None:
        self._filter_start = result.t_ref_s
        super()._start(result)


def estimate_filter(
    sensor: SensorModel,
    track: object,
    backend: str = "kf",
    *,
    model: BallisticModel = BallisticModel(),
    layout: ParamLayout = ParamLayout(),
    prior: ParamPrior | None = None,
    process_noise_q: float = 0.0,
    policy: OutlierPolicy = OutlierPolicy(),
    smooth: bool = True,
) -> BallisticEstimate:
    """Run a filter over a whole track.

    Parameters
    ----------
    sensor, backend, model, layout, prior, process_noise_q, policy
        As for `FilterTracker`.
    track : PixelTrack or PointTrack
        The sensor's track.
    smooth : bool
        "kf" only: return the RTS-smoothed state at the first frame used (all
        frames inform it). Otherwise, and for the other filters, the filtered
        state at the last frame.

    Raises
    ------
    InsufficientDataError
        When the filter cannot initialise (fewer than `policy.n_init_frames`
        agreeing frames with a 3-D point).
    """
    frames = sensor.frames(track)
    tracker = FilterTracker(sensor, backend, model=model, layout=layout, prior=prior,
                            process_noise_q=process_noise_q, policy=policy)
    do_smooth = bool(smooth) and backend == "kf"
    tracker._record = do_smooth
    tracker._allow_restarts = not do_smooth
    for frame in frames:
        tracker.advance(frame)
    if tracker.estimate is None:
        raise insufficient_data(tracker.name, frames, sensor, policy.n_init_frames)
    if do_smooth:
        return tracker.smoothed_estimate()
    return tracker.estimate
