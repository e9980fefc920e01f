"""`estim compare` on a table-tennis scenario: every estimator through the bounce, against the
world's truth and the Cramér-Rao bounds.

Per seeded flight (release to the hitting plane) and estimator, two runs:

- **prediction**: the frames up to `after_bounce_s` after the true first bounce (what a robot
  has seen when it must move), and the predicted crossing of the hitting plane after the
  bounce: its in-plane error against the world's crossing, its NEES, and the bound
  `crlb_crossing` of the same frames with the table;
- **reconstruction**: every frame of the flight up to the hitting plane. A batch estimator
  solves once and gives ``state_at`` every frame (both sides of the bounce); an online one
  gives its filtered state at each frame. The 3-D position error at the frames (RMSE, mean)
  against `crlb_track`, and the first bounce's time and point against the world's, with the
  share of flights whose true bounce point lies within the estimate's 3-sigma ellipse (in the
  table plane: a ball centre at contact is on the contact plane).

A flight **fails** for an estimator when it gets no estimate, or its mean 3-D error over the
flight's frames is over `FAIL_M` (1 m).

The estimators know the ball's Magnus constant, the table and its bounce model, and a prior on
the drag (the ball's constant, 25 % spread) and on the spin (0, the scenario's spin spread),
and estimate drag and spin: ``<backend>_drag_spin_bounce``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from estim.ballistic import registry
from estim.ballistic.crlb import crlb_crossing, crlb_track
from estim.ballistic.priors import ParamPrior
from estim.errors import EstimError, InvalidInputError
from estim.evaluation.metrics import chi2_mean_interval, in_plane, in_plane_covariance
from estim.typing import FloatArray
from estim.validation import as_float
from sim.generate import iter_throws
from sim.scenario import Scenario
from sim.table_tennis.uneven_stamps import at_frames, check_jitter, iter_uneven_throws

FAIL_M = 1.0
AFTER_BOUNCE_S = 0.1
BOUNCE_3SIGMA_CHI2_2DOF = 11.829    # chi-square(2) at the 3-sigma probability 0.9973
DEFAULT_ESTIMATORS = ("ukf_drag_spin_bounce", "ekf_drag_spin_bounce", "gtsam_drag_spin_bounce",
                      "isam2_drag_spin_bounce", "fixed_lag_drag_spin_bounce")


def prior_of(scenario: Scenario) -> ParamPrior:
    """The estimators' prior on a table-tennis scenario's ball: drag at the ball's constant with a
    25 % spread, spin 0 with the scenario's largest per-axis spread (at least 50 rad/s)."""
    k = scenario.ball.drag_k_per_m
    spread = np.asarray(getattr(scenario.throw, "spin_std_radps", np.zeros(3)), dtype=np.float64)
    return ParamPrior(k, max(0.25 * k, 1e-3), (0.0, 0.0, 0.0), float(max(spread.max(initial=0.0), 50.0)))


@dataclass(frozen=True)
class FlightResult:
    """One estimator on one flight (NaN where it gave nothing)."""

    crossing_err_m: FloatArray          # (2,) in-plane
    crossing_nees: float
    crossing_bound_m2: float            # trace of the in-plane crossing bound
    rmse_3d_m: float
    mean_3d_m: float
    track_bound_rmse_m: float
    bounce_dt_s: float
    bounce_err_m: float
    bounce_in_3sigma: bool
    failed: bool
    cost_ms: float                      # online: median update; batch: the reconstruction's solve


@dataclass(frozen=True)
class EstimatorSummary:
    name: str
    n_flights: int
    n_failed: int
    crossing_rmse_mm: float
    crossing_bound_mm: float
    crossing_over_bound: float
    crossing_nees: float
    nees_interval_99: tuple[float, float]
    rmse_3d_mm: float
    track_bound_mm: float
    rmse_over_bound: float
    mean_3d_mm: float
    bounce_time_rmse_ms: float
    bounce_point_rmse_mm: float
    bounce_in_3sigma_share: float
    cost_ms: float

    @property
    def failed_share(self) -> float:
        return self.n_failed / self.n_flights if self.n_flights else math.nan


