"""Cameras without a shared clock: the seeded Monte-Carlo behind ``estim compare SCENARIO --clock-offsets-ms M``.

Each throw of the scenario (analytic detections: its pixel noise and dropouts) is seen by
cameras that expose at their own times and stamp on their own clocks: camera c exposes
``c * exposure_lag_s`` after the first (the frames interleave), and its clock is off by an
unknown offset drawn uniformly in +-`offset_max_s` (the first camera's is the reference, 0).
A detection of camera c exposed at true time t is stamped ``t - delta_c``
(`estim.ballistic.clock`: delta_c is added to its stamps to reach the reference clock).

Rows, each on the same detections:

- ``<method>, offsets estimated``: ``time_offsets="estimate"`` with the default prior;
- ``<method>, offsets known``: the true offsets given;
- ``<method>, offsets ignored``: the stamps taken as if the clocks were one.

The crossing of the scenario's catch plane is scored against the truth and against the
Cramér-Rao bound of the same rig with the offsets known (and, beside it, estimated); the
offsets against the truth and their bound (`crlb_time_offsets`). The truth is the motion model's
own flight (no simulator), so the rows differ only in what they do with the clocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from estim.ballistic import OnlineTracker, crlb_crossing, crlb_time_offsets, estimate_ballistic
from estim.ballistic.models import BallisticModel
from estim.errors import EstimError, InvalidInputError
from estim.evaluation.metrics import consistency, in_plane, in_plane_covariance
from estim.tracks import PixelTrack
from sim.analytic import visible_projection
from sim.scenario import Scenario

METHODS = ("gtsam", "isam2")
HANDLINGS = ("estimated", "known", "ignored")


@dataclass
class ClockRow:
    """One estimator's results over the throws."""

    name: str
    crossing_err_m: list = field(default_factory=list)      # in-plane (2,) errors of the scored throws
    crossing_nees: list = field(default_factory=list)
    offset_err_s: list = field(default_factory=list)        # (n-1,) errors of the estimated offsets
    offset_nees: list = field(default_factory=list)
    failed: int = 0

    def rmse_m(self) -> float:
        e = np.asarray(self.crossing_err_m)
        return float(np.sqrt(np.mean(np.sum(e**2, axis=1)))) if e.size else math.nan


@dataclass
class ClockComparison:
    """The rows, the bounds' RMS over the throws and the set-up."""

    scenario: str
    n_throws: int
    seed: int
    sigma_px: float
    exposure_lag_s: float
    offset_max_s: float
    rows: list[ClockRow]
    bound_known_m: float
    bound_estimated_m: float
    offset_bound_s: float

    def as_dict(self) -> dict:
        out = {"scenario": self.scenario, "n_throws": self.n_throws, "seed": self.seed, "sigma_px": self.sigma_px,
               "exposure_lag_s": self.exposure_lag_s, "offset_max_s": self.offset_max_s,
               "crlb_crossing_known_offsets_m": self.bound_known_m,
               "crlb_crossing_estimated_offsets_m": self.bound_estimated_m,
               "crlb_time_offset_s": self.offset_bound_s, "estimators": {}}
        for r in self.rows:
            d = {"crossing_rmse_m": r.rmse_m(), "over_crlb_known_offsets": r.rmse_m() / self.bound_known_m,
                 "failed": r.failed, "n_scored": len(r.crossing_err_m)}
            if r.crossing_nees:
                d["crossing_nees"] = _check(r.crossing_nees, 2)
            if r.offset_err_s:
                e = np.asarray(r.offset_err_s)
                d["time_offset_rmse_s"] = float(np.sqrt(np.mean(e**2)))
                d["time_offset_nees"] = _check(r.offset_nees, e.shape[1])
            out["estimators"][r.name] = d
        return out

    def table(self) -> str:
        lines = [(f"{self.scenario}: {self.n_throws} throws (seed {self.seed}), sigma {self.sigma_px:g} px; camera "
                  f"clocks off by U(+-{1e3 * self.offset_max_s:g} ms), exposures {1e3 * self.exposure_lag_s:g} ms "
                  "apart"),
                 (f"CRLB of the crossing: {1e3 * self.bound_known_m:.2f} mm (offsets known), "
                  f"{1e3 * self.bound_estimated_m:.2f} mm (estimated); of an offset "
                  f"{1e3 * self.offset_bound_s:.3f} ms"),
                 (f"{'estimator':32s} {'RMSE mm':>8s} {'/CRLB':>6s} {'NEES (2)':>18s} {'offset RMSE ms':>15s} "
                  f"{'offset NEES':>18s} {'failed':>6s}")]
        for r in self.rows:
            d = self.as_dict()["estimators"][r.name]
            nees = d.get("crossing_nees")
            on = d.get("time_offset_nees")
            offset = f"{1e3 * d['time_offset_rmse_s']:.3f}" if "time_offset_rmse_s" in d else "-"
            lines.append(f"{r.name:32s} {1e3 * r.rmse_m():8.2f} {d['over_crlb_known_offsets']:6.2f} "
                         f"{_fmt(nees):>18s} {offset:>15s} {_fmt(on):>18s} {r.failed:6d}")
        return "\n".join(lines)


