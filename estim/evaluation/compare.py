"""Every estimator on the same throws, against the truth and the Cramér-Rao bound.

For each throw and each estimator, the crossing of the catch plane is predicted
after every frame from the frames seen so far (the thesis's Fig. 9.6-9.7, for
every method; `causal.run_causally`): online estimators are fed frame by
frame, batch ones are re-run on the frames so far (`BatchTracker`). Reported
per estimator (`EstimatorResult`): the RMS over throws of the crossing error
after each frame, the final RMSE, the worst error from sample 6 on, the
efficiency against the bound of the same frames, the average NEES of the final
crossing (2 dof, in the plane; Bar-Shalom et al. 2001, ch. 5.4) with its 95 %
interval, and the cost of one update.

The throws come in as tracks with their true release state (`TrueThrow`):
making them (simulation, rendering) is the caller's job.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from tqdm import tqdm

from estim.ballistic import registry
from estim.ballistic.crlb import crlb_crossing
from estim.ballistic.crossing import Crossing, crossing_of_state
from estim.ballistic.models import BallisticModel
from estim.ballistic.registry import EstimatorSpec
from estim.errors import InvalidInputError
from estim.evaluation.causal import Prediction, run_causally
from estim.evaluation.metrics import chi2_mean_interval, efficiency, in_plane, in_plane_covariance, nees, rmse
from estim.evaluation.results import Comparison, EstimatorResult, ThrowPredictions
from estim.geometry.plane import Plane
from estim.typing import ArrayLike, FloatArray
from estim.validation import as_float, as_float_array

THESIS_FIRST_SAMPLE = 6  # predictions from sample 6 on (Lund 2002, section 9)


@dataclass(frozen=True)
class Setup:
    """What every throw of a comparison shares.

    Attributes
    ----------
    sensor : StereoRig, Rig or sensor model
        The first argument of the estimators.
    plane : Plane
        The catch plane.
    sigma_px : float or None
        Pixel noise the estimators (and the bound) assume [px]; None for a sensor
        model, which carries its own noise.
    g : float
        Gravity [m/s^2], of the truth and of the estimators.
    drag_k_per_m : float
        The true drag constant [1/m] (the truth's crossing, the bound of drag-aware estimators).
    frame_period_s : float
        Camera frame period [s] (to express costs as a fraction of a frame).
    spin_radps : array, shape (3,), optional
        The true spin omega in world [rad/s] (None: no spin).
    magnus_k : float
        The ball's Magnus constant k_M (known to every spin-aware estimator).
    """

    sensor: object
    plane: Plane
    sigma_px: float | None
    g: float
    drag_k_per_m: float = 0.0
    frame_period_s: float = 1.0 / 30.0
    spin_radps: tuple[float, float, float] | None = None
    magnus_k: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.plane, Plane):
            raise InvalidInputError(f"plane must be an estim.Plane, got {type(self.plane).__name__}")
        for name in ("sigma_px", "frame_period_s"):
            if name != "sigma_px" or self.sigma_px is not None:
                object.__setattr__(self, name, as_float(getattr(self, name), name, positive=True))
        for name in ("drag_k_per_m", "magnus_k"):
            object.__setattr__(self, name, as_float(getattr(self, name), name, min=0.0))
        if self.spin_radps is not None:
            w = np.asarray(self.spin_radps, dtype=np.float64)
            if w.shape != (3,) or not np.isfinite(w).all():
                raise InvalidInputError(f"spin_radps must be 3 finite numbers [rad/s], got {self.spin_radps!r}")
            if self.magnus_k <= 0:
                raise InvalidInputError("a spinning flight needs the ball's Magnus constant magnus_k > 0")
            object.__setattr__(self, "spin_radps", tuple(float(c) for c in w))

    @property
    def has_spin(self) -> bool:
        return self.spin_radps is not None and any(self.spin_radps)

    @property
    def true_model(self) -> BallisticModel:
        """The motion model of the truth (gravity, drag, spin)."""
        if not self.has_spin:
            return BallisticModel(self.g, self.drag_k_per_m)
        return BallisticModel(self.g, self.drag_k_per_m, magnus_k=self.magnus_k,
                              spin_radps=self.spin_radps)  # type: ignore[arg-type]


@dataclass(frozen=True)
class TrueThrow:
    """One throw: the detections and the true state [p_world, v_world] (6,) at `t_state_s`.

    `spin_radps` (3,) [rad/s] is this throw's true spin when it differs from throw to
    throw (None: the `Setup`'s); it sets the truth's crossing and the bound.
    """

    track: object
    state_true: FloatArray
    t_state_s: float = 0.0
    spin_radps: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        x = np.asarray(self.state_true, dtype=np.float64)
        if x.shape != (6,) or not np.isfinite(x).all():
            raise InvalidInputError(f"state_true must be a finite (6,) [p_world, v_world], got shape {x.shape}")
        object.__setattr__(self, "state_true", x)
        if self.spin_radps is not None:
            w = np.asarray(self.spin_radps, dtype=np.float64)
            if w.shape != (3,) or not np.isfinite(w).all():
                raise InvalidInputError(f"spin_radps must be 3 finite numbers [rad/s], got {self.spin_radps!r}")
            object.__setattr__(self, "spin_radps", tuple(float(c) for c in w))

    @classmethod
    def of(cls, throw: object) -> TrueThrow:
        """From a recorded throw with `track`, `p0_world`, `v0_world` and `spin_radps` (`estim.io.Throw`)."""
        spin = getattr(throw, "spin_radps", None)
        spin = None if spin is None or not np.any(spin) else tuple(np.asarray(spin, dtype=np.float64))
        return cls(throw.track, np.concatenate([throw.p0_world, throw.v0_world]),  # type: ignore[attr-defined]
                   spin_radps=spin)


@dataclass(frozen=True)
class Contender:
    """One row of a comparison: its name, an estimator, and the physical constants it is GIVEN.

    ``Contender("gtsam_known_drag", registry.parse("gtsam", online=False), drag=k)`` is the
    batch smoother told the true drag constant; `drag` and `spin` are never estimated here
    (that is the spec's name: "gtsam_drag").
    """

    name: str
    spec: EstimatorSpec
    drag: float | None = None
    spin: ArrayLike | None = field(default=None)

    @classmethod
    def of(cls, estimator: Contender | EstimatorSpec | str) -> Contender:
        """A contender from a spec or a name (the row takes the estimator's name), or itself."""
        if isinstance(estimator, Contender):
            return estimator
        spec = estimator if isinstance(estimator, EstimatorSpec) else registry.parse(estimator)
        return cls(spec.name, spec)

    @property
    def models_drag(self) -> bool:
        """Whether the estimator's motion model has drag (given or estimated)."""
        return self.spec.estimate_drag or self.drag is not None

    @property
    def models_spin(self) -> bool:
        """Whether the estimator's motion model has spin (given or estimated)."""
        return self.spec.estimate_spin or self.spin is not None

    def make_tracker(self, setup: Setup) -> registry.CausalEstimator:
        return self.spec.make_tracker(setup.sensor, sigma_px=setup.sigma_px, g=setup.g, drag=self.drag,
                                      spin=self.spin, magnus_k=setup.magnus_k if self.models_spin else None)


def default_contenders(drag_k_per_m: float = 0.0, spin_radps: ArrayLike | None = None) -> tuple[Contender, ...]:
    """`registry.default_estimators` for a flight with this drag and spin, and (with either) the
    batch smoother given the true constants ("gtsam_known_drag", "gtsam_known_spin", ...)."""
    drag_k_per_m = as_float(drag_k_per_m, "drag_k_per_m", min=0.0)
    if spin_radps is not None:
        spin_radps = as_float_array(spin_radps, "spin_radps", (3,))
    has_drag = drag_k_per_m > 0
    has_spin = spin_radps is not None and bool(np.any(spin_radps))
    rows = [Contender.of(s) for s in registry.default_estimators(has_drag=has_drag, has_spin=has_spin)]
    if has_drag or has_spin:
        name = "gtsam_known" + ("_drag" if has_drag else "") + ("_spin" if has_spin else "")
        rows.append(Contender(name, registry.parse("gtsam"), drag=float(drag_k_per_m) if has_drag else None,
                              spin=tuple(np.asarray(spin_radps, dtype=np.float64)) if has_spin else None))
    return tuple(rows)


@dataclass(frozen=True)
class RowOutcome:
    """One contender on one throw: what the statistics of a comparison are made of.

    Attributes
    ----------
    error_m : array, shape (N, 2)
        In-plane crossing error predicted after each frame [m]; NaN where none.
    cost_s : float
        Online: median `update` once initialised; batch: the solve at the last
        frame with a detection [s] (NaN if it never gave an estimate).
    final_cov_m2 : array, shape (2, 2) or None
        In-plane covariance of the final crossing (None: no final crossing).
    bound_trace_m2 : float
        Trace of the Cramér-Rao bound of the crossing point (NaN: no final crossing).
    run_s : float
        Wall time of the whole causal run: every update and every crossing predicted [s].
    predictions : tuple of (Prediction or None), or None
        Kept only when asked (`evaluate_throw(keep_predictions=True)`).
    """

    error_m: FloatArray
    cost_s: float
    final_cov_m2: FloatArray | None
    bound_trace_m2: float
    run_s: float = float("nan")
    predictions: tuple[Prediction | None, ...] | None = None


def _cost_of_update(online: bool, update_s: FloatArray, initialised: np.ndarray, used: np.ndarray) -> float:
    """Online: the median `update` once initialised; batch: the solve at the last frame with a detection."""
    if online:
        return float(np.median(update_s[initialised])) if initialised.any() else float("nan")
    return float(update_s[used[-1]]) if used.size and initialised[used[-1]] else float("nan")


def _rows(contenders: Sequence[Contender | EstimatorSpec | str] | None, setup: Setup) -> list[Contender]:
    rows = [Contender.of(c) for c in (contenders if contenders is not None
                                      else default_contenders(setup.drag_k_per_m, setup.spin_radps))]
    names = [r.name for r in rows]
    if len(set(names)) != len(names):
        raise InvalidInputError(f"contenders need distinct names, got {names}")
    return rows


def evaluate_throw(throw: TrueThrow, setup: Setup, contenders: Sequence[Contender | EstimatorSpec | str] | None = None,
                   *, keep_predictions: bool = False) -> dict[str, RowOutcome]:
    """Every contender on one throw (depends on nothing else: throws can be evaluated anywhere, in any order).

    The bound is computed once per (drag modelled, drag estimated) pair and shared by the rows.
    """
    if not isinstance(throw, TrueThrow):
        raise InvalidInputError(f"throws must be TrueThrow values, got {type(throw).__name__}")
    rows = _rows(contenders, setup)
    plane = setup.plane
    t_s, z = registry.track_arrays(throw.track)
    truth = truth_crossing(setup, throw)
    used = np.flatnonzero(np.isfinite(z).reshape(len(t_s), -1).any(axis=1))
    bounds: dict[tuple[float, bool, tuple[float, float, float] | None, bool], float] = {}
    out: dict[str, RowOutcome] = {}
    for row in rows:
        t_run = time.perf_counter()
        run = run_causally(row.make_tracker(setup), t_s, z, plane)
        run_s = time.perf_counter() - t_run
        err = np.full((len(t_s), 2), np.nan)
        for k, pred in enumerate(run.predictions):
            if pred is not None and pred.crossing is not None:
                err[k] = in_plane(plane, pred.crossing.p_world - truth.p_world)
        initialised = np.array([p is not None for p in run.predictions], dtype=bool)
        cost = _cost_of_update(row.spec.online, run.update_s, initialised, used)
        last = run.predictions[-1]
        final_cov, bound_trace = None, float("nan")
        if last is not None and last.crossing is not None:
            final_cov = in_plane_covariance(plane, last.crossing.cov_p[None])[0]
            # the bound of the estimator's own motion model on the true trajectory
            spin = (throw.spin_radps or setup.spin_radps or (0.0, 0.0, 0.0)) if row.models_spin else None
            key = (setup.drag_k_per_m if row.models_drag else 0.0, row.spec.estimate_drag, spin,
                   row.spec.estimate_spin)
            if key not in bounds:
                bound = crlb_crossing(setup.sensor, t_s, throw.state_true, setup.sigma_px, plane,
                                      g=setup.g, drag_k_per_m=key[0], estimate_drag=key[1],
                                      spin_radps=spin, magnus_k=setup.magnus_k if spin is not None else 0.0,
                                      estimate_spin=key[3], detected=np.isfinite(z).all(axis=-1),
                                      t_state_s=throw.t_state_s)
                bounds[key] = float(np.trace(bound.cov_p))
            bound_trace = bounds[key]
        out[row.name] = RowOutcome(err, cost, final_cov, bound_trace, run_s,
                                   run.predictions if keep_predictions else None)
    return out


def compare_estimators(
    throws: Iterable[TrueThrow],
    setup: Setup,
    contenders: Sequence[Contender | EstimatorSpec | str] | None = None,
    *,
    scenario: str = "",
    seed: int = 0,
    mode: str = "",
    n_throws: int | None = None,
    progress: bool = False,
) -> Comparison:
    """Run every contender on every throw (module docstring).

    Parameters
    ----------
    throws : iterable of TrueThrow
    setup : Setup
    contenders : sequence of Contender, EstimatorSpec or name, optional
        Default `default_contenders(setup.drag_k_per_m, setup.spin_radps)`.
    scenario, seed, mode : labels of the comparison (what made the throws)
    n_throws : int, optional
        How many throws the iterable yields (for the progress bar).
    progress : bool
        Show a progress bar.

    Returns
    -------
    Comparison
        With the first throw's predictions in `first_throw`.
    """
    rows = _rows(contenders, setup)
    outcomes: list[dict[str, RowOutcome]] = []
    first: ThrowPredictions | None = None
    for throw in tqdm(throws, total=n_throws, desc=f"compare {scenario}".strip(), unit="throw", disable=not progress):
        outcome = evaluate_throw(throw, setup, rows, keep_predictions=first is None)
        if first is None:
            first = ThrowPredictions(truth_crossing(setup, throw),
                                     {name: o.predictions for name, o in outcome.items()})  # type: ignore[misc]
            outcome = {name: replace(o, predictions=None) for name, o in outcome.items()}
        outcomes.append(outcome)
    return summarise(outcomes, setup, rows, scenario=scenario, seed=seed, mode=mode, first_throw=first)


def summarise(outcomes: Sequence[Mapping[str, RowOutcome]], setup: Setup,
              contenders: Sequence[Contender | EstimatorSpec | str] | None = None, *, scenario: str = "",
              seed: int = 0, mode: str = "", first_throw: ThrowPredictions | None = None) -> Comparison:
    """The Monte-Carlo statistics of per-throw outcomes (`evaluate_throw`, in throw order)."""
    rows = _rows(contenders, setup)
    if not outcomes:
        raise InvalidInputError("throws is empty: a comparison needs at least one throw")
    n_frames = {o[rows[0].name].error_m.shape[0] for o in outcomes}
    if len(n_frames) != 1:
        raise InvalidInputError(f"every throw needs the same number of frames, got {sorted(n_frames)}")
    results = tuple(_summarise(row.name, [o[row.name] for o in outcomes], setup.frame_period_s) for row in rows)
    return Comparison(scenario, int(seed), mode, len(outcomes), results, first_throw=first_throw)


def _summarise(name: str, outcomes: list[RowOutcome], frame_period_s: float) -> EstimatorResult:
    """The statistics of one row over the throws (`EstimatorResult`)."""
    errs = np.stack([o.error_m for o in outcomes])                # (T, N, 2)
    norms = np.linalg.norm(errs, axis=2)                          # (T, N), NaN where no prediction
    counts = np.isfinite(norms).sum(axis=0)
    sums = np.nansum(norms**2, axis=0)
    per_frame = np.where(counts > 0, np.sqrt(sums / np.maximum(counts, 1)), np.nan)
    from_6 = norms[:, THESIS_FIRST_SAMPLE - 1:]
    max6 = float(np.nanmax(from_6)) if np.isfinite(from_6).any() else float("nan")
    done = [o for o in outcomes if o.final_cov_m2 is not None]
    if done:
        fe = np.array([o.error_m[-1] for o in done])
        final_rmse = rmse(fe)
        bound_rms = float(np.sqrt(np.mean([o.bound_trace_m2 for o in done])))
        nees_vals = nees(fe, np.array([o.final_cov_m2 for o in done]))
        interval = chi2_mean_interval(2, len(nees_vals))
        nees_mean = float(nees_vals.mean())
    else:
        final_rmse = bound_rms = nees_mean = float("nan")
        interval = (float("nan"), float("nan"))
    costs = np.array([o.cost_s for o in outcomes])
    cost = float(np.nanmean(costs)) if np.isfinite(costs).any() else float("nan")
    return EstimatorResult(
        name=name, per_frame_rms_mm=1e3 * per_frame, final_rmse_mm=1e3 * final_rmse,
        max_error_from_6_mm=1e3 * max6, bound_rms_mm=1e3 * bound_rms,
        efficiency=efficiency(final_rmse, bound_rms) if 0 < bound_rms < np.inf else float("nan"), nees_mean=nees_mean,
        nees_interval=interval, cost_per_update_ms=1e3 * cost, frame_period_s=frame_period_s,
        n_throws=len(outcomes), n_failed=len(outcomes) - len(done),
        run_s_per_throw=float(np.mean([o.run_s for o in outcomes])))


def truth_crossing(setup: Setup, throw: TrueThrow) -> Crossing:
    """The true crossing of a throw (the model crossing of its true state, with its own spin if it has one)."""
    model = setup.true_model
    if throw.spin_radps is not None:
        model = replace(setup, spin_radps=throw.spin_radps).true_model
    return crossing_of_state(model, throw.t_state_s, throw.state_true, np.zeros((6, 6)), setup.plane)
