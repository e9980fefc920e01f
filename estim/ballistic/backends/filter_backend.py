"""The filterpy filters as a tracker backend (`FilterBackend`) and over whole tracks (`estimate_filter`).

A `FilterBackend` starts a filterpy filter (`backends.kalman`) from the consensus,
predicts it to each frame and updates it with the rows the gate passed; the
initiator, the gate and the restarts are the `Tracker`'s parts. Batch use runs the
same tracker over every frame; "kf" then smooths with filterpy's `rts_smoother`
and returns the smoothed state at the first frame used (with restarts off: RTS
needs one unbroken run).
"""

from __future__ import annotations

from typing import Any

from estim.ballistic.backends.kalman import EkfBackend, KfBackend, UkfBackend
from estim.ballistic.estimate import BallisticEstimate
from estim.ballistic.gating import OutlierPolicy
from estim.ballistic.init import InitResult, insufficient_data, starts_from_pixels
from estim.ballistic.models import BallisticModel, ParamLayout, check_process_noise
from estim.ballistic.parts import NO_RESTARTS, Motion
from estim.ballistic.priors import ParamPrior
from estim.ballistic.sensors.base import Frame, SensorModel, TriangulatedPoint, sensor_model
from estim.ballistic.tracker import Tracker
from estim.errors import InvalidInputError
from estim.typing import BoolArray, FloatArray

FILTERS = ("kf", "ekf", "ukf")


class FilterBackend:
    """A filterpy filter as a `parts.Backend`.

    Parameters
    ----------
    kind : {"kf", "ekf", "ukf"}
        See `backends.kalman`: "kf" is linear on triangulated points (gravity only),
        "ekf" and "ukf" work on the raw measurements with any motion model.
    sensor : SensorModel
    motion : Motion
    process_noise_q : float
        Spectral density of white acceleration noise [m^2/s^3] per axis (0: none).
    record : bool
        "kf" only: keep every step for the RTS smoother (`smoothed_first`).
    """

    def __init__(self, kind: str, sensor: SensorModel, motion: Motion, process_noise_q: float = 0.0, *,
                 record: bool = False) -> None:
        if kind not in FILTERS:
            raise InvalidInputError(f"backend must be one of {', '.join(FILTERS)}, got {kind!r}")
        if kind == "kf" and not (motion.model.is_linear and motion.layout.dim == 6):
            raise InvalidInputError("the 'kf' is linear: it takes neither drag nor spin; use 'ekf' or 'ukf'")
        if record and kind != "kf":
            raise InvalidInputError(f"record is for the 'kf' (RTS smoothing), not {kind!r}")
        sensor = sensor_model(sensor)
        self.name = kind
        self.point_updates = kind == "kf"
        self.sensor, self.motion, self.record = sensor, motion, record
        self.q = check_process_noise(process_noise_q)
        self.reset()

    def reset(self) -> None:
        self.filter: KfBackend | EkfBackend | UkfBackend | None = None
        self.t_state_s: float | None = None
        self.t_start_s: float | None = None

    def begin(self, start: InitResult, frames: list[Frame]) -> None:
        args = (start.x, start.P, self.motion.model, self.q, self.sensor)
        if self.name == "kf":
            self.filter = KfBackend(*args, self.record)
        elif self.name == "ekf":
            self.filter = EkfBackend(*args, self.motion.layout)
        else:
            self.filter = UkfBackend(*args, self.motion.layout)
        self.t_state_s = self.t_start_s = start.t_ref_s

    def predict(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        self.filter.predict(t_s - self.t_state_s)
        self.t_state_s = t_s
        return self.filter.position()

    def update(self, frame: Frame, rows: BoolArray, gate_nis: float,
               point: TriangulatedPoint | None) -> float | None:
        if point is not None:                                # the gate's NIS is the point's plus its own chi2
            return self.filter.update(frame, rows, point, gate_nis - point.chi2)
        return self.filter.update(frame, rows)

    def coast(self, t_s: float) -> bool:
        """A frame with no detection: the filter is predicted through it."""
        self.predict(t_s)
        self.end_frame()
        return True

    def end_frame(self) -> None:
        if self.name == "kf":
            self.filter.end_step()

    def state(self) -> tuple[FloatArray, FloatArray, float, dict[str, Any]]:
        x, P = self.filter.state()
        return x, P, self.t_state_s, {}

    def smoothed_first(self) -> tuple[FloatArray, FloatArray]:
        """RTS-smoothed [p, v] (6,), (6, 6) at the filter's start ("kf" with `record`)."""
        if not (self.record and isinstance(self.filter, KfBackend)):
            raise InvalidInputError("smoothed_first needs a started 'kf' backend made with record=True")
        return self.filter.smoothed_first()


def filter_tracker(sensor: SensorModel, kind: str = "ukf", *, model: BallisticModel = BallisticModel(),
                   layout: ParamLayout = ParamLayout(), prior: ParamPrior | None = None,
                   process_noise_q: float = 0.0, policy: OutlierPolicy = OutlierPolicy(),
                   record: bool = False, pixel_start: bool = False) -> Tracker:
    """A `Tracker` with a `FilterBackend` of `kind` and the shipped parts (arguments as
    `FilterBackend` and `Tracker`; `record` turns restarts off; `pixel_start`: the start from
    pixels alone, for cameras that never see a frame together)."""
    motion = Motion(model, layout, prior)
    backend = FilterBackend(kind, sensor, motion, process_noise_q, record=record)
    initiator = None
    if pixel_start:
        from estim.ballistic.init_pixels import PixelInitialiser

        initiator = PixelInitialiser(sensor, model, layout, prior, policy.n_init_frames, policy.gate_probability)
    return Tracker(sensor, motion, backend, initiator=initiator, policy=policy,
                   restarts=NO_RESTARTS if record else None)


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
        As for `filter_tracker`.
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
    do_smooth = bool(smooth) and backend == "kf"
    tracker = filter_tracker(sensor, backend, model=model, layout=layout, prior=prior,
                             process_noise_q=process_noise_q, policy=policy, record=do_smooth,
                             pixel_start=starts_from_pixels(sensor, frames, policy.n_init_frames))
    for frame in frames:
        tracker.advance(frame)
    if tracker.estimate is None:
        raise insufficient_data(tracker.name, frames, sensor, policy.n_init_frames)
    if not do_smooth:
        return tracker.estimate
    fb: FilterBackend = tracker.backend                      # type: ignore[assignment]
    x, P = fb.smoothed_first()
    at_start = tracker.estimate_from(x, P, fb.t_start_s, smoothed=True)
    # Back from the filter's start (the last init frame) to the first init
    # frame through the model; the init fit assumed no process noise there.
    t_first = tracker.t_first_s
    x_first, P_first = at_start.state_at(t_first)
    return BallisticEstimate(tracker.name, t_first, x_first, P_first, model, t_first_s=t_first,
                             n_frames=at_start.n_frames, info=dict(at_start.info), flags=at_start.flags)
