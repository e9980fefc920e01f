"""The cross-validated benchmark: the table-tennis data's 5-fold protocol, and the same on any file of flights.

For each fold f: priors are learned from the shots of the other folds
(`FlightPriors.learn` on their whole-flight fits, then `calibration.calibrate` on their
windows), and every shot of fold f is predicted from its window: its first ``n_frames``
rows, or its first ``window_s`` seconds (the same stretch of flight at any rate).

The table-tennis data brings its folds (``cv_fold``); a file of recorded flights gets them
from `with_folds` (a seeded permutation cut into contiguous folds; on the data's 166
evaluated shots, 5 folds and seed 0 give the source's folds exactly). The table the events
are measured against is found from the bounces (``table="auto"``, `events.find_table`) or
given (a level `Table`, which the predictor then takes as its contact plane too).

Scores (docs: the data set's README says what is known of the source's metric):

- ``error_mm``: distance between the predicted and the measured rising crossing of the
  height (z = 250 mm for the data set) after the first bounce, each at its own time (the
  compared definition);
- ``error_at_measured_t_mm``: distance between the predicted flight at the **measured**
  crossing time and the measured crossing point (the other plausible definition; the
  predicted flight there is p_c + v_c (t_meas - t_pred), first order in the time error);
- ``t_error_ms``: predicted minus measured crossing time;
- ``bounce_error_mm``: predicted first-bounce point against the one found from the measured
  flight (the meeting point of the fits before and after it, `whole_flight`);
- coverage: the share of shots whose measured crossing (x, y) lies in the predicted 95 %
  ellipse (the crossing height is fixed, so the region is 2-D).

A test shot that cannot be predicted is skipped and counted, never raised on: its window
holds fewer than 4 points (``too_few_frames``), reaches its measured first bounce
(``bounce_in_window``: the predictor fits a free flight), or its fit finds no finite state
(``no_fit``). A shot without a whole-flight fit (`whole_flight.SKIP_REASONS`) is no
training shot; the summary counts both.

The whole-flight fits of every shot are made once: a shot's fit uses that shot alone
(`batch_lm` freezes converged members, so batching does not mix shots), and fold f's
priors read only the fits of the other folds' shots.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from estim.ballistic.motion import DEFAULT_G
from estim.ballistic.motion.table import Table
from estim.errors import InsufficientDataError, InvalidInputError
from estim.evaluation.stats import coverage, paired_bootstrap, summary_stats
from estim.flights.calibration import calibrate
from estim.flights.events import (
    BUNDLED_TABLE,
    CROSSING_Z_M,
    MeasuredEvents,
    crossing_height,
    find_table,
    measured_events,
    table_tilt_deg,
)
from estim.flights.predictor import (
    BACKENDS,
    DEFAULT_N_FRAMES,
    CrossingPrediction,
    fit_map_lm_grouped,
    predict_crossing,
    propagate_crossings,
    window,
    window_rows,
)
from estim.flights.priors import ABLATIONS, FlightPriors, ModelConfig
from estim.flights.whole_flight import WholeFlightFit, fit_whole_flights_or_skip
from estim.io.flights import PREDICTORS, RecordedFlights, Shot, TableTennisFlights
from estim.parallel import ExecutorSpec, executor_scope, parallel_map
from estim.validation import as_float, as_int

N_FOLDS = 5
MAX_SHOTS = 10_000_000  # shots `assign_folds` deals out: a file of flights holds far fewer (bounds its memory)
N_BOOTSTRAP = 10_000
SKIP_STATUSES = ("too_few_frames", "bounce_in_window", "no_fit")
DEFAULT_CONFIG = ModelConfig()
FlightData = TableTennisFlights | RecordedFlights


@dataclass(frozen=True, eq=False)
class ShotResult:
    """One test shot. ``status`` is the measured flight's (the source's names), or
    ``no_predicted_crossing`` when it has a crossing and the prediction has none, or one of
    `SKIP_STATUSES` when it was not predicted (``prediction`` None)."""

    shot_id: str
    cv_fold: int
    status: str
    prediction: CrossingPrediction | None
    events: MeasuredEvents
    error_mm: float
    error_at_measured_t_mm: float
    t_error_ms: float
    bounce_error_mm: float
    mahalanobis2: float
    latency_ms: float


@dataclass(frozen=True, eq=False)
class BenchmarkResult:
    """All test shots of the folds and their summary (`summarize`). ``n_frames`` is None for a
    time window (``window_s`` [s])."""

    n_frames: int | None
    backend: str
    config: ModelConfig
    shots: tuple[ShotResult, ...]
    priors: tuple[FlightPriors, ...]
    wall_s: float
    summary: dict
    window_s: float | None = None
    folds: tuple[int, ...] = tuple(range(N_FOLDS))
    data: FlightData | None = None


@dataclass(frozen=True, eq=False)
class Prepared:
    """What every run shares: the data, each evaluated shot's events and whole-flight fit
    (under gravity `g` [m/s^2], which every run's `ModelConfig.g` must match).

    Attributes
    ----------
    table : the table the events are measured against (found or given)
    table_given : whether `table` was given (then the predictor's contact plane too)
    z_cross_m : the crossing height [m] of the events, a z of the data's frame
    skipped : shot id -> why it has no whole-flight fit (`whole_flight.SKIP_REASONS`)
    level_z_m : height [m] of the level table of the "no table fit" ablation
    """

    data: FlightData
    shots: tuple[Shot, ...]
    events: tuple[MeasuredEvents, ...]
    fits: dict[str, WholeFlightFit]
    fit_wall_s: float
    g: float = DEFAULT_G
    table: Table = BUNDLED_TABLE
    table_given: bool = False
    z_cross_m: float = CROSSING_Z_M
    skipped: dict[str, str] = field(default_factory=dict)
    level_z_m: float = 0.0


def assign_folds(n_shots: int, n_folds: int = N_FOLDS, seed: int = 0) -> np.ndarray:
    """(n_shots,) folds 0 .. n_folds - 1: ``np.random.default_rng(seed).permutation(n_shots)`` cut
    into contiguous folds, the first ``n_shots % n_folds`` one shot larger (scikit-learn's
    shuffled KFold layout). On the table-tennis data's 166 evaluated shots in file order, 5
    folds and seed 0 are the source's ``cv_fold``."""
    n_shots = as_int(n_shots, "n_shots", min=1, max=MAX_SHOTS)
    n_folds = as_int(n_folds, "n_folds", min=2)
    seed = as_int(seed, "seed", min=0)
    if n_folds > n_shots:
        raise InsufficientDataError(f"{n_shots} shots cannot make {n_folds} folds")
    order = np.random.default_rng(seed).permutation(n_shots)
    sizes = np.full(n_folds, n_shots // n_folds)
    sizes[: n_shots % n_folds] += 1
    folds = np.empty(n_shots, dtype=int)
    start = 0
    for k, size in enumerate(sizes):
        folds[order[start:start + size]] = k
        start += size
    return folds


def with_folds(data: RecordedFlights, n_folds: int = N_FOLDS, seed: int = 0) -> RecordedFlights:
    """`data` with its shots' ``cv_fold`` assigned by `assign_folds` in the file's order."""
    if not isinstance(data, RecordedFlights):
        raise InvalidInputError(f"data must be RecordedFlights (load_recorded_flights), got {type(data).__name__}")
    folds = assign_folds(len(data.shots), n_folds, seed)
    return dataclasses.replace(data, shots=tuple(dataclasses.replace(s, cv_fold=int(f))
                                                 for s, f in zip(data.shots, folds, strict=True)))


def given_table(z_m: float) -> Table:
    """The level table, playing surface at z = `z_m` [m], unbounded (``--table z=Z``)."""
    return Table.level(as_float(z_m, "table height z [m]"), size_m=(math.inf, math.inf))


def prepare(data: FlightData, shots: Sequence[Shot] | None = None, *, g: float = DEFAULT_G,
            table: str | Table = "auto", z_cross_m: float | None = None) -> Prepared:
    """Events and whole-flight fits of `shots` (default: the evaluated ones) under gravity `g` [m/s^2].

    Parameters
    ----------
    table : ``"auto"``: found from the shots' bounces (`events.find_table`); or a level `Table`
        (`given_table`), which the predictor takes as its contact plane too
    z_cross_m : the crossing height [m] (a z of the data's frame); default 250 mm: for the
        table-tennis data z = 0.25, for other data 0.25 above the table's playing surface at its centre

    Raises
    ------
    InsufficientDataError
        ``"auto"`` and too few bounces to find a table.
    InvalidInputError
        A bad argument, or a found table tilted from z (the data's z is not up).
    """
    g = as_float(g, "g", min=0.0)
    if not isinstance(data, (TableTennisFlights, RecordedFlights)):
        raise InvalidInputError(f"data must be TableTennisFlights or RecordedFlights, got {type(data).__name__}")
    shots = tuple(data.evaluated if shots is None else shots)
    if not shots:
        raise InsufficientDataError("no shots to prepare")
    what = "the table-tennis data" if isinstance(data, TableTennisFlights) else data.name
    if isinstance(table, Table):
        tab, is_given = table, True
    elif table == "auto":
        tab, is_given = find_table([s.track for s in shots], what=what), False
    else:
        raise InvalidInputError(f"table must be 'auto' or an estim Table, got {table!r}")
    if z_cross_m is None and isinstance(data, TableTennisFlights):
        z_cross_m = CROSSING_Z_M
    z_cross_m = crossing_height(tab, z_cross_m)
    events = tuple(measured_events(s.track, z_cross_m, tab) for s in shots)
    t0 = time.perf_counter()
    with_bounce = [s for s, e in zip(shots, events, strict=True) if e.bounce_index >= 0]
    fits_or_none, reasons = fit_whole_flights_or_skip([s.track for s in with_bounce], g=g, table=tab)
    fits = {s.shot_id: f for s, f in zip(with_bounce, fits_or_none, strict=True) if f is not None}
    skipped = {s.shot_id: why for s, why in zip(with_bounce, reasons, strict=True) if why}
    skipped.update({s.shot_id: "no_bounce" for s, e in zip(shots, events, strict=True) if e.bounce_index < 0})
    level_z = 0.0 if isinstance(data, TableTennisFlights) else float(tab.point_m[2])
    return Prepared(data, shots, events, fits, time.perf_counter() - t0, g, tab, is_given, z_cross_m, skipped,
                    level_z)


def _check_prepared(prep: object) -> Prepared:
    """`prep` when it is a `Prepared` (made by `prepare`), or `InvalidInputError`."""
    if not isinstance(prep, Prepared):
        raise InvalidInputError(f"prep must be the Prepared of benchmark.prepare(data), got {type(prep).__name__}")
    return prep


def _check_config(config: object) -> ModelConfig:
    """`config` when it is a `ModelConfig`, or `InvalidInputError`."""
    if not isinstance(config, ModelConfig):
        raise InvalidInputError(f"config must be an estim.flights ModelConfig, got {type(config).__name__}")
    return config


def _check_backend(backend: object) -> str:
    if not (isinstance(backend, str) and backend in BACKENDS):
        raise InvalidInputError(f"backend must be one of {BACKENDS}, got {backend!r}")
    return backend


def _iterable(values: object, name: str, what: str) -> list:
    """The items of `values` (any iterable but a string or a mapping), or `InvalidInputError`."""
    if isinstance(values, (str, bytes, dict)):
        raise InvalidInputError(f"{name} must be a sequence of {what}, got {type(values).__name__} {values!r}")
    try:
        return list(values)  # type: ignore[call-overload]
    except TypeError:
        raise InvalidInputError(f"{name} must be a sequence of {what}, got {type(values).__name__} "
                                f"{values!r}") from None


def _frames_or_seconds(n_frames: int | None, window_s: float | None) -> tuple[int | None, float | None]:
    if n_frames is not None and window_s is not None:
        raise InvalidInputError(f"give n_frames or window_s, not both (got {n_frames!r} and {window_s!r})")
    if window_s is not None:
        return None, as_float(window_s, "window_s [s]", positive=True)
    return as_int(DEFAULT_N_FRAMES if n_frames is None else n_frames, "n_frames", min=4), None


def learn_fold_priors(prep: Prepared, fold: int | None, n_frames: int | None = None, config: ModelConfig = DEFAULT_CONFIG,
                      *, window_s: float | None = None) -> FlightPriors:
    """Priors for test fold `fold`: from the other folds' shots only (`fold` None: from every shot
    with a whole-flight fit), calibrated on windows of `n_frames` rows or `window_s` seconds.

    Raises
    ------
    InvalidInputError
        `config.g` differs from the gravity of the prepared whole-flight fits.
    InsufficientDataError
        Fewer than 10 training shots with whole-flight fits, or none to calibrate on.
    """
    prep, config = _check_prepared(prep), _check_config(config)
    if fold is not None:
        fold = as_int(fold, "fold", min=0)
    if config.g != prep.g:
        raise InvalidInputError(f"config.g = {config.g} m/s^2 but the shots were prepared with g = {prep.g} m/s^2: "
                                "call prepare(..., g=config.g)")
    n_frames, window_s = _frames_or_seconds(n_frames, window_s)
    train = [i for i, s in enumerate(prep.shots) if (fold is None or s.cv_fold != fold) and s.shot_id in prep.fits]
    priors = FlightPriors.learn([prep.fits[prep.shots[i].shot_id] for i in train],
                                [prep.shots[i].shot_id for i in train], config,
                                table=prep.table if prep.table_given else None, level_z_m=prep.level_z_m)
    if not config.calibrate:
        return priors
    return calibrate(priors, [prep.shots[i].track for i in train], [prep.fits[prep.shots[i].shot_id] for i in train],
                     [prep.events[i] for i in train], n_frames, window_s=window_s, z_cross_m=prep.z_cross_m)


def _score(shot: Shot, ev: MeasuredEvents, fit: WholeFlightFit | None, pred: CrossingPrediction | None,
           latency_ms: float, skip: str = "") -> ShotResult:
    nan = float("nan")
    status = ev.status
    err = err_t = t_err = d2 = nan
    b_err = nan
    fold = -1 if shot.cv_fold is None else int(shot.cv_fold)
    if pred is None:
        return ShotResult(shot.shot_id, fold, skip, None, ev, err, err_t, t_err, b_err, d2, latency_ms)
    if fit is not None and np.isfinite(pred.p_bounce).all():
        b_err = 1e3 * float(np.linalg.norm(pred.p_bounce - fit.p_bounce))
    if status == "ok":
        if pred.status != "ok":
            status = "no_predicted_crossing"
        else:
            err = 1e3 * float(np.linalg.norm(pred.p_world - ev.crossing_p_world))
            dt = ev.crossing_t_s - pred.t_s
            v_c = pred.rollout.v_cross[0]
            err_t = 1e3 * float(np.linalg.norm(pred.p_world + v_c * dt - ev.crossing_p_world))
            t_err = 1e3 * (pred.t_s - ev.crossing_t_s)
            d = (pred.p_world - ev.crossing_p_world)[:2]
            try:
                d2 = float(d @ np.linalg.solve(pred.cov_p[:2, :2], d))
            except np.linalg.LinAlgError:  # a degenerate spread of the sigma points: no region to score
                d2 = nan
    return ShotResult(shot.shot_id, fold, status, pred, ev, err, err_t, t_err, b_err, d2, latency_ms)


def run_benchmark(prep: Prepared, *, n_frames: int | None = None, backend: str = "gtsam",
                  config: ModelConfig = DEFAULT_CONFIG, folds: Sequence[int] | None = None,
                  executor: ExecutorSpec = None, window_s: float | None = None, progress: bool = False,
                  seed: int = 0) -> BenchmarkResult:
    """The k-fold cross-validation of `predict_crossing` on the prepared shots.

    Each prediction sees the first `n_frames` rows of its shot (default `DEFAULT_N_FRAMES`) or,
    with `window_s` [s], those within `window_s` of its first row. `folds`: the test folds
    (default: every fold of the prepared shots). ``backend="lm"`` fits all of a fold's shots
    in one vectorised solve (the fast path; its latency is the fold's time divided by its
    shots); ``"gtsam"`` and ``"ukf"`` call `predict_crossing` once per shot and time each
    call. Each fold is one task of `estim.parallel.parallel_map` on `executor` (None: a plain
    loop; `progress`: a bar over the folds); a fold depends only on the prepared shots, so the
    predictions are the same on any executor (the latencies are measured where the fold ran).
    `seed` seeds the paired bootstrap of the summary.
    """
    prep, config, backend = _check_prepared(prep), _check_config(config), _check_backend(backend)
    n_frames, window_s = _frames_or_seconds(n_frames, window_s)
    seed = as_int(seed, "seed", min=0)
    if folds is None:
        folds = sorted({int(s.cv_fold) for s in prep.shots if s.cv_fold is not None})
    folds = tuple(as_int(f, f"folds[{k}]", min=0) for k, f in enumerate(_iterable(folds, "folds", "fold numbers")))
    if not folds:
        raise InsufficientDataError("the prepared shots have no folds (RecordedFlights: use with_folds)")
    t_start = time.perf_counter()
    runs = parallel_map(functools.partial(_run_fold, prep, n_frames, window_s, backend, config), list(folds),
                        executor=executor, chunk_size=1, progress=progress, desc="folds", unit="fold")
    all_priors = [priors for priors, _ in runs]
    results = [r for _, fold_results in runs for r in fold_results]
    order = {s.shot_id: k for k, s in enumerate(prep.shots)}
    results.sort(key=lambda r: order[r.shot_id])
    wall = time.perf_counter() - t_start
    summary = summarize(results, prep.data, backend=backend, n_frames=n_frames, wall_s=wall, seed=seed,
                        window_s=window_s, z_cross_m=prep.z_cross_m)
    summary.update(preparation_summary(prep))
    summary["n_folds"] = len(folds)
    return BenchmarkResult(n_frames, backend, config, tuple(results), tuple(all_priors), wall, summary, window_s,
                           folds, prep.data)


def preparation_summary(prep: Prepared) -> dict:
    """The table and the whole-flight fits of a preparation, for a summary."""
    t = _check_prepared(prep).table
    return {
        "table": {"given": prep.table_given, "point_m": [float(v) for v in t.point_m],
                  "normal": [float(v) for v in t.normal], "tilt_deg": table_tilt_deg(t)},
        "whole_flight_fits": {"n_fitted": len(prep.fits), "n_skipped": len(prep.skipped),
                              "skipped": dict(sorted(Counter(prep.skipped.values()).items()))},
    }


def predict_shots(prep: Prepared, idx: Sequence[int], priors: FlightPriors, *, n_frames: int | None,
                  window_s: float | None, backend: str) -> list[ShotResult]:
    """Predict the shots `idx` of `prep` with `priors` and score each against its measured events."""
    n_frames, window_s = _frames_or_seconds(n_frames, window_s)
    skip: dict[int, str] = {}
    wins: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for i in idx:
        try:
            t, p = window(prep.shots[i].track, n_frames, window_s=window_s)
        except InsufficientDataError:
            skip[i] = "too_few_frames"
            continue
        ib = prep.events[i].bounce_index
        if ib >= 0 and t[-1] >= prep.shots[i].track.t_s[ib]:
            skip[i] = "bounce_in_window"
            continue
        wins[i] = (t, p)
    n_seen = n_frames if window_s is None else None
    preds: dict[int, CrossingPrediction] = {}
    lat: dict[int, float] = {}
    if backend == "lm":
        t0 = time.perf_counter()
        todo = list(wins)
        xs, covs = fit_map_lm_grouped([(wins[i][0] - wins[i][0][0], wins[i][1]) for i in todo], priors)
        finite = [j for j in range(len(todo)) if np.isfinite(xs[j]).all() and np.isfinite(covs[j]).all()]
        skip.update({todo[j]: "no_fit" for j in range(len(todo)) if j not in set(finite)})
        todo, xs, covs = [todo[j] for j in finite], xs[finite], covs[finite]
        for size in sorted({wins[i][0].shape[0] for i in todo}):  # one rollout per window length
            sel = [j for j, i in enumerate(todo) if wins[i][0].shape[0] == size]
            ps = propagate_crossings([wins[todo[j]][0][0] for j in sel], priors.corrected(xs[sel]), covs[sel], priors,
                                     z_cross_m=prep.z_cross_m, backend=backend, n_frames=0)
            for j, pr in zip(sel, ps, strict=True):
                i = todo[j]
                rows = n_seen if n_seen is not None else window_rows(prep.shots[i].track, window_s)
                preds[i] = dataclasses.replace(pr, n_frames=rows)
        each = 1e3 * (time.perf_counter() - t0) / max(len(idx), 1)
        lat = {i: each for i in idx}
    else:
        for i in wins:
            t0 = time.perf_counter()
            try:
                preds[i] = predict_crossing(prep.shots[i].track, priors, n_frames=n_frames, window_s=window_s,
                                            backend=backend, z_cross_m=prep.z_cross_m)
            except InsufficientDataError:
                skip[i] = "no_fit"
            lat[i] = 1e3 * (time.perf_counter() - t0)
    out = []
    for i in idx:
        s = prep.shots[i]
        out.append(_score(s, prep.events[i], prep.fits.get(s.shot_id), preds.get(i), lat.get(i, 0.0),
                          skip.get(i, "")))
    return out


def _run_fold(prep: Prepared, n_frames: int | None, window_s: float | None, backend: str, config: ModelConfig,
              fold: int) -> tuple[FlightPriors, list[ShotResult]]:
    """One fold of `run_benchmark` (one task when run on an executor): its priors and its test shots."""
    priors = learn_fold_priors(prep, fold, n_frames, config, window_s=window_s)
    test = [i for i, s in enumerate(prep.shots) if s.cv_fold == fold]
    return priors, predict_shots(prep, test, priors, n_frames=n_frames, window_s=window_s, backend=backend)


def summarize(results: Sequence[ShotResult], data: FlightData | None, *, backend: str, n_frames: int | None,
              wall_s: float, seed: int = 0, window_s: float | None = None,
              z_cross_m: float = CROSSING_Z_M) -> dict:
    """Medians, means, p90s, crossing-time and first-bounce errors, coverage and latency; the shots
    skipped (by status); and, for the table-tennis data, paired bootstrap CIs against each published
    predictor (on the shots both scored)."""
    rng = np.random.default_rng(seed)
    ours = {r.shot_id: r for r in results}
    scored = [r for r in results if r.status in ("ok", "no_predicted_crossing")]
    err = np.array([r.error_mm for r in scored])
    d2 = np.array([r.mahalanobis2 for r in scored])
    predicted = [r for r in results if r.prediction is not None]
    statuses = Counter(r.status for r in results)
    out: dict = {
        "n_frames": n_frames, "window_s": window_s, "backend": backend, "n_shots": len(results),
        "n_scored": int(np.isfinite(err).sum()),
        "n_no_predicted_crossing": int(statuses["no_predicted_crossing"]),
        "n_skipped": {k: int(statuses[k]) for k in SKIP_STATUSES},
        "statuses": dict(sorted(statuses.items())),
        "z_cross_m": float(z_cross_m),
        "error_definition": f"distance between the predicted and the measured rising crossing of "
                            f"z = {1e3 * z_cross_m:.0f} mm after the first bounce, each at its own time",
        "error_mm": summary_stats(err),
        "error_at_measured_t_mm": summary_stats(np.array([r.error_at_measured_t_mm for r in scored])),
        "t_error_ms": summary_stats(np.array([r.t_error_ms for r in scored])),
        "abs_t_error_ms": summary_stats(np.abs(np.array([r.t_error_ms for r in scored]))),
        "bounce_error_mm": summary_stats(np.array([r.bounce_error_mm for r in results])),
        "coverage_95": coverage(d2, 2),
        "latency_ms": summary_stats(np.array([r.latency_ms for r in predicted])),
        "wall_s": wall_s,
        "published": {},
    }
    if not isinstance(data, TableTennisFlights):
        return out
    for name in PREDICTORS:
        pub = data.scores_of(name)
        pairs = [(ours[sid].error_mm, p.error_mm) for sid, p in pub.items()
                 if sid in ours and p.status == "ok" and np.isfinite(ours[sid].error_mm)]
        a = np.array([q[0] for q in pairs])
        b = np.array([q[1] for q in pairs])
        med, lo, hi = paired_bootstrap(a, b, rng, N_BOOTSTRAP) if pairs else (np.nan, np.nan, np.nan)
        out["published"][name] = {
            "error_mm": summary_stats(np.array([p.error_mm for sid, p in pub.items() if sid in ours])),
            "latency_ms": summary_stats(np.array([p.latency_ms for sid, p in pub.items() if sid in ours])),
            "paired": {"n_paired_shots": len(pairs), "median_diff_mm": med, "ci95_low_mm": lo, "ci95_high_mm": hi,
                       "definition": "error(estim) - error(" + name + "); negative: estim is better"},
        }
    return out


def to_json(result: BenchmarkResult, ablations: dict[str, BenchmarkResult] | None = None) -> dict:
    """The command's JSON: per shot the predicted crossing in the data's frame [mm] on its clock
    (``pred_status``: the prediction's own status, null when skipped)."""
    shots = []
    for r in result.shots:
        p = r.prediction
        ok = p is not None and p.status == "ok"
        shots.append({
            "shot_id": r.shot_id, "cv_fold": None if r.cv_fold < 0 else r.cv_fold, "status": r.status,
            "pred_status": None if p is None else p.status,
            "pred_crossing_mm": [1e3 * float(v) for v in p.p_world] if ok else None,
            "pred_crossing_t_s": float(p.t_s) if ok else None,
            "cov_crossing_mm2": (1e6 * p.cov_p).tolist() if ok else None,
            "error_mm": None if not np.isfinite(r.error_mm) else r.error_mm,
            "t_error_ms": None if not np.isfinite(r.t_error_ms) else r.t_error_ms,
            "bounce_error_mm": None if not np.isfinite(r.bounce_error_mm) else r.bounce_error_mm,
            "latency_ms": r.latency_ms,
        })
    summary = dict(result.summary)
    summary["model"] = result.config.name
    if ablations:
        summary["ablations"] = {name: res.summary for name, res in ablations.items()}
    return {"shots": shots, "summary": summary}


def run_ablations(prep: Prepared, *, n_frames: int | None = None, backend: str = "lm",
                  names: Sequence[str] = tuple(ABLATIONS), executor: ExecutorSpec = None,
                  window_s: float | None = None, seed: int = 0) -> dict[str, BenchmarkResult]:
    """`run_benchmark` once per `ABLATIONS` entry (on one cluster when `executor` starts one)."""
    _check_prepared(prep)
    names = tuple(_iterable(names, "names", "ablation names"))
    unknown = [n for n in names if not (isinstance(n, str) and n in ABLATIONS)]
    if unknown:
        raise InvalidInputError(f"names must be among {tuple(ABLATIONS)}, got {unknown[0]!r}")
    with executor_scope(executor) as ex:
        return {name: run_benchmark(prep, n_frames=n_frames, window_s=window_s, backend=backend,
                                    config=ABLATIONS[name], executor=ex, seed=seed)
                for name in names}


def learn_priors(prep: Prepared, *, n_frames: int | None = None, window_s: float | None = None,
                 config: ModelConfig = DEFAULT_CONFIG) -> FlightPriors:
    """Priors from every prepared shot with a whole-flight fit (`learn_fold_priors` without a test fold)."""
    return learn_fold_priors(prep, None, n_frames, config, window_s=window_s)


def predict_all(prep: Prepared, priors: FlightPriors, *, n_frames: int | None = None, window_s: float | None = None,
                backend: str = "gtsam", seed: int = 0) -> BenchmarkResult:
    """Every prepared shot predicted with the same `priors` (learned elsewhere), scored where its
    measured flight has the crossing."""
    prep, backend = _check_prepared(prep), _check_backend(backend)
    if not isinstance(priors, FlightPriors):
        raise InvalidInputError(f"priors must be a FlightPriors, got {type(priors).__name__}")
    n_frames, window_s = _frames_or_seconds(n_frames, window_s)
    t0 = time.perf_counter()
    results = predict_shots(prep, range(len(prep.shots)), priors, n_frames=n_frames, window_s=window_s,
                            backend=backend)
    wall = time.perf_counter() - t0
    summary = summarize(results, prep.data, backend=backend, n_frames=n_frames, wall_s=wall, seed=seed,
                        window_s=window_s, z_cross_m=prep.z_cross_m)
    summary["table"] = preparation_summary(prep)["table"]
    return BenchmarkResult(n_frames, backend, priors.config, tuple(results), (priors,), wall, summary, window_s, (),
                           prep.data)


def _fmt(x: float | None, digits: int = 1) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def format_report(result: BenchmarkResult, ablations: dict[str, BenchmarkResult] | None = None) -> str:
    """The printed table: ours beside the three published predictors, then the ablations."""
    s = result.summary
    data = result.data
    name = "table-tennis flights" if data is None or isinstance(data, TableTennisFlights) else data.name
    seen = f"first {s['n_frames']} frames" if s.get("window_s") is None else f"first {s['window_s']:g} s"
    how = f"{len(result.folds)}-fold CV" if result.folds else "predicted with given priors"
    lines = [(f"{name}: {how}, {seen}, backend {s['backend']}, "
              f"{s['n_scored']} scored shots ({s['n_no_predicted_crossing']} without a predicted crossing)"),
             f"error: {s['error_definition']}"]
    skipped = {k: v for k, v in s.get("n_skipped", {}).items() if v}
    fits = s.get("whole_flight_fits")
    if skipped or (fits and fits["n_skipped"]):
        parts = [f"{v} {k.replace('_', ' ')}" for k, v in skipped.items()]
        line = "not predicted: " + (", ".join(parts) if parts else "none")
        if fits:
            why = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in fits["skipped"].items())
            line += f";  no whole-flight fit (no training shot): {fits['n_skipped']} ({why})"
        lines.append(line)
    if "table" in s and not (data is None or isinstance(data, TableTennisFlights)):
        t = s["table"]
        lines.append(f"table: {'given' if t['given'] else 'found from the bounces'}, playing surface at z = "
                     f"{t['point_m'][2]:.3f} m at ({t['point_m'][0]:.3f}, {t['point_m'][1]:.3f}), tilted "
                     f"{t['tilt_deg']:.1f} deg")
    lines.append(f"{'predictor':16s} {'median':>7s} {'mean':>7s} {'p90':>7s}   "
                 f"{'paired median diff [95% CI] (mm)':34s} {'latency ms':>10s}")
    e = s["error_mm"]
    lines.append(f"{'estim':16s} {_fmt(e['median']):>7s} {_fmt(e['mean']):>7s} {_fmt(e['p90']):>7s}   {'':34s} "
                 f"{_fmt(s['latency_ms']['median']):>10s}")
    for pub_name, pub in s["published"].items():
        pe, pp = pub["error_mm"], pub["paired"]
        ci = (f"{_fmt(pp['median_diff_mm']):>6s} [{_fmt(pp['ci95_low_mm'])}, {_fmt(pp['ci95_high_mm'])}] "
              f"n={pp['n_paired_shots']}")
        lines.append(f"{pub_name:16s} {_fmt(pe['median']):>7s} {_fmt(pe['mean']):>7s} {_fmt(pe['p90']):>7s}   {ci:34s} "
                     f"{_fmt(pub['latency_ms']['median']):>10s}")
    if s["published"]:
        lines.append("(paired: error(estim) - error(published) on the shots both scored; negative = estim better)")
    lines.append(f"crossing time error: median {_fmt(s['t_error_ms']['median'])} ms, median |.| "
                 f"{_fmt(s['abs_t_error_ms']['median'])} ms;  error at the measured time: median "
                 f"{_fmt(s['error_at_measured_t_mm']['median'])} mm;  first-bounce point error: median "
                 f"{_fmt(s['bounce_error_mm']['median'])} mm")
    cov = s["coverage_95"]
    lines.append(f"coverage of the predicted 95 % region: {_fmt(None if cov is None else 100 * cov)} %;  "
                 f"wall {s['wall_s']:.1f} s")
    if ablations:
        lines.append(f"{'ablation':16s} {'median':>7s} {'mean':>7s} {'p90':>7s} {'bounce':>7s} {'cover%':>7s}")
        for name, res in ablations.items():
            a = res.summary
            c = a["coverage_95"]
            lines.append(f"{name:16s} {_fmt(a['error_mm']['median']):>7s} {_fmt(a['error_mm']['mean']):>7s} "
                         f"{_fmt(a['error_mm']['p90']):>7s} {_fmt(a['bounce_error_mm']['median']):>7s} "
                         f"{_fmt(None if c is None else 100 * c):>7s}")
    return "\n".join(lines)


def replace_config(config: ModelConfig, **changes) -> ModelConfig:
    """A copy of `config` with fields changed (for callers composing ablations)."""
    return dataclasses.replace(config, **changes)
