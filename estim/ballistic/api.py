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

Method names are ``<backend>[_drag][_spin]``; the suffix names the physical
parameters the estimator estimates, and `BallisticEstimate.method` is always
such a name, so it passes back in as ``method=`` unchanged. Batch backends:
"thesis" (DLT + eq. 8.7, Lund 2002; stereo pixels only), "lsq" (one linear
solve), "kf" (linear Kalman filter on 3-D points + RTS), "ekf", "ukf" (on the
raw measurements), "gtsam" (factor-graph smoothing, LM). Online: "kf", "ekf",
"ukf", "isam2", "fixed_lag".

Motion: ``drag`` None (no drag, the thesis), a number k [1/m] (known
quadratic drag), or "estimate"; ``spin`` None, a vector omega (3,) [rad/s]
(known), or "estimate", with a = -k |v| v + k_M (omega x v) - g e_z and
``magnus_k`` the ball's k_M. Drag and spin are estimated by ekf, ukf, gtsam,
isam2 and fixed_lag.

Outliers: every backend starts from the same consensus initialiser
(`init.RobustInitialiser`) and gates every measurement against the prediction
(`gating`); ``robust`` ("huber" or "cauchy") adds a robust kernel to the GTSAM
factors, and makes the batch methods (gtsam, thesis, lsq) remove the
observations whose residuals fail the gate and solve again (without it they are
flagged "outliers").
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from estim.ballistic.estimate import BallisticEstimate
from estim.ballistic.gating import OutlierPolicy
from estim.ballistic.models import DEFAULT_G, BallisticModel, ParamLayout, check_process_noise
from estim.ballistic.priors import ParamPrior
from estim.ballistic.sensors import PixelModel, PointModel, SensorModel, as_sensor
from estim.errors import InvalidInputError
from estim.typing import ArrayLike

BATCH_METHODS = ("thesis", "lsq", "kf", "ekf", "ukf", "gtsam")
ONLINE_METHODS = ("kf", "ekf", "ukf", "isam2", "fixed_lag")
ESTIMATES_PARAMETERS = ("ekf", "ukf", "gtsam", "isam2", "fixed_lag")
DragOption = float | str | None
SpinOption = ArrayLike | str | None


def split_name(name: str) -> tuple[str, bool, bool]:
    """(backend, estimates drag, estimates spin) of ``<backend>[_drag][_spin]``, unchecked."""
    rest, spin = (name[:-5], True) if name.endswith("_spin") else (name, False)
    rest, drag = (rest[:-5], True) if rest.endswith("_drag") else (rest, False)
    return rest, drag, spin


def parse_method(method: object, allowed: tuple[str, ...]) -> tuple[str, bool, bool]:
    """(backend, estimates drag, estimates spin) of a method name ``<backend>[_drag][_spin]``."""
    if not isinstance(method, str) or not method:
        raise InvalidInputError(f"method must be a name such as {', '.join(allowed)} (with _drag / _spin suffixes "
                                f"where the backend estimates them), got {method!r}")
    rest, drag, spin = split_name(method)
    if rest not in allowed:
        raise InvalidInputError(f"method must be one of {', '.join(allowed)} (with _drag / _spin suffixes where the "
                                f"backend estimates them), got {method!r}")
    if (drag or spin) and rest not in ESTIMATES_PARAMETERS:
        raise InvalidInputError(f"method {rest!r} cannot estimate drag or spin; use one of "
                                f"{', '.join(b for b in ESTIMATES_PARAMETERS if b in allowed)}")
    return rest, drag, spin


