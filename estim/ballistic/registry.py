"""Estimators by name: one registry of specs, and the `CausalEstimator` protocol every causal estimator follows.

A name is ``<backend>[_drag][_spin][_bounce]``. The backend is the algorithm:

- batch (a whole track at once): "thesis", "lsq", "kf", "ekf", "ukf", "gtsam";
- online (one frame at a time): "kf", "ekf", "ukf", "isam2", "fixed_lag".

The suffix says which physical parameters the estimator ESTIMATES: the drag
constant k [1/m] (``_drag``) and the spin vector omega [rad/s] (``_spin``).
Known parameters are arguments (``drag=k``, ``spin=omega``), not part of the
name. ``_bounce``: the flight bounces on a table, given as ``bounce=estim.Table``. So "ukf_drag" is ``method="ukf", drag="estimate"``, and every
``BallisticEstimate.method`` is a name that `parse` accepts back::

    spec = registry.parse("ukf_drag")
    tracker = spec.make_tracker(rig, sigma_px=0.5, g=9.81)
    for t_s, uv_px in zip(track.t_s, track.uv_px):
        est = tracker.update(t_s, uv_px)        # None until it can initialise
    registry.parse(est.method) == spec

A batch backend used causally (the thesis's method in the closed loop, or a
smoother re-run on the frames so far) is the one adapter `BatchTracker`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Protocol, runtime_checkable

import numpy as np

from estim.ballistic import capabilities as caps
from estim.ballistic.api import OnlineTracker, estimate_ballistic
from estim.ballistic.estimate import BallisticEstimate
from estim.ballistic.gating import OutlierPolicy
from estim.ballistic.tracker import Tracker  # noqa: F401 - the assembled tracker, beside its protocol
from estim.errors import InsufficientDataError, InvalidInputError
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float, to_float

BATCH_BACKENDS: tuple[str, ...] = caps.BATCH_BACKENDS
ONLINE_BACKENDS: tuple[str, ...] = caps.ONLINE_BACKENDS
BACKENDS = tuple(caps.BACKENDS)
PARAMETERS = caps.PARAMETERS

# What each backend can estimate beyond [p, v], read from the one table (`capabilities`).
ESTIMABLE: Mapping[str, frozenset[str]] = MappingProxyType({b: c.estimates for b, c in caps.BACKENDS.items()})


@runtime_checkable
class CausalEstimator(Protocol):
    """A causal estimator: fed one frame at a time, it knows only the frames so far.

    ``update(t_s, z)`` adds the frame at time `t_s` [s] with its measurement `z`
    (pixels (n_cams, 2) [px], NaN rows = not seen; or a point (3,) [m]) and
    returns the estimate after it, or None while there are too few frames.
    """

    def update(self, t_s: float, z: ArrayLike) -> BallisticEstimate | None: ...

    @property
    def estimate(self) -> BallisticEstimate | None: ...

    def reset(self) -> None: ...




def _estimated(name: str) -> set[str]:
    """The parameters a (split) name estimates."""
    _, drag, spin = caps.split_name(name)
    return {p for p, on in (("drag", drag), ("spin", spin)) if on}


def names(online: bool | None = None) -> tuple[str, ...]:
    """Every registered estimator name (online=True: those with an online backend; False: batch),
    ``_bounce`` ones included."""
    return caps.estimator_names(online, bounce=None)


def bounce_names(online: bool | None = None) -> tuple[str, ...]:
    """The ``_bounce`` estimator names."""
    return caps.estimator_names(online, bounce=True)


@dataclass(frozen=True)
class EstimatorSpec:
    """One estimator: a backend, the parameters it estimates, and how it is run.

    Attributes
    ----------
    name : str
        ``<backend>[_drag][_spin]`` (module docstring); what its estimates carry as `method`.
    backend : str
        One of `BACKENDS`.
    online : bool
        Run as a causal `OnlineTracker` (True) or as a batch solve (False; used
        causally it is re-run on the frames so far, `BatchTracker`).
    estimate_drag, estimate_spin : bool
        Whether the drag constant / the spin vector are estimated.
    robust : {None, "huber", "cauchy"}
        Robust kernel on the measurements, passed to the backend.
    bounce : bool
        Whether it tracks through bounces on a table (``_bounce``; the table is an argument).

    Build specs with `parse`; the constructor checks that the fields agree.
    """

    name: str
    backend: str
    online: bool
    estimate_drag: bool
    estimate_spin: bool
    robust: str | None = None
    bounce: bool = False

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise InvalidInputError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        wanted = _estimated(caps.name_of(self.backend, self.estimate_drag, self.estimate_spin))
        missing = wanted - ESTIMABLE[self.backend]
        if missing:
            able = [n for n in names() if missing <= _estimated(n)]
            raise InvalidInputError(f"{self.backend!r} cannot estimate the {' and '.join(sorted(missing))}; "
                                    f"estimators that can: {', '.join(able) or 'none yet'}")
        expected = caps.name_of(self.backend, self.estimate_drag, self.estimate_spin, self.bounce)
        if self.name != expected:
            raise InvalidInputError(f"name {self.name!r} does not match backend {self.backend!r} with "
                                    f"estimate_drag={self.estimate_drag}, estimate_spin={self.estimate_spin}, "
                                    f"bounce={self.bounce} (that is {expected!r})")
        if self.bounce and not caps.BACKENDS[self.backend].nonlinear_motion:
            raise InvalidInputError(f"{self.backend!r} has no model of a bounce; estimators that have: "
                                    f"{', '.join(bounce_names())}")
        modes = ONLINE_BACKENDS if self.online else BATCH_BACKENDS
        if self.backend not in modes:
            raise InvalidInputError(f"{self.backend!r} has no {'online' if self.online else 'batch'} form; "
                                    f"{'online' if self.online else 'batch'} backends: {', '.join(modes)}")

    # ------------------------------------------------------------------ arguments of the backends
    def _options(self, sigma_px: float | None, g: float | None, drag: object, spin: object,
                 magnus_k: float | None, bounce: object = None, prior: object = None,
                 time_offsets: object = None, time_offset_sd_s: float | None = None,
                 policy: object = None) -> dict[str, Any]:
        """The keyword arguments of `estimate_ballistic` / `OnlineTracker` for this spec."""
        if self.bounce and bounce is None:
            raise InvalidInputError(f"{self.name!r} tracks through a bounce: give the table, bounce=estim.Table(...)")
        if self.estimate_drag and drag is not None:
            raise InvalidInputError(f"{self.name!r} estimates the drag constant; drag={drag!r} is for a known "
                                    f"constant (use {caps.name_of(self.backend, False, self.estimate_spin)!r} with it)")
        if self.estimate_spin and spin is not None:
            raise InvalidInputError(f"{self.name!r} estimates the spin; spin={spin!r} is for a known spin "
                                    f"(use {caps.name_of(self.backend, self.estimate_drag, False)!r} with it)")
        opts: dict[str, Any] = {}  # the name says what is estimated; the known constants go as arguments
        if drag is not None:
            opts["drag"] = drag
        if spin is not None:
            opts["spin"] = spin
        if magnus_k is not None and (self.estimate_spin or spin is not None):
            opts["magnus_k"] = magnus_k  # the ball's Magnus constant: only where spin is modelled
        if sigma_px is not None:
            opts["sigma_px"] = sigma_px
        if g is not None:
            opts["g"] = g
        if self.robust is not None:
            opts["robust"] = self.robust
        if bounce is not None:
            opts["bounce"] = bounce
        if time_offsets is not None:
            opts["time_offsets"] = time_offsets
        if time_offset_sd_s is not None:
            opts["time_offset_sd_s"] = time_offset_sd_s
        if prior is not None:
            opts["prior"] = prior
        if policy is not None:
            opts["policy"] = policy
        return opts

    def make_tracker(self, sensor: object, *, sigma_px: float | None = None, g: float | None = None,
                     drag: float | None = None, spin: ArrayLike | None = None,
                     magnus_k: float | None = None, bounce: object = None, prior: object = None,
                     time_offsets: object = None, time_offset_sd_s: float | None = None,
                     policy: object = None) -> CausalEstimator:
        """A fresh causal estimator of this spec.

        Parameters
        ----------
        sensor : StereoRig, Rig or a sensor model
            The first argument of `estimate_ballistic` / `OnlineTracker`.
        sigma_px : float, optional
            Pixel noise [px] (default: the backend's).
        g : float, optional
            Gravity [m/s^2] (default: the backend's, 9.82 as the thesis).
        drag : float, optional
            A KNOWN drag constant k [1/m]; not with a ``_drag`` spec, which estimates it.
        spin : array, shape (3,), optional
            A KNOWN spin omega [rad/s]; not with a ``_spin`` spec.
        magnus_k : float, optional
            The ball's Magnus constant k_M, used where spin is modelled (known or estimated).
        bounce : estim.Table, optional
            The table of a ``_bounce`` spec (required there; a plain spec given one bounces too).
        prior : ParamPrior, optional
            Priors of the estimated parameters.
        time_offsets, time_offset_sd_s : optional
            The cameras' clocks (`estimate_ballistic`): "zero", "estimate" (gtsam, isam2) or
            known offsets [s], and the prior sd of estimated ones [s].
        policy : OutlierPolicy, optional
            The gate, the start and the gap that begins a new throw (`estim.ballistic.OutlierPolicy`).

        Returns
        -------
        CausalEstimator
            An `OnlineTracker` (a `tracker.Tracker`) for an online spec, a `BatchTracker` for a batch one.
        """
        opts = self._options(sigma_px, g, drag, spin, magnus_k, bounce, prior, time_offsets, time_offset_sd_s,
                             policy)
        if self.online:
            return OnlineTracker(sensor, self.name, **opts)  # type: ignore[return-value]
        if time_offsets is not None:
            raise InvalidInputError(f"a batch estimator re-run per frame ({self.name!r}) takes no time_offsets; "
                                    "use estimate() over the whole track, or an online 'isam2'")
        return BatchTracker(self, sensor, opts)

    def estimate(self, sensor: object, track: object, *, sigma_px: float | None = None, g: float | None = None,
                 drag: float | None = None, spin: ArrayLike | None = None,
                 magnus_k: float | None = None, bounce: object = None, prior: object = None,
                 time_offsets: object = None, time_offset_sd_s: float | None = None,
                 policy: object = None) -> BallisticEstimate:
        """The estimate from a whole track (arguments as `make_tracker`).

        A batch backend solves once (`estimate_ballistic`); an online-only backend
        ("isam2", "fixed_lag") is fed the frames in order and gives its last estimate.

        Raises
        ------
        InsufficientDataError
            Too few frames for this estimator.
        """
        opts = self._options(sigma_px, g, drag, spin, magnus_k, bounce, prior, time_offsets, time_offset_sd_s,
                             policy)
        if self.backend in BATCH_BACKENDS:
            return estimate_ballistic(sensor, track, self.name, **opts)
        tracker = self.make_tracker(sensor, sigma_px=sigma_px, g=g, drag=drag, spin=spin, magnus_k=magnus_k,
                                    bounce=bounce, prior=prior, time_offsets=time_offsets,
                                    time_offset_sd_s=time_offset_sd_s, policy=policy)
        est = None
        for t_s, z in zip(*track_arrays(track)):
            est = tracker.update(float(t_s), z)
        if time_offsets is not None:
            est = tracker.flush()
        if est is None:
            n_frames = len(track_arrays(track)[0])
            raise InsufficientDataError(f"{self.name!r} could not initialise from the {n_frames} frame(s) of the track")
        return est


def parse(name: str, *, online: bool | None = None, robust: str | None = None) -> EstimatorSpec:
    """The spec of an estimator name.

    Parameters
    ----------
    name : str
        ``<backend>[_drag][_spin]``, one of `names()`.
    online : bool, optional
        Run online (True) or batch (False). Default: online when the backend has
        an online form ("kf", "ekf", "ukf", "isam2", "fixed_lag"), batch otherwise.
    robust : {None, "huber", "cauchy"}, optional

    Raises
    ------
    InvalidInputError
        For a name that is not registered (the message lists the valid ones).
    """
    if not isinstance(name, str) or name not in names():
        hint = ""
        if isinstance(name, str) and name:
            backend, drag, spin = caps.split_name(name)
            if backend in BACKENDS:
                missing = [p for p, on in (("drag", drag), ("spin", spin)) if on and p not in ESTIMABLE[backend]]
                hint = f" ({backend!r} cannot estimate the {' and '.join(missing)})" if missing else ""
        raise InvalidInputError(f"estimator must be one of {', '.join(names())}, got {name!r}{hint}")
    backend, drag, spin = caps.split_name(name)
    if online is None:
        online = backend in ONLINE_BACKENDS
    return EstimatorSpec(name, backend, bool(online), drag, spin, robust, caps.split_bounce(name)[1])


def default_estimators(has_drag: bool, has_spin: bool = False) -> tuple[EstimatorSpec, ...]:
    """The estimators `estim compare` runs on a flight.

    The baselines, filters and smoothers of the thesis's model; when the flight has
    drag and/or spin, every backend that can estimate them, estimating exactly what the
    flight has (e.g. "isam2_drag"); and with spin and drag, the spin-blind drag
    estimators beside them (the bias of ignoring the spin).
    """
    specs = [parse(n) for n in ("thesis", "lsq", "kf", "ekf", "ukf", "gtsam", "isam2", "fixed_lag")]
    if not (has_drag or has_spin):
        return tuple(specs)
    full = [caps.name_of(b, has_drag, has_spin) for b in BACKENDS]
    specs += [parse(n) for n in names() if n in full]
    if has_drag and has_spin:
        specs += [parse(n) for n in names() if n in [caps.name_of(b, True, False) for b in BACKENDS]]
    return tuple(specs)


def best_estimator(has_drag: bool, has_spin: bool = False) -> EstimatorSpec:
    """The default online estimator of the closed loop: ISAM2 for a drag-free flight, the UKF
    estimating whatever the flight has (drag, spin) otherwise."""
    if not (has_drag or has_spin):
        return parse("isam2")
    wanted = caps.name_of("ukf", has_drag, has_spin)
    return parse(wanted if wanted in names() else "ukf_drag")


# ---------------------------------------------------------------------- a batch method used causally
def track_arrays(track: object) -> tuple[FloatArray, FloatArray]:
    """(t_s (N,), z) of a track: z = `uv_px` (N, n_cams, 2) of a pixel track, `p_world` (N, 3) of a point track."""
    z = getattr(track, "uv_px", None)
    if z is None:
        z = getattr(track, "p_world", None)
    if z is None or not hasattr(track, "t_s"):
        raise InvalidInputError(f"track must be a pixel or point track, got {type(track).__name__}")
    return np.asarray(track.t_s, dtype=np.float64), np.asarray(z, dtype=np.float64)  # type: ignore[attr-defined]


def track_of(t_s: object, z: object) -> object:
    """The track type of the measurements z (N, 3) points or (N, n_cams, 2) pixels at times t_s (N,)."""
    return _track_of(list(np.asarray(t_s, dtype=np.float64)), list(np.asarray(z, dtype=np.float64)))


def _track_of(t_s: list[float], z: list[FloatArray]) -> object:
    """The track type of the measurements: points (3,) or pixels (n_cams, 2)."""
    from estim import tracks

    t, zz = np.array(t_s), np.array(z)
    if zz.ndim == 2:
        return tracks.PointTrack(t, zz)
    if zz.shape[1] == 2 or not hasattr(tracks, "PixelTrack"):
        return tracks.StereoTrack(t, zz)
    return tracks.PixelTrack(t, zz)  # N-camera rigs


_GTSAM_OPTIONS = frozenset({"sigma_px", "g", "drag", "spin", "magnus_k", "robust"})   # what `_options` may pass


class BatchTracker:
    """A batch estimator used causally: after each frame, re-run on the frames so far.

    This is how the thesis's method runs in the closed loop (section 9 of Lund
    2002 predicts after every frame from the frames seen so far). A frame without
    any detection adds nothing a batch solve could use, so it returns the latest
    estimate without re-solving.

    Parameters
    ----------
    spec : EstimatorSpec
        A batch spec (``spec.online`` False).
    sensor : object
        The first argument of `estimate_ballistic`.
    options : mapping
        Its keyword arguments (`EstimatorSpec.make_tracker` builds them).
    """

    def __init__(self, spec: EstimatorSpec, sensor: object, options: Mapping[str, Any]) -> None:
        if spec.backend not in BATCH_BACKENDS:
            raise InvalidInputError(f"BatchTracker needs a batch backend ({', '.join(BATCH_BACKENDS)}), "
                                    f"got {spec.backend!r}")
        self.spec, self.sensor, self._options = spec, sensor, dict(options)
        self._max_gap_s = (self._options.get("policy") or OutlierPolicy()).max_gap_s   # a new throw after it
        self._gtsam_args: tuple | None = None
        self.reset()

    def reset(self) -> None:
        """Forget every frame (a new throw)."""
        self._t: list[float] = []
        self._z: list[FloatArray] = []
        self._estimate: BallisticEstimate | None = None
        self._resume: Any = None
        self._t_measured: float | None = None

    def _solve(self, track: object) -> BallisticEstimate:
        """`estimate_ballistic` on the frames so far. The "gtsam" backend keeps the consensus start
        of its first solve (`smoother.Resume`: exact, the frames only grow) instead of finding
        it again; its arguments are checked as `estimate_ballistic` checks them."""
        if self.spec.backend != "gtsam" or not set(self._options) <= _GTSAM_OPTIONS:
            return estimate_ballistic(self.sensor, track, self.spec.name, **self._options)
        from estim.ballistic import api
        from estim.ballistic.backends.smoother import estimate_gtsam_resumable

        if self._gtsam_args is None:
            o = self._options
            self._gtsam_args = api.assemble(self.spec.name, BATCH_BACKENDS, self.sensor,
                                            sigma_px=o.get("sigma_px"), g=o.get("g", api.DEFAULT_G),
                                            drag=o.get("drag"), spin=o.get("spin"),
                                            magnus_k=o.get("magnus_k", 0.0), robust=o.get("robust"),
                                            process_noise_q=0.0, prior=None, policy=None)
        a = self._gtsam_args
        est, self._resume = estimate_gtsam_resumable(a.sensor, track, model=a.motion.model, layout=a.motion.layout,
                                                     robust=a.robust, resume=self._resume)
        return est

    @property
    def estimate(self) -> BallisticEstimate | None:
        """The latest estimate (None while the frames so far are too few)."""
        return self._estimate

    @property
    def n_frames(self) -> int:
        return len(self._t)

    def update(self, t_s: float, z: ArrayLike) -> BallisticEstimate | None:
        """Add one frame: `t_s` [s], `z` pixels (n_cams, 2) [px] (NaN = not seen) or a point (3,) [m].

        A measured frame further than the policy's ``max_gap_s`` after the last measured one
        begins a new throw (`OutlierPolicy`): the frames before it are forgotten."""
        t = as_float(t_s, "t_s")
        if self._t and t <= self._t[-1]:
            raise InvalidInputError(f"t_s must increase: got {t} after {self._t[-1]}")
        zz = to_float(z, "z")
        if self._z and zz.shape != self._z[0].shape:
            raise InvalidInputError(f"z must have the shape of the earlier frames {self._z[0].shape}, got {zz.shape}")
        measured = bool(np.isfinite(zz).any())
        if measured:
            if self._t_measured is not None and t - self._t_measured > self._max_gap_s:
                self.reset()                                     # a new throw
            self._t_measured = t
        self._t.append(t)
        self._z.append(zz.copy())
        if not measured:
            return self._estimate  # nothing new to solve with
        try:
            self._estimate = self._solve(_track_of(self._t, self._z))
        except InsufficientDataError:
            self._estimate = None
        return self._estimate

    def __repr__(self) -> str:
        return f"BatchTracker({self.spec.name!r}, {self.n_frames} frame(s), latest={self._estimate!r})"