def _check(values: list, dof: int) -> dict:
    c = consistency(np.asarray(values, dtype=float), dof, 0.99)
    return {"mean": c.mean, "interval_99": [c.lower, c.upper], "inside": c.inside}


def _fmt(check: dict | None) -> str:
    if check is None:
        return "-"
    return f"{check['mean']:.2f} {'in' if check['inside'] else 'OUT'} [{check['interval_99'][0]:.2f},{check['interval_99'][1]:.2f}]"


def _flight(scenario: Scenario, rng: np.random.Generator, lag_s: float, offset_max_s: float
            ) -> tuple[np.ndarray, PixelTrack, np.ndarray, np.ndarray, np.ndarray]:
    """(x0, the track on the cameras' own clocks, the true offsets (n,), the true exposure
    times of the track's frames (N,), the detected mask (N, n))."""
    n_cam = len(scenario.cameras)
    model = BallisticModel(scenario.g, scenario.ball.drag_k_per_m)
    p0, v0 = scenario.throw.sample(rng)
    x0 = np.concatenate([p0, v0])
    delta = np.concatenate([[0.0], rng.uniform(-offset_max_s, offset_max_s, n_cam - 1)])
    t_frames = scenario.frame_times_s
    times, stamps, cams, uvs = [], [], [], []
    noise = scenario.noise
    for c, cam in enumerate(scenario.cameras):
        t_true = t_frames + c * lag_s
        p = np.array([model.propagate_state(x0, t)[:3] for t in t_true])
        uv = visible_projection(cam, p) + noise.sigma_px * rng.standard_normal((len(t_true), 2))
        keep = ~np.isnan(uv).any(axis=1) & (rng.random(len(t_true)) >= noise.dropout_probability)
        times.append(t_true[keep])
        stamps.append(t_true[keep] - delta[c])
        cams.append(np.full(int(keep.sum()), c))
        uvs.append(uv[keep])
    t_true, s, c_of, uv_all = (np.concatenate(a) for a in (times, stamps, cams, uvs))
    order = np.argsort(s)
    uv = np.full((len(s), n_cam, 2), np.nan)
    uv[np.arange(len(s)), c_of] = uv_all
    track = PixelTrack(s[order], uv[order])
    # the bound's frames: the true exposure times in order, each with its camera
    order_t = np.argsort(t_true)
    detected = np.zeros((len(t_true), n_cam), bool)
    detected[np.arange(len(t_true)), c_of[order_t]] = True
    return x0, track, delta, t_true[order_t], detected


def _run(method: str, handling: str, scenario: Scenario, track: PixelTrack, delta: np.ndarray):
    options = {"sigma_px": scenario.noise.sigma_px, "drag": scenario.ball.drag_k_per_m, "g": scenario.g}
    offsets = {"estimated": "estimate", "known": delta, "ignored": "zero"}[handling]
    if method == "gtsam":
        return estimate_ballistic(scenario.rig, track, "gtsam", time_offsets=offsets, **options)
    tracker = OnlineTracker(scenario.rig, method, time_offsets=offsets, **options)
    for t, z in zip(track.t_s, track.uv_px):
        tracker.update(t, z)
    tracker.flush()
    return tracker.refine(3)