def _motion(method: str, allowed: tuple[str, ...], g: object, drag: object, spin: object,
            magnus_k: object) -> tuple[str, BallisticModel, ParamLayout]:
    """The backend, the model (known parameters) and the layout (estimated ones) of a call."""
    backend, est_drag, est_spin = parse_method(method, allowed)
    if isinstance(g, bool) or not isinstance(g, (int, float, np.floating, np.integer)):
        raise InvalidInputError(f"g must be a number [m/s^2], got {g!r}")
    k = 0.0
    if isinstance(drag, str):
        if drag != "estimate":
            raise InvalidInputError(f"drag must be None, a drag constant k [1/m] or 'estimate', got {drag!r}")
        if backend not in ESTIMATES_PARAMETERS:
            raise InvalidInputError(f"method {backend!r} cannot estimate the drag constant; use one of "
                                    f"{', '.join(b for b in ESTIMATES_PARAMETERS if b in allowed)}, or give k")
        est_drag = True
    elif drag is not None:
        if est_drag:
            raise InvalidInputError(f"method {method!r} estimates the drag constant, so drag cannot also be given "
                                    f"as {drag!r}; use method {backend!r} with a known k")
        if isinstance(drag, bool) or not isinstance(drag, (int, float, np.floating, np.integer)) \
                or not math.isfinite(drag) or drag < 0:
            raise InvalidInputError(f"drag must be a finite k >= 0 [1/m], None or 'estimate', got {drag!r}")
        k = float(drag)
    omega = (0.0, 0.0, 0.0)
    if isinstance(spin, str):
        if spin != "estimate":
            raise InvalidInputError(f"spin must be None, a vector omega (3,) [rad/s] or 'estimate', got {spin!r}")
        if backend not in ESTIMATES_PARAMETERS:
            raise InvalidInputError(f"method {backend!r} cannot estimate the spin; use one of "
                                    f"{', '.join(b for b in ESTIMATES_PARAMETERS if b in allowed)}, or give omega")
        est_spin = True
    elif spin is not None:
        if est_spin:
            raise InvalidInputError(f"method {method!r} estimates the spin, so spin cannot also be given")
        try:
            w = np.asarray(spin, dtype=np.float64)
        except (TypeError, ValueError):
            raise InvalidInputError(f"spin must be a vector omega (3,) [rad/s], got {spin!r}") from None
        if w.shape != (3,) or not np.isfinite(w).all():
            raise InvalidInputError(f"spin must be 3 finite numbers [rad/s], got {spin!r}")
        omega = tuple(float(c) for c in w)
    if isinstance(magnus_k, bool) or not isinstance(magnus_k, (int, float, np.floating, np.integer)) \
            or not math.isfinite(magnus_k) or magnus_k < 0:
        raise InvalidInputError(f"magnus_k must be a finite number >= 0 (the ball's Magnus constant), got {magnus_k!r}")
    if (est_spin or any(omega)) and magnus_k == 0:
        raise InvalidInputError("spin needs the ball's Magnus constant: give magnus_k > 0 "
                                "(a = -k |v| v + k_M (omega x v) - g e_z)")
    model = BallisticModel(float(g), k, magnus_k=float(magnus_k), spin_radps=omega)
    layout = ParamLayout(est_drag, est_spin)
    if backend in ("thesis", "lsq", "kf") and not model.is_linear:
        raise InvalidInputError(f"method {backend!r} is linear and has no drag or spin model; use ekf, ukf or gtsam")
    return backend, model, layout


def _check_q(process_noise_q: object, backend: str) -> float:
    q = check_process_noise(process_noise_q)
    if q > 0 and backend in ("thesis", "lsq"):
        raise InvalidInputError(f"method {backend!r} is a deterministic fit and takes no process noise; "
                                "use kf, ekf, ukf or gtsam")
    return q


