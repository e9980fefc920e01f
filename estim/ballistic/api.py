"""One API for every ballistic estimator: sensors, motion models and backends swap with one argument.

    est = estim.estimate_ballistic(rig, track, method="gtsam", sigma_px=0.5)
    est = estim.estimate_ballistic(estim.PointModel(sigma_m=0.003), points, method="kf")
    est = estim.estimate_ballistic(rig, track, method="ukf", drag="estimate", spin="estimate", magnus_k=1.2e-3)
    c = est.crossing(estim.Plane.x_equals(-3.0))

    tracker = estim.OnlineTracker(rig, method="isam2", sigma_px=0.5)
    for t, uv in zip(track.t_s, track.uv_px):
        est = tracker.update(t, uv)      # None until the tracker can initialise

The first argument is the sensor: an `estim.Rig` / `StereoRig` (pixels, with
`sigma_px`), or a sensor model (`PixelModel`, `PointModel`).

Method names are ``<backend>[_drag][_spin][_bounce]``; the suffix names the physical
parameters the estimator estimates and, last, a flight that bounces on a table
(``bounce=estim.Table``), and `BallisticEstimate.method` is always
such a name, so it passes back in as ``method=`` unchanged. What each backend
can do (batch, online, which parameters it estimates, which options it takes)
is the one table of `capabilities`.

Motion: ``drag`` None (no drag, the thesis), a number k [1/m] (known
quadratic drag), or "estimate"; ``spin`` None, a vector omega (3,) [rad/s]
(known), or "estimate", with a = -k |v| v + k_M (omega x v) - g e_z and
``magnus_k`` the ball's k_M. Drag and spin are estimated by ekf, ukf, gtsam,
isam2 and fixed_lag.

Both are short forms of a `tracker.Tracker` assembled from parts (`parts`):
`OnlineTracker` is one (built from names), and `estimate_ballistic` runs one over the track (or a
batch solver). Outliers: every backend starts from the same consensus initialiser
(`init.RobustInitialiser`) and gates every measurement against the prediction
(`gating`); ``robust`` ("huber" or "cauchy") adds a robust kernel to the GTSAM
factors, and makes the batch methods (gtsam, thesis, lsq) remove the
observations whose residuals fail the gate and solve again (without it they are
flagged "outliers").
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from estim.ballistic import capabilities as caps
from estim.ballistic.clock import (
    DEFAULT_TIME_OFFSET_SD_S,
    ClockAligner,
    TimeOffsets,
    check_clock,
    initial_time_offsets,
    shifted_track,
)
from estim.ballistic.estimate import BallisticEstimate
from estim.ballistic.gating import OutlierPolicy
from estim.ballistic.models import DEFAULT_G, MAX_DRAG_K_PER_M, BallisticModel, ParamLayout, check_process_noise
from estim.ballistic.motion.table import Table
from estim.ballistic.parts import Motion
from estim.ballistic.priors import ParamPrior
from estim.ballistic.sensors import PixelModel, PointModel, SensorModel, as_sensor
from estim.ballistic.sensors.base import Frame
from estim.ballistic.tracker import Tracker
from estim.errors import InsufficientDataError, InvalidInputError
from estim.typing import ArrayLike
from estim.validation import as_float, to_float

BATCH_METHODS = caps.BATCH_BACKENDS
ONLINE_METHODS = caps.ONLINE_BACKENDS
DragOption = float | str | None
SpinOption = ArrayLike | str | None


def _estimators(allowed: tuple[str, ...], parameter: str | None = None) -> str:
    """The backends of `allowed` (that can estimate `parameter`), for messages."""
    return ", ".join(b for b in allowed if parameter is None or parameter in caps.BACKENDS[b].estimates)


def parse_method(method: object, allowed: tuple[str, ...]) -> tuple[str, bool, bool]:
    """(backend, estimates drag, estimates spin) of a method name ``<backend>[_drag][_spin][_bounce]``
    (`caps.split_bounce` tells the bounce)."""
    if not isinstance(method, str) or not method:
        raise InvalidInputError(f"method must be a name such as {', '.join(allowed)} (with _drag / _spin suffixes "
                                f"where the backend estimates them), got {method!r}")
    rest, drag, spin = caps.split_name(method)
    if rest not in allowed:
        raise InvalidInputError(f"method must be one of {', '.join(allowed)} (with _drag / _spin suffixes where the "
                                f"backend estimates them), got {method!r}")
    if (drag or spin) and not caps.BACKENDS[rest].estimates:
        raise InvalidInputError(f"method {rest!r} cannot estimate drag or spin; use one of "
                                f"{_estimators(allowed, 'drag')}")
    return rest, drag, spin


def _number(value: object, message: str) -> float:
    """`value` as a float (finite or not), or `InvalidInputError(message)` for a non-number."""
    if isinstance(value, np.ndarray):
        raise InvalidInputError(message)
    try:
        return as_float(value, "value", finite=False)
    except InvalidInputError:
        raise InvalidInputError(message) from None


def motion_of(method: str, allowed: tuple[str, ...], g: object, drag: object, spin: object,
              magnus_k: object, prior: object = None, bounce: object = None) -> tuple[str, Motion]:
    """The backend and the `Motion` (model with the known parameters and the table, layout of
    the estimated ones, priors) of the public API's arguments, checked against the backend's
    capabilities."""
    backend, est_drag, est_spin = parse_method(method, allowed)
    if bounce is not None and not isinstance(bounce, Table):
        raise InvalidInputError(f"bounce must be an estim.Table (the table the ball bounces on) or None, "
                                f"got {type(bounce).__name__}")
    if caps.split_bounce(method)[1] and bounce is None:
        raise InvalidInputError(f"method {method!r} tracks through a bounce: give the table, bounce=estim.Table(...)")
    can = caps.BACKENDS[backend]
    g = _number(g, f"g must be a number [m/s^2], got {g!r}")
    k = 0.0
    if isinstance(drag, str):
        if drag != "estimate":
            raise InvalidInputError(f"drag must be None, a drag constant k [1/m] or 'estimate', got {drag!r}")
        if "drag" not in can.estimates:
            raise InvalidInputError(f"method {backend!r} cannot estimate the drag constant; use one of "
                                    f"{_estimators(allowed, 'drag')}, or give k")
        est_drag = True
    elif drag is not None:
        if est_drag:
            raise InvalidInputError(f"method {method!r} estimates the drag constant, so drag cannot also be given "
                                    f"as {drag!r}; use method {backend!r} with a known k")
        k = _number(drag, f"drag must be a finite k >= 0 [1/m], None or 'estimate', got {drag!r}")
        if not (math.isfinite(k) and 0 <= k <= MAX_DRAG_K_PER_M):
            raise InvalidInputError(f"drag must be a finite k in [0, {MAX_DRAG_K_PER_M:g}] [1/m] (a ball's is about "
                                    f"0.1), None or 'estimate', got {drag!r}")
    omega = (0.0, 0.0, 0.0)
    if isinstance(spin, str):
        if spin != "estimate":
            raise InvalidInputError(f"spin must be None, a vector omega (3,) [rad/s] or 'estimate', got {spin!r}")
        if "spin" not in can.estimates:
            raise InvalidInputError(f"method {backend!r} cannot estimate the spin; use one of "
                                    f"{_estimators(allowed, 'spin')}, or give omega")
        est_spin = True
    elif spin is not None:
        if est_spin:
            raise InvalidInputError(f"method {method!r} estimates the spin, so spin cannot also be given")
        omega = _spin_vector(spin)
    magnus = _number(magnus_k, f"magnus_k must be a finite number >= 0 (the ball's Magnus constant), got {magnus_k!r}")
    if not math.isfinite(magnus) or magnus < 0:
        raise InvalidInputError(f"magnus_k must be a finite number >= 0 (the ball's Magnus constant), got {magnus_k!r}")
    if (est_spin or any(omega)) and magnus == 0:
        raise InvalidInputError("spin needs the ball's Magnus constant: give magnus_k > 0 "
                                "(a = -k |v| v + k_M (omega x v) - g e_z)")
    model = BallisticModel(g, k, magnus_k=magnus, spin_radps=omega, table=bounce)
    if not can.nonlinear_motion and not model.is_linear:
        what = "bounce" if bounce is not None else "drag or spin"
        raise InvalidInputError(f"method {backend!r} is linear and has no {what} model; use "
                                f"{_estimators(tuple(b for b in allowed if caps.BACKENDS[b].nonlinear_motion))}")
    if prior is not None and not isinstance(prior, ParamPrior):
        raise InvalidInputError(f"prior must be an estim.ballistic.ParamPrior, got {type(prior).__name__}")
    return backend, Motion(model, ParamLayout(est_drag, est_spin), prior)


def _spin_vector(spin: object) -> tuple[float, float, float]:
    """A known spin omega (3,) [rad/s], refusing strings, booleans and complex values as numbers
    (a list mixing them with numbers too) and ragged nested lists."""
    items = spin.tolist() if isinstance(spin, np.ndarray) else spin
    if isinstance(items, (list, tuple)) and any(isinstance(c, (bool, str, np.bool_, complex)) for c in items):
        raise InvalidInputError(f"spin must be a vector omega of 3 real numbers [rad/s], got {spin!r}")
    w = to_float(spin, "spin (a vector omega [rad/s])")
    if w.shape != (3,) or not np.isfinite(w).all():
        raise InvalidInputError(f"spin must be 3 finite numbers [rad/s], got {spin!r}")
    return tuple(float(c) for c in w)


@dataclass(frozen=True)
class Assembly:
    """The checked arguments of `estimate_ballistic` / `OnlineTracker`: what a backend is built from."""

    backend: str
    sensor: SensorModel
    motion: Motion
    process_noise_q: float
    robust: str | None
    policy: OutlierPolicy


def assemble(method: object, allowed: tuple[str, ...], sensor: Any, *, sigma_px: object, g: object, drag: object,
             spin: object, magnus_k: object, robust: object, process_noise_q: object, prior: object,
             policy: object, bounce: object = None) -> Assembly:
    """Check the public API's arguments once, against the backend's row of `capabilities`."""
    backend, motion = motion_of(method, allowed, g, drag, spin, magnus_k, prior, bounce)
    can = caps.BACKENDS[backend]
    s = as_sensor(sensor, sigma_px)
    q = check_process_noise(process_noise_q)
    if q > 0 and not can.process_noise:
        raise InvalidInputError(f"method {backend!r} is a deterministic fit and takes no process noise; "
                                "use kf, ekf, ukf or gtsam")
    if policy is None:
        policy = OutlierPolicy()
    if not isinstance(policy, OutlierPolicy):
        raise InvalidInputError(f"policy must be an estim.ballistic.OutlierPolicy, got {type(policy).__name__}")
    caps.check_robust(robust)
    if robust is not None and not can.robust:
        if backend in caps.ONLINE_BACKENDS and allowed == caps.ONLINE_BACKENDS:
            raise InvalidInputError(f"robust={robust!r} is a GTSAM option; the filters gate outliers against "
                                    "their prediction")
        raise InvalidInputError(f"robust={robust!r} is for gtsam, thesis and lsq; the filter {backend!r} gates "
                                "outliers against its prediction instead")
    if can.sensors == caps.STEREO and not (isinstance(s, PixelModel) and s.n_cameras == 2):
        raise InvalidInputError(f"method {backend!r} is the thesis's stereo method: it needs a 2-camera rig "
                                "(use 'lsq' or 'gtsam' for other sensors)")
    if can.sensors == caps.SHIPPED and not isinstance(s, (PixelModel, PointModel)):
        raise InvalidInputError(f"method {backend!r} is a closed form for estim.PixelModel and estim.PointModel; "
                                f"for a {type(getattr(s, 'sensor', s)).__name__} use one of "
                                f"{', '.join(b for b, c in caps.BACKENDS.items() if c.sensors == caps.ANY)}")
    return Assembly(backend, s, motion, q, robust, policy)  # type: ignore[arg-type]


def estimate_ballistic(
    sensor: Any,
    track: Any,
    method: str = "gtsam",
    *,
    sigma_px: float | None = None,
    g: float = DEFAULT_G,
    drag: DragOption = None,
    spin: SpinOption = None,
    magnus_k: float = 0.0,
    robust: str | None = None,
    process_noise_q: float = 0.0,
    prior: ParamPrior | None = None,
    policy: OutlierPolicy | None = None,
    bounce: Table | None = None,
    time_offsets: object = None,
    time_offset_sd_s: float = DEFAULT_TIME_OFFSET_SD_S,
) -> BallisticEstimate:
    """Estimate the ballistic state from a whole track (see the module docstring).

    Parameters
    ----------
    sensor : Rig, StereoRig, PixelModel, PointModel or any sensor model
    track : PixelTrack (StereoTrack) or PointTrack
        The sensor's detections; NaN = missing.
    method : str
        ``<backend>[_drag][_spin]`` with a batch backend of `capabilities`
        ("thesis", "lsq", "kf", "ekf", "ukf", "gtsam").
    sigma_px : float, optional
        Pixel noise standard deviation [px] when `sensor` is a rig (default 0.5).
    g : float
        Gravity [m/s^2] (default `estim.ballistic.DEFAULT_G`, the thesis's 9.82).
    drag, spin, magnus_k
        Motion model (module docstring).
    robust : None, "huber" or "cauchy"
    process_noise_q : float
        White-acceleration spectral density [m^2/s^3] for unmodelled forces
        (filters and smoother; 0 = the pure ballistic model).
    prior : ParamPrior, optional
        Priors of estimated drag / spin.
    policy : OutlierPolicy, optional
        Gate, restarts and initialiser settings.
    bounce : estim.Table, optional
        The table the ball bounces on (its bounce model inside): the estimate follows the
        flight through every bounce, its time found by the model (methods ekf, ukf, gtsam;
        the estimate's method gets ``_bounce``).
    time_offsets : None, "zero", "estimate" or (n,) seconds
        The cameras' clocks (`estim.ballistic.clock`: seconds added to each camera's stamps to
        reach the first camera's clock). None / "zero": one shared clock. Known offsets: any
        method. "estimate" (method gtsam): one offset per camera after the first, with the
        prior N(0, `time_offset_sd_s`^2) and its covariance in ``est.time_offsets``.
    time_offset_sd_s : float
        Prior standard deviation of each estimated offset [s] (default 0.02).

    Raises
    ------
    InvalidInputError
        Bad arguments.
    InsufficientDataError
        Too few usable frames for the method; or, for the methods that fit one flight (all but
        kf, ekf and ukf, which start afresh after a gap), measured frames further apart than
        ``policy.max_gap_s`` (`check_one_flight`).
    """
    a = assemble(method, BATCH_METHODS, sensor, sigma_px=sigma_px, g=g, drag=drag, spin=spin, magnus_k=magnus_k,
                 robust=robust, process_noise_q=process_noise_q, prior=prior, policy=policy, bounce=bounce)
    frames = a.sensor.frames(track)  # the track type must match the sensor
    if a.backend not in ("kf", "ekf", "ukf"):      # the filters start afresh after a gap (their batch too)
        check_one_flight(a.sensor, frames, a.policy, method if isinstance(method, str) else a.backend)
    clock = check_clock(time_offsets, time_offset_sd_s,
                        a.sensor.n_cameras if isinstance(a.sensor, PixelModel) else None)
    setup = None
    if clock is not None and clock.estimate:
        if a.backend != "gtsam":
            raise InvalidInputError(f"time_offsets='estimate' is estimated by the factor graphs: use method 'gtsam' "
                                    f"(batch) or an 'isam2' OnlineTracker, not {a.backend!r} (or give the offsets)")
        from estim.ballistic.backends.clock_factors import ClockSetup

        base = initial_time_offsets(a.sensor.rig, track, clock.prior_sd_s)
        track, setup = shifted_track(track, base), ClockSetup(base, clock.prior_sd_s)
    elif clock is not None:
        track = shifted_track(track, clock.known_s)
    est = _estimate(a, track, setup)
    if clock is not None and not clock.estimate:
        n = len(clock.known_s)
        est = dataclasses.replace(est, time_offsets=TimeOffsets(a.sensor.rig.names, clock.known_s, np.zeros((n, n))))
    return est


def check_one_flight(sensor: SensorModel, frames: list[Frame], policy: OutlierPolicy, name: str) -> None:
    """Refuse (`InsufficientDataError`) a track whose measured frames have a gap longer than
    ``policy.max_gap_s``: there a new throw begins (`OutlierPolicy`), and a batch method fits one
    trajectory to all of them. (Times in milliseconds make every gap a thousand times too long.)"""
    if not math.isfinite(policy.max_gap_s):
        return
    t = np.array([f.t_s for f in frames if sensor.rows(f).any()])
    if t.size < 2:
        return
    gaps = np.diff(t)
    k = int(np.argmax(gaps))
    if gaps[k] > policy.max_gap_s:
        raise InsufficientDataError(
            f"the track's measured frames have a gap of {gaps[k]:.4g} s (t = {t[k]:.6g} s to {t[k + 1]:.6g} s), longer "
            f"than OutlierPolicy.max_gap_s = {policy.max_gap_s:g} s: a new throw begins there, and {name!r} fits one "
            f"flight. Split the track at the gap, pass policy=OutlierPolicy(max_gap_s=...) (estim track: --max-gap-s) "
            f"for one long occlusion, "
            f"or check that the times are in seconds")


def _estimate(a: Assembly, track: Any, clock: Any) -> BallisticEstimate:
    """`estimate_ballistic` of checked arguments (`clock`: a `ClockSetup` for gtsam, or None)."""
    m = a.motion
    if _estimates_restitution(m.model) and a.backend != "gtsam":
        raise InvalidInputError(f"restitution='estimate' is estimated by the batch smoother: use method 'gtsam' "
                                f"(or give {a.backend!r} a known restitution)")
    if a.backend == "thesis":
        from estim.ballistic.baselines import estimate_thesis

        return estimate_thesis(a.sensor, track, model=m.model, robust=a.robust, policy=a.policy)
    if a.backend == "lsq":
        from estim.ballistic.baselines import estimate_lsq

        return estimate_lsq(a.sensor, track, model=m.model, robust=a.robust, policy=a.policy)
    if a.backend in ("kf", "ekf", "ukf"):
        from estim.ballistic.backends.filter_backend import estimate_filter

        return estimate_filter(a.sensor, track, a.backend, model=m.model, layout=m.layout, prior=m.prior,
                               process_noise_q=a.process_noise_q, policy=a.policy)
    from estim.ballistic.backends.smoother import estimate_gtsam

    def solve(model: BallisticModel) -> BallisticEstimate:
        return estimate_gtsam(a.sensor, track, model=model, layout=m.layout, prior=m.prior,
                              process_noise_q=a.process_noise_q, robust=a.robust, policy=a.policy, clock=clock)

    if _estimates_restitution(m.model):
        from estim.ballistic.backends.bounce_parameters import estimate_restitution

        return estimate_restitution(lambda table: solve(m.model.with_table(table)), m.model.table)
    return solve(m.model)


def _estimates_restitution(model: BallisticModel) -> bool:
    return model.table is not None and getattr(model.table.bounce, "estimates_restitution", False)


def online_backend(a: Assembly, lag_s: object = 0.3) -> Any:
    """The shipped `parts.Backend` of checked arguments (an online backend of `capabilities`)."""
    if a.backend in ("kf", "ekf", "ukf"):
        from estim.ballistic.backends.filter_backend import FilterBackend

        return FilterBackend(a.backend, a.sensor, a.motion, a.process_noise_q)
    from estim.ballistic.backends.online_smoother import SmootherBackend

    return SmootherBackend(a.backend, a.sensor, a.motion, a.process_noise_q, robust=a.robust, lag_s=lag_s)


class OnlineTracker(Tracker):
    """A `tracker.Tracker` assembled from names: the short form of the causal estimators.

    ``update(t_s, z)`` returns the estimate after that frame (using frames up
    to it only), or None while there are too few frames to initialise; z is
    (n, 2) pixels [px] for a rig / `PixelModel`, or (3,) [m] for a `PointModel`
    (with an optional ``cov=`` (3, 3)). Methods ``<backend>[_drag][_spin][_bounce]`` with
    an online backend of `capabilities` ("kf", "ekf", "ukf" with filterpy,
    "isam2", "fixed_lag" with GTSAM); the other options as in `estimate_ballistic`;
    the parts are the shipped ones (`Tracker` takes any). ``reset()`` forgets the track.
    """

    def __init__(
        self,
        sensor: Any,
        method: str = "isam2",
        *,
        sigma_px: float | None = None,
        g: float = DEFAULT_G,
        drag: DragOption = None,
        spin: SpinOption = None,
        magnus_k: float = 0.0,
        robust: str | None = None,
        process_noise_q: float = 0.0,
        lag_s: float = 0.3,
        prior: ParamPrior | None = None,
        policy: OutlierPolicy | None = None,
        bounce: Table | None = None,
        time_offsets: object = None,
        time_offset_sd_s: float = DEFAULT_TIME_OFFSET_SD_S,
    ) -> None:
        a = assemble(method, ONLINE_METHODS, sensor, sigma_px=sigma_px, g=g, drag=drag, spin=spin,
                     magnus_k=magnus_k, robust=robust, process_noise_q=process_noise_q, prior=prior, policy=policy,
                     bounce=bounce)
        if _estimates_restitution(a.motion.model):
            raise InvalidInputError("restitution='estimate' is estimated by the batch smoother "
                                    "(estimate_ballistic(..., 'gtsam')); an online tracker takes a known restitution")
        clock = check_clock(time_offsets, time_offset_sd_s,
                            a.sensor.n_cameras if isinstance(a.sensor, PixelModel) else None)
        if clock is not None and clock.estimate and a.backend != "isam2":
            raise InvalidInputError(f"time_offsets='estimate' online is estimated by the 'isam2' smoother, not "
                                    f"{a.backend!r} (or give the offsets)")
        backend = online_backend(a, lag_s)
        initiator = None
        if clock is not None:
            # each camera's frames at their own times: a start from pixels (rays of any camera)
            from estim.ballistic.init_pixels import PixelInitialiser

            m = a.motion
            initiator = PixelInitialiser(a.sensor, m.model, m.layout, m.prior, a.policy.n_init_frames,
                                         a.policy.gate_probability)
        self._aligner = None if clock is None else ClockAligner(a.sensor.rig, clock, backend)
        self._known_offsets = None if clock is None or clock.estimate else \
            TimeOffsets(a.sensor.rig.names, clock.known_s, np.zeros((len(clock.known_s),) * 2))
        super().__init__(a.sensor, a.motion, backend, initiator=initiator, policy=a.policy)

    def update(self, t_s: Any, z: Any, cov: Any = None) -> BallisticEstimate | None:
        """`Tracker.update`; with ``time_offsets`` the frame's stamp is its cameras' own (module
        docstring of `estim.ballistic.clock`), and the estimate is that of the frames released so far."""
        if self._aligner is None:
            return super().update(t_s, z, cov)
        if cov is not None:
            raise InvalidInputError("cov is for a PointModel's points; a rig's pixels take none")
        t = as_float(t_s, "t_s")
        self._feed(self._aligner.push(t, self.sensor.check_frame(z)))
        return self.estimate

    def flush(self) -> BallisticEstimate | None:
        """With ``time_offsets``: feed the frames still held for reordering (at a track's end)."""
        if self._aligner is not None:
            self._feed(self._aligner.flush())
        return self.estimate

    def refine(self, iterations: int = 1) -> BallisticEstimate | None:
        self.flush()
        return super().refine(iterations)

    def reset(self) -> None:
        super().reset()
        if getattr(self, "_aligner", None) is not None:
            self._aligner.reset()

    @property
    def estimate(self) -> BallisticEstimate | None:
        est = super().estimate
        known = getattr(self, "_known_offsets", None)
        if est is not None and known is not None and est.time_offsets is None:
            est = dataclasses.replace(est, time_offsets=known)
        return est

    def _feed(self, frames: list) -> None:
        backend = self.backend
        for t_ref, z, camera in frames:
            if hasattr(backend, "next_camera"):
                backend.next_camera = camera
            self.advance(Frame(t_ref, z, None))

    def __repr__(self) -> str:
        return f"OnlineTracker({self.method!r}, {self.sensor!r}, latest={self.estimate!r})"


__all__ = ["BATCH_METHODS", "ONLINE_METHODS", "Assembly", "OnlineTracker", "PointModel", "assemble",
           "estimate_ballistic", "motion_of", "online_backend", "parse_method"]