def compare_clocks(scenario: Scenario, *, n_throws: int = 50, seed: int = 0, exposure_lag_s: float = 0.007,
                   offset_max_s: float = 0.02, methods: tuple[str, ...] = METHODS,
                   progress: bool = True) -> ClockComparison:
    """The Monte-Carlo of the module docstring."""
    if scenario.table is not None:
        raise InvalidInputError(f"the clock comparison runs free flights; scenario {scenario.name!r} bounces on a "
                                "table (use a scenario without [table], e.g. tennis)")
    if len(scenario.cameras) < 2:
        raise InvalidInputError("cameras without a shared clock need two cameras or more")
    for name, value in (("exposure_lag_s", exposure_lag_s), ("offset_max_s", offset_max_s)):
        if isinstance(value, bool) or not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
            raise InvalidInputError(f"{name} must be a number of seconds in [0, 1], got {value!r}")
    if not isinstance(n_throws, int) or isinstance(n_throws, bool) or n_throws < 1:
        raise InvalidInputError(f"n_throws must be a positive integer, got {n_throws!r}")
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise InvalidInputError(f"methods must be among {', '.join(METHODS)}, got {unknown}")
    rows = [ClockRow(f"{m}, offsets {h}") for m in methods for h in HANDLINGS]
    plane = scenario.catch_plane
    sigma = scenario.noise.sigma_px
    k = scenario.ball.drag_k_per_m
    bound_known, bound_est, bound_off = [], [], []
    for i in tqdm(range(n_throws), desc="clocks", unit="throw", disable=not progress):
        rng = np.random.default_rng([seed, i])
        x0, track, delta, t_true, detected = _flight(scenario, rng, exposure_lag_s, offset_max_s)
        try:
            truth = crlb_crossing(scenario.rig, t_true, x0, sigma, plane, scenario.g, drag_k_per_m=k,
                                  detected=detected, t_state_s=0.0)
            est_bound = crlb_crossing(scenario.rig, t_true, x0, sigma, plane, scenario.g, drag_k_per_m=k,
                                      detected=detected, t_state_s=0.0, estimate_time_offsets=True,
                                      time_offset_sd_s=0.02)
            off_bound = crlb_time_offsets(scenario.rig, t_true, x0, sigma, scenario.g, drag_k_per_m=k,
                                          detected=detected, t_state_s=0.0, time_offset_sd_s=0.02)
        except EstimError:
            continue                                   # a throw the cameras barely see: no bound, not scored
        bound_known.append(np.trace(in_plane_covariance(plane, truth.cov_p[None])[0]))
        bound_est.append(np.trace(in_plane_covariance(plane, est_bound.cov_p[None])[0]))
        bound_off.append(np.mean(np.diag(off_bound)[1:]))
        for row, (m, h) in zip(rows, [(m, h) for m in methods for h in HANDLINGS]):
            try:
                est = _run(m, h, scenario, track, delta)
                c = None if est is None else est.crossing(plane)
            except EstimError:
                est, c = None, None
            if c is None:
                row.failed += 1
                continue
            e = in_plane(plane, (c.p_world - truth.p_world)[None])[0]
            row.crossing_err_m.append(e)
            row.crossing_nees.append(float(e @ np.linalg.solve(in_plane_covariance(plane, c.cov_p[None])[0], e)))
            if h == "estimated" and est.time_offsets is not None:
                d_err = est.time_offsets.offsets_s[1:] - delta[1:]
                C = est.time_offsets.cov_s2[1:, 1:]
                row.offset_err_s.append(d_err)
                row.offset_nees.append(float(d_err @ np.linalg.solve(C, d_err)))
    if not bound_known:
        raise InvalidInputError("no throw of the scenario is seen well enough to bound")
    return ClockComparison(scenario.name, n_throws, seed, sigma, exposure_lag_s, offset_max_s, rows,
                           float(np.sqrt(np.mean(bound_known))), float(np.sqrt(np.mean(bound_est))),
                           float(np.sqrt(np.mean(bound_off))))