@dataclass(frozen=True)
class TableTennisComparison:
    scenario: str
    seed: int
    mode: str
    n_throws: int
    after_bounce_s: float
    results: tuple[EstimatorSummary, ...]
    per_flight: dict[str, list[FlightResult]] = field(default_factory=dict, repr=False)
    stamp_jitter: float = 0.0          # of the frame period (`sim.table_tennis.uneven_stamps`); 0: a fixed clock
    from_bounce_s: float | None = None  # [s] each track starts this long before its bounce; None: at release

    def table(self) -> str:
        stamps = f", frames up to {100 * self.stamp_jitter:.0f} % of the period early or late" \
            if self.stamp_jitter else ""
        if self.from_bounce_s is not None:
            stamps += f", each track from {1e3 * self.from_bounce_s:.0f} ms before its bounce"
        head = (f"{self.scenario}: {self.n_throws} flights (seed {self.seed}, {self.mode}{stamps}); crossing of the "
                f"hitting plane predicted {1e3 * self.after_bounce_s:.0f} ms after the bounce, reconstruction over "
                "the flight")
        cols = ("estimator", "fail", "cross RMSE", "CRLB", "ratio", "NEES", "3-D RMSE", "crlb_track", "ratio",
                "mean 3-D", "bounce dt", "bounce pt", "in 3s", "cost")
        units = ("", "", "mm", "mm", "", "", "mm", "mm", "", "mm", "ms", "mm", "", "ms")
        rows = [cols, units]
        for r in self.results:
            rows.append((r.name, f"{r.n_failed}/{r.n_flights}", f"{r.crossing_rmse_mm:.2f}", f"{r.crossing_bound_mm:.2f}",
                         f"{r.crossing_over_bound:.2f}", f"{r.crossing_nees:.2f}", f"{r.rmse_3d_mm:.2f}",
                         f"{r.track_bound_mm:.2f}", f"{r.rmse_over_bound:.2f}", f"{r.mean_3d_mm:.2f}",
                         f"{r.bounce_time_rmse_ms:.2f}", f"{r.bounce_point_rmse_mm:.2f}",
                         f"{100 * r.bounce_in_3sigma_share:.0f}%", f"{r.cost_ms:.2f}"))
        widths = [max(len(row[i]) for row in rows) for i in range(len(cols))]
        lines = [head] + ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(row, widths)))
                          for row in rows]
        if self.results:
            lo, hi = self.results[0].nees_interval_99
            lines.append(f"NEES: in-plane crossing, 2 dof; 99 % interval of the mean over the flights "
                         f"[{lo:.2f}, {hi:.2f}]")
        return "\n".join(lines)

    def as_dict(self) -> dict:
        def clean(x: object) -> object:
            if isinstance(x, float):
                return None if not math.isfinite(x) else x
            if isinstance(x, tuple):
                return [clean(v) for v in x]
            return x

        return {"scenario": self.scenario, "seed": self.seed, "mode": self.mode, "n_throws": self.n_throws,
                "after_bounce_s": self.after_bounce_s, "stamp_jitter": self.stamp_jitter,
                "from_bounce_s": self.from_bounce_s,
                "estimators": {r.name: {k: clean(getattr(r, k)) for k in r.__dataclass_fields__ if k != "name"}
                               | {"failed_share": clean(r.failed_share)} for r in self.results}}


def estimator_options(scenario: Scenario) -> dict:
    """The keyword arguments every estimator gets on a table-tennis scenario (module docstring):
    its noise, gravity, the ball's Magnus constant, drag and spin estimated with `prior_of`, the table."""
    return {"sigma_px": max(scenario.noise.sigma_px, 0.1), "g": scenario.g, "magnus_k": scenario.ball.magnus_k,
            "drag": "estimate", "spin": "estimate", "bounce": scenario.table, "prior": prior_of(scenario)}


def _run(spec: registry.EstimatorSpec, scenario: Scenario, t_s: FloatArray, z: FloatArray):
    """(estimate, per-frame filtered estimates or None, cost [ms]) of one estimator on the frames."""
    import estim

    opts = estimator_options(scenario)
    if spec.backend in registry.BATCH_BACKENDS and not spec.online:
        if spec.robust is not None:
            opts["robust"] = spec.robust
        track = registry.track_of(t_s, z)
        t0 = time.perf_counter()
        est = estim.estimate_ballistic(scenario.rig, track, spec.name, **opts)
        return est, None, 1e3 * (time.perf_counter() - t0)
    tracker = estim.OnlineTracker(scenario.rig, spec.name, **opts)
    per_frame, costs = [], []
    est = None
    for t, zk in zip(t_s, z):
        t0 = time.perf_counter()
        est = tracker.update(float(t), zk)
        if est is not None:
            costs.append(time.perf_counter() - t0)
        per_frame.append(est)
    if est is None:
        raise EstimError(f"{spec.name} never started")
    return est, per_frame, 1e3 * float(np.median(costs)) if costs else math.nan


