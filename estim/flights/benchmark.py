"""The table-tennis benchmark: the source's 5-fold protocol, our predictor beside the published ones.

For each fold f = 0..4: priors are learned from the shots of the other folds
(`FlightPriors.learn` on their whole-flight fits, then `calibration.calibrate` on their
windows), and every shot of fold f is predicted from its first ``n_frames`` frames.

Scores (docs: the data set's README says what is known of the source's metric):

- ``error_mm``: distance between the predicted and the measured rising crossing of z = 250 mm
  after the first bounce, each at its own time (the compared definition);
- ``error_at_measured_t_mm``: distance between the predicted flight at the **measured**
  crossing time and the measured crossing point (the other plausible definition; the
  predicted flight there is p_c + v_c (t_meas - t_pred), first order in the time error);
- ``t_error_ms``: predicted minus measured crossing time;
- ``bounce_error_mm``: predicted first-bounce point against the one found from the measured
  flight (the meeting point of the fits before and after it, `whole_flight`);
- coverage: the share of shots whose measured crossing (x, y) lies in the predicted 95 %
  ellipse (the crossing height is fixed, so the region is 2-D).

The whole-flight fits of every shot are made once: a shot's fit uses that shot alone
(`batch_lm` freezes converged members, so batching does not mix shots), and fold f's
priors read only the fits of the other folds' shots.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from estim.ballistic.motion import DEFAULT_G
from estim.errors import InvalidInputError
from estim.evaluation.stats import coverage, paired_bootstrap, summary_stats
from estim.flights.calibration import calibrate
from estim.flights.events import MeasuredEvents, measured_events
from estim.flights.predictor import (BACKENDS, CrossingPrediction, fit_map_lm, predict_crossing,
                                     propagate_crossings, window)
from estim.flights.priors import ABLATIONS, FlightPriors, ModelConfig
from estim.flights.whole_flight import WholeFlightFit, fit_whole_flights
from estim.io.flights import PREDICTORS, Shot, TableTennisFlights
from estim.parallel import ExecutorSpec, executor_scope, parallel_map
from estim.validation import as_float

N_FOLDS = 5
N_BOOTSTRAP = 10_000


@dataclass(frozen=True, eq=False)
class ShotResult:
    """One test shot. ``status`` is the measured flight's (the source's names), or
    ``no_predicted_crossing`` when it has a crossing and the prediction has none."""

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
    """All test shots of the 5 folds and their summary (`summarize`)."""

    n_frames: int
    backend: str
    config: ModelConfig
    shots: tuple[ShotResult, ...]
    priors: tuple[FlightPriors, ...]
    wall_s: float
    summary: dict


@dataclass(frozen=True, eq=False)
class Prepared:
    """What every run shares: the data, each evaluated shot's events and whole-flight fit
    (under gravity `g` [m/s^2], which every run's `ModelConfig.g` must match)."""

    data: TableTennisFlights
    shots: tuple[Shot, ...]
    events: tuple[MeasuredEvents, ...]
    fits: dict[str, WholeFlightFit]
    fit_wall_s: float
    g: float = DEFAULT_G


def prepare(data: TableTennisFlights, shots: Sequence[Shot] | None = None, *, g: float = DEFAULT_G) -> Prepared:
    """Events and whole-flight fits of `shots` (default: the evaluated ones) under gravity `g` [m/s^2]."""
    g = as_float(g, "g", min=0.0)
    shots = tuple(data.evaluated if shots is None else shots)
    events = tuple(measured_events(s.track) for s in shots)
    t0 = time.perf_counter()
    with_bounce = [s for s, e in zip(shots, events, strict=True) if e.bounce_index >= 0]
    fits = dict(zip((s.shot_id for s in with_bounce), fit_whole_flights([s.track for s in with_bounce], g=g),
                    strict=True))
    return Prepared(data, shots, events, fits, time.perf_counter() - t0, g)


def learn_fold_priors(prep: Prepared, fold: int, n_frames: int, config: ModelConfig) -> FlightPriors:
    """Priors for test fold `fold`: from the other folds' shots only.

    Raises
    ------
    InvalidInputError
        `config.g` differs from the gravity of the prepared whole-flight fits.
    """
    if config.g != prep.g:
        raise InvalidInputError(f"config.g = {config.g} m/s^2 but the shots were prepared with g = {prep.g} m/s^2: "
                                "call prepare(..., g=config.g)")
    train = [i for i, s in enumerate(prep.shots) if s.cv_fold != fold and s.shot_id in prep.fits]
    priors = FlightPriors.learn([prep.fits[prep.shots[i].shot_id] for i in train],
                                [prep.shots[i].shot_id for i in train], config)
    if not config.calibrate:
        return priors
    return calibrate(priors, [prep.shots[i].track for i in train], [prep.fits[prep.shots[i].shot_id] for i in train],
                     [prep.events[i] for i in train], n_frames)


def _score(shot: Shot, ev: MeasuredEvents, fit: WholeFlightFit | None, pred: CrossingPrediction,
           latency_ms: float) -> ShotResult:
    nan = float("nan")
    status = ev.status
    err = err_t = t_err = d2 = nan
    b_err = nan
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
            d2 = float(d @ np.linalg.solve(pred.cov_p[:2, :2], d))
    return ShotResult(shot.shot_id, int(shot.cv_fold), status, pred, ev, err, err_t, t_err, b_err, d2, latency_ms)


def run_benchmark(prep: Prepared, *, n_frames: int = 20, backend: str = "gtsam",
                  config: ModelConfig = ModelConfig(), folds: Sequence[int] = range(N_FOLDS),
                  executor: ExecutorSpec = None) -> BenchmarkResult:
    """The 5-fold cross-validation of `predict_crossing` on the prepared shots.

    ``backend="lm"`` fits all of a fold's shots in one vectorised solve (the fast path;
    its latency is the fold's time divided by its shots); ``"gtsam"`` and ``"ukf"`` call
    `predict_crossing` once per shot and time each call. Each fold is one task of
    `estim.parallel.parallel_map` on `executor` (None: a plain loop); a fold depends only
    on the prepared shots, so the predictions are the same on any executor (the
    latencies are measured where the fold ran).
    """
    if backend not in BACKENDS:
        raise InvalidInputError(f"backend must be one of {BACKENDS}, got {backend!r}")
    t_start = time.perf_counter()
    runs = parallel_map(functools.partial(_run_fold, prep, n_frames, backend, config), list(folds),
                        executor=executor, chunk_size=1)
    all_priors = [priors for priors, _ in runs]
    results = [r for _, fold_results in runs for r in fold_results]
    order = {s.shot_id: k for k, s in enumerate(prep.shots)}
    results.sort(key=lambda r: order[r.shot_id])
    wall = time.perf_counter() - t_start
    return BenchmarkResult(n_frames, backend, config, tuple(results), tuple(all_priors), wall,
                           summarize(results, prep.data, backend=backend, n_frames=n_frames, wall_s=wall))


def _run_fold(prep: Prepared, n_frames: int, backend: str, config: ModelConfig,
              fold: int) -> tuple[FlightPriors, list[ShotResult]]:
    """One fold of `run_benchmark` (one task when run on an executor): its priors and its test shots."""
    results: list[ShotResult] = []
    priors = learn_fold_priors(prep, fold, n_frames, config)
    test = [i for i, s in enumerate(prep.shots) if s.cv_fold == fold]
    if backend == "lm":
        t0 = time.perf_counter()
        wins = [window(prep.shots[i].track, n_frames) for i in test]
        sizes = {w[0].shape[0] for w in wins}
        preds: list[CrossingPrediction | None] = [None] * len(test)
        for size in sorted(sizes):  # one vectorised solve per window length (frames may be missing)
            idx = [j for j, w in enumerate(wins) if w[0].shape[0] == size]
            xs, covs = fit_map_lm([(wins[j][0] - wins[j][0][0], wins[j][1]) for j in idx], priors)
            ps = propagate_crossings([wins[j][0][0] for j in idx], priors.corrected(xs), covs, priors,
                                     backend=backend, n_frames=n_frames)
            for j, p in zip(idx, ps, strict=True):
                preds[j] = p
        lat = [1e3 * (time.perf_counter() - t0) / len(test)] * len(test)
    else:
        preds, lat = [], []
        for i in test:
            t0 = time.perf_counter()
            preds.append(predict_crossing(prep.shots[i].track, priors, n_frames=n_frames, backend=backend))
            lat.append(1e3 * (time.perf_counter() - t0))
    for j, i in enumerate(test):
        s = prep.shots[i]
        results.append(_score(s, prep.events[i], prep.fits.get(s.shot_id), preds[j], lat[j]))
    return priors, results


def summarize(results: Sequence[ShotResult], data: TableTennisFlights, *, backend: str, n_frames: int,
              wall_s: float, seed: int = 0) -> dict:
    """Medians, means, p90s, paired bootstrap CIs against each published predictor (on the shots
    both scored), crossing-time and first-bounce errors, coverage and latency."""
    rng = np.random.default_rng(seed)
    ours = {r.shot_id: r for r in results}
    scored = [r for r in results if r.status in ("ok", "no_predicted_crossing")]
    err = np.array([r.error_mm for r in scored])
    d2 = np.array([r.mahalanobis2 for r in scored])
    out: dict = {
        "n_frames": n_frames, "backend": backend, "n_shots": len(results), "n_scored": int(np.isfinite(err).sum()),
        "n_no_predicted_crossing": int(sum(r.status == "no_predicted_crossing" for r in results)),
        "error_definition": "distance between the predicted and the measured rising crossing of z = 250 mm "
                            "after the first bounce, each at its own time",
        "error_mm": summary_stats(err),
        "error_at_measured_t_mm": summary_stats(np.array([r.error_at_measured_t_mm for r in scored])),
        "t_error_ms": summary_stats(np.array([r.t_error_ms for r in scored])),
        "abs_t_error_ms": summary_stats(np.abs(np.array([r.t_error_ms for r in scored]))),
        "bounce_error_mm": summary_stats(np.array([r.bounce_error_mm for r in results])),
        "coverage_95": coverage(d2, 2),
        "latency_ms": summary_stats(np.array([r.latency_ms for r in results])),
        "wall_s": wall_s,
        "published": {},
    }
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
    """The command's JSON: per shot the predicted crossing in the table frame [mm] on the data's clock."""
    shots = []
    for r in result.shots:
        p = r.prediction
        ok = p is not None and p.status == "ok"
        shots.append({
            "shot_id": r.shot_id, "cv_fold": r.cv_fold, "status": r.status,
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


def run_ablations(prep: Prepared, *, n_frames: int = 20, backend: str = "lm",
                  names: Sequence[str] = tuple(ABLATIONS), executor: ExecutorSpec = None) -> dict[str, BenchmarkResult]:
    """`run_benchmark` once per `ABLATIONS` entry (on one cluster when `executor` starts one)."""
    with executor_scope(executor) as ex:
        return {name: run_benchmark(prep, n_frames=n_frames, backend=backend, config=ABLATIONS[name], executor=ex)
                for name in names}


def _fmt(x: float | None, digits: int = 1) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def format_report(result: BenchmarkResult, ablations: dict[str, BenchmarkResult] | None = None) -> str:
    """The printed table: ours beside the three published predictors, then the ablations."""
    s = result.summary
    lines = [f"table-tennis flights: 5-fold CV, first {s['n_frames']} frames, backend {s['backend']}, "
             f"{s['n_scored']} scored shots ({s['n_no_predicted_crossing']} without a predicted crossing)",
             f"error: {s['error_definition']}",
             f"{'predictor':16s} {'median':>7s} {'mean':>7s} {'p90':>7s}   {'paired median diff [95% CI] (mm)':34s} "
             f"{'latency ms':>10s}"]
    e = s["error_mm"]
    lines.append(f"{'estim':16s} {_fmt(e['median']):>7s} {_fmt(e['mean']):>7s} {_fmt(e['p90']):>7s}   {'':34s} "
                 f"{_fmt(s['latency_ms']['median']):>10s}")
    for name, pub in s["published"].items():
        pe, pp = pub["error_mm"], pub["paired"]
        ci = (f"{_fmt(pp['median_diff_mm']):>6s} [{_fmt(pp['ci95_low_mm'])}, {_fmt(pp['ci95_high_mm'])}] "
              f"n={pp['n_paired_shots']}")
        lines.append(f"{name:16s} {_fmt(pe['median']):>7s} {_fmt(pe['mean']):>7s} {_fmt(pe['p90']):>7s}   {ci:34s} "
                     f"{_fmt(pub['latency_ms']['median']):>10s}")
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