def _check_prior_policy(prior: object, policy: object) -> tuple[ParamPrior | None, OutlierPolicy]:
    if prior is not None and not isinstance(prior, ParamPrior):
        raise InvalidInputError(f"prior must be an estim.ballistic.ParamPrior, got {type(prior).__name__}")
    if policy is None:
        policy = OutlierPolicy()
    if not isinstance(policy, OutlierPolicy):
        raise InvalidInputError(f"policy must be an estim.ballistic.OutlierPolicy, got {type(policy).__name__}")
    return prior, policy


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
) -> BallisticEstimate:
    """Estimate the ballistic state from a whole track (see the module docstring).

    Parameters
    ----------
    sensor : Rig, StereoRig, PixelModel or PointModel
    track : PixelTrack (StereoTrack) or PointTrack
        The sensor's detections; NaN = missing.
    method : str
        ``<backend>[_drag][_spin]`` with backend "thesis", "lsq", "kf", "ekf", "ukf", "gtsam".
    sigma_px : float, optional
        Pixel noise standard deviation [px] when `sensor` is a rig (default 0.5).
    g : float
        Gravity [m/s^2] (the thesis uses 9.82).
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

    Raises
    ------
    InvalidInputError
        Bad arguments.
    InsufficientDataError
        Too few usable frames for the method.
    """
    backend, model, layout = _motion(method, BATCH_METHODS, g, drag, spin, magnus_k)
    s = as_sensor(sensor, sigma_px)
    q = _check_q(process_noise_q, backend)
    prior, policy = _check_prior_policy(prior, policy)
    if robust not in (None, "huber", "cauchy"):
        raise InvalidInputError(f"robust must be None, 'huber' or 'cauchy', got {robust!r}")
    if robust is not None and backend in ("kf", "ekf", "ukf"):
        raise InvalidInputError(f"robust={robust!r} is for gtsam, thesis and lsq; the filter {backend!r} gates "
                                "outliers against its prediction instead")
    frames_check = s.frames(track)  # the track type must match the sensor
    del frames_check
    if backend == "thesis":
        from estim.ballistic.baselines import estimate_thesis

        if not isinstance(s, PixelModel) or s.n_cameras != 2:
            raise InvalidInputError("method 'thesis' is the thesis's stereo method: it needs a 2-camera rig "
                                    "(use 'lsq' or 'gtsam' for other sensors)")
        return estimate_thesis(s, track, model=model, robust=robust, policy=policy)
    if backend == "lsq":
        from estim.ballistic.baselines import estimate_lsq

        return estimate_lsq(s, track, model=model, robust=robust, policy=policy)
    if backend in ("kf", "ekf", "ukf"):
        from estim.ballistic.backends.filter_tracker import estimate_filter

        return estimate_filter(s, track, backend, model=model, layout=layout, prior=prior, process_noise_q=q,
                               policy=policy)
    from estim.ballistic.backends.smoother import estimate_gtsam

    return estimate_gtsam(s, track, model=model, layout=layout, prior=prior, process_noise_q=q, robust=robust,
                          policy=policy)


class OnlineTracker:
    """A causal estimator fed one frame at a time (the `Tracker` protocol).

    ``update(t_s, z)`` returns the estimate after that frame (using frames up
    to it only), or None while there are too few frames to initialise; z is
    (n, 2) pixels [px] for a rig / `PixelModel`, or (3,) [m] for a `PointModel`
    (with an optional ``cov=`` (3, 3)). Methods ``<backend>[_drag][_spin]`` with
    backend "kf", "ekf", "ukf" (filterpy), "isam2", "fixed_lag" (GTSAM); the
    other options as in `estimate_ballistic`. ``reset()`` forgets the track.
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
    ) -> None:
        backend, model, layout = _motion(method, ONLINE_METHODS, g, drag, spin, magnus_k)
        s = as_sensor(sensor, sigma_px)
        q = _check_q(process_noise_q, backend)
        prior, policy = _check_prior_policy(prior, policy)
        if backend in ("kf", "ekf", "ukf"):
            if robust is not None:
                raise InvalidInputError(f"robust={robust!r} is a GTSAM option; the filters gate outliers against "
                                        "their prediction")
            from estim.ballistic.backends.filter_tracker import FilterTracker

            self._impl = FilterTracker(s, backend, model=model, layout=layout, prior=prior, process_noise_q=q,
                                       policy=policy)
        else:
            from estim.ballistic.backends.smoother import SmootherTracker

            self._impl = SmootherTracker(s, backend, model=model, layout=layout, prior=prior, process_noise_q=q,
                                         robust=robust, lag_s=lag_s, policy=policy)
        self.sensor: SensorModel = s

    @property
    def method(self) -> str:
        """The estimator's name (passes back in as ``method=``)."""
        return self._impl.name

    def update(self, t_s: float, z: ArrayLike, cov: ArrayLike | None = None) -> BallisticEstimate | None:
        """Add one frame: t_s [s], z its measurement (pixels (n, 2) or a point (3,))."""
        return self._impl.update(t_s, z, cov)

    def reset(self) -> None:
        """Forget the track: the next frame starts a new one."""
        self._impl.reset()

    @property
    def estimate(self) -> BallisticEstimate | None:
        """The latest estimate (None before initialisation)."""
        return self._impl.estimate

    def __repr__(self) -> str:
        return f"OnlineTracker({self.method!r}, {self.sensor!r}, latest={self.estimate!r})"


__all__ = ["BATCH_METHODS", "ONLINE_METHODS", "OnlineTracker", "PointModel", "estimate_ballistic", "parse_method"]