def evaluate_flight(throw: object, scenario: Scenario, specs: Sequence[registry.EstimatorSpec],
                    after_bounce_s: float = AFTER_BOUNCE_S) -> dict[str, FlightResult]:
    """Every estimator on one table-tennis flight (module docstring)."""
    plane = scenario.catch_plane
    t_all = np.asarray(throw.t_s, dtype=np.float64)
    z_all = np.asarray(throw.track.uv_px, dtype=np.float64)
    in_flight = t_all <= throw.t_plane_s
    t_fl, z_fl, p_true = t_all[in_flight], z_all[in_flight], throw.p_world_true[in_flight]
    cut = t_all <= throw.t_bounce_s + after_bounce_s
    t_cut, z_cut = t_all[cut], z_all[cut]
    truth_plane = np.asarray(throw.p_plane_world, dtype=np.float64)
    state0 = np.concatenate([throw.p0_world, throw.v0_world])
    bound_opts = {"drag_k_per_m": scenario.ball.drag_k_per_m, "estimate_drag": True,
                  "spin_radps": np.asarray(throw.spin_radps, dtype=np.float64), "magnus_k": scenario.ball.magnus_k,
                  "estimate_spin": True, "t_state_s": 0.0, "prior": prior_of(scenario), "table": scenario.table}
    sigma = max(scenario.noise.sigma_px, 0.1)
    one_group = z_all.shape[1] == 1
    seen_cut = np.isfinite(z_cut).all(axis=-1)
    seen_fl = np.isfinite(z_fl).all(axis=-1)
    if one_group:                                # a sensor of one camera: (N,)
        seen_cut, seen_fl = seen_cut[:, 0], seen_fl[:, 0]
    try:
        cb = crlb_crossing(scenario.rig, t_cut, state0, sigma, plane, scenario.g,
                           detected=seen_cut, **bound_opts)
        crossing_bound = float(np.trace(in_plane_covariance(plane, cb.cov_p[None])[0]))
    except EstimError:
        crossing_bound = math.nan
    try:
        tb = crlb_track(scenario.rig, t_fl, state0, sigma, scenario.g,
                        detected=seen_fl, **bound_opts)
        track_bound = tb.rmse_m
    except EstimError:
        track_bound = math.nan
    out = {}
    for spec in specs:
        nan2 = np.full(2, np.nan)
        try:
            est, _, _ = _run(spec, scenario, t_cut, z_cut)
            c = est.crossing(plane)
            err = in_plane(plane, (c.p_world - truth_plane)[None])[0]
            cov = in_plane_covariance(plane, c.cov_p[None])[0]
            nees = float(err @ np.linalg.solve(cov, err))
        except (EstimError, np.linalg.LinAlgError):
            err, nees = nan2, math.nan
        try:
            est_fl, per_frame, cost = _run(spec, scenario, t_fl, z_fl)
            if per_frame is None:
                p_est = np.array([est_fl.state_at(float(t))[0][:3] for t in t_fl])
            else:
                p_est = np.array([e.p_world if e is not None else np.full(3, np.nan) for e in per_frame])
            e3 = np.linalg.norm(p_est - p_true, axis=1)
            rmse3, mean3 = float(np.sqrt(np.nanmean(e3**2))), float(np.nanmean(e3))
            first = [b for b in est_fl.bounces if abs(b.t_s - throw.t_bounce_s) < 0.1]
            if first and throw.bounces:
                b = first[0]
                d = b.p_world - throw.p_bounce_world
                axes = scenario.table.axes[:, :2]
                d2 = axes.T @ d
                C2 = axes.T @ b.cov_p @ axes
                inside = bool(d2 @ np.linalg.solve(C2, d2) <= BOUNCE_3SIGMA_CHI2_2DOF)
                bdt, berr = b.t_s - throw.t_bounce_s, float(np.linalg.norm(d))
            else:
                bdt, berr, inside = math.nan, math.nan, False
        except (EstimError, np.linalg.LinAlgError):
            rmse3 = mean3 = bdt = berr = cost = math.nan
            inside = False
        failed = not (math.isfinite(mean3) and mean3 <= FAIL_M)
        out[spec.name] = FlightResult(err, nees, crossing_bound, rmse3, mean3, track_bound, bdt, berr, inside,
                                      failed, cost)
    return out


def _summary(name: str, flights: list[FlightResult]) -> EstimatorSummary:
    ok = [f for f in flights if not f.failed]
    ce = np.array([f.crossing_err_m for f in ok if np.isfinite(f.crossing_err_m).all()]).reshape(-1, 2)
    cb = np.array([f.crossing_bound_m2 for f in ok if np.isfinite(f.crossing_err_m).all()])
    nees = np.array([f.crossing_nees for f in ok if math.isfinite(f.crossing_nees)])

    def rms(x: np.ndarray) -> float:
        x = x[np.isfinite(x)]
        return float(np.sqrt(np.mean(x**2))) if x.size else math.nan

    c_rmse = float(np.sqrt(np.mean(np.sum(ce**2, axis=1)))) if ce.size else math.nan
    c_bound = float(np.sqrt(np.nanmean(cb))) if cb.size else math.nan
    r3 = np.array([f.rmse_3d_m for f in ok])
    tb = np.array([f.track_bound_rmse_m for f in ok])
    rmse3 = float(np.sqrt(np.nanmean(r3**2))) if r3.size else math.nan
    tbound = float(np.sqrt(np.nanmean(tb**2))) if tb.size else math.nan
    n_b = [f for f in ok if math.isfinite(f.bounce_err_m)]
    return EstimatorSummary(
        name=name, n_flights=len(flights), n_failed=len(flights) - len(ok),
        crossing_rmse_mm=1e3 * c_rmse, crossing_bound_mm=1e3 * c_bound,
        crossing_over_bound=c_rmse / c_bound if c_bound > 0 else math.nan,
        crossing_nees=float(nees.mean()) if nees.size else math.nan,
        nees_interval_99=chi2_mean_interval(2, max(nees.size, 1), 0.99),
        rmse_3d_mm=1e3 * rmse3, track_bound_mm=1e3 * tbound,
        rmse_over_bound=rmse3 / tbound if tbound > 0 else math.nan,
        mean_3d_mm=1e3 * float(np.nanmean([f.mean_3d_m for f in ok])) if ok else math.nan,
        bounce_time_rmse_ms=1e3 * rms(np.array([f.bounce_dt_s for f in ok])),
        bounce_point_rmse_mm=1e3 * rms(np.array([f.bounce_err_m for f in ok])),
        bounce_in_3sigma_share=(sum(f.bounce_in_3sigma for f in n_b) / len(n_b)) if n_b else math.nan,
        cost_ms=float(np.nanmedian([f.cost_ms for f in ok])) if ok else math.nan)


def compare_table_tennis(scenario: Scenario, *, n_throws: int = 20, seed: int = 0, mode: str | None = None,
                         estimators: Sequence[str | registry.EstimatorSpec] | None = None,
                         after_bounce_s: float = AFTER_BOUNCE_S, progress: bool = True,
                         stamp_jitter: float = 0.0, from_bounce_s: float | None = None) -> TableTennisComparison:
    """The comparison of the module docstring over `n_throws` seeded flights of `scenario`;
    `stamp_jitter` > 0: the same flights at uneven frame times, each frame up to that fraction of
    the period early or late (`sim.table_tennis.uneven_stamps`, analytic detections);
    `from_bounce_s`: each track starts that long [s] before its bounce, its first frames close to
    the table (a camera that picks the ball up late), the truth and the bounds of the same frames."""
    if scenario.table is None:
        raise InvalidInputError(f"scenario {scenario.name!r} has no table: use sim.compare.compare")
    specs = [e if isinstance(e, registry.EstimatorSpec) else registry.parse(e)
             for e in (estimators if estimators is not None else DEFAULT_ESTIMATORS)]
    for spec in specs:
        if not spec.bounce:
            raise InvalidInputError(f"{spec.name!r} does not track through a bounce: use a _bounce estimator "
                                    f"(e.g. {DEFAULT_ESTIMATORS[0]})")
    mode = mode or scenario.noise.mode
    stamp_jitter = check_jitter(stamp_jitter)
    if from_bounce_s is not None:
        from_bounce_s = as_float(from_bounce_s, "from_bounce_s (how long before its bounce a track starts) [s]",
                                 min=0.0)
    throws = iter_uneven_throws(scenario, seed, n_throws, stamp_jitter, mode) if stamp_jitter > 0.0 else \
        iter_throws(scenario, seed, n_throws, mode)
    per: dict[str, list[FlightResult]] = {s.name: [] for s in specs}
    for throw in tqdm(throws, total=n_throws, desc=f"compare {scenario.name}", unit="flight", disable=not progress):
        if not throw.bounces or not math.isfinite(throw.t_plane_s):
            continue
        if from_bounce_s is not None:
            throw = at_frames(throw, np.flatnonzero(np.asarray(throw.t_s) >= throw.t_bounce_s - from_bounce_s))
        for name, r in evaluate_flight(throw, scenario, specs, after_bounce_s).items():
            per[name].append(r)
    results = tuple(_summary(s.name, per[s.name]) for s in specs)
    return TableTennisComparison(scenario.name, int(seed), mode, n_throws, after_bounce_s, results, per,
                                 stamp_jitter, from_bounce_s)
