"""Design sweeps: catch rate and crossing RMSE against one or two parameters of a scenario.

A sweep varies one or two of

==========================  =========================================================
``sigma_px``                pixel noise of the detections [px]
``rate_hz``                 camera frame rate [Hz]; the observation window (the time
                            of the last frame) is kept, so faster cameras take more frames
``baseline_m``              distance between the two camera centres [m]; both move along
                            the line joining them, symmetrically, and are re-aimed at the
                            point their optical axis passed nearest the other camera's axis
``latency_s``               processing latency [s]: the arm acts on a frame's prediction
                            this long after the frame (`sim.catch.run_catch`)
``outlier_probability``     probability that a detection is an outlier
==========================  =========================================================

and runs the same seeded throws ``0 .. n - 1`` at every grid point (common random
numbers: the points differ only by the parameter, which makes their differences
far less noisy than independent throws would). Every throw is one task of
`estim.parallel.parallel_map`, so the sweep runs serially or on Dask with the same
result.

Per point (`estim.evaluation.sweep`): the catch rate with its 95 % Wilson score
interval, and the RMSE of the estimator's final predicted crossing against the true
one, with a 95 % percentile-bootstrap interval over the throws (resampled with a
generator seeded by the sweep's seed and the point's index, so the interval is
reproducible). The final prediction is the one from the last camera frame with the
ball still `PLANE_CLEARANCE_M` = 0.2 m before the catch plane: nearer, it may touch
the cup, and what the cameras see then depends on where the arm is. Latency delays
the arm, not the estimate: it changes the catch rate; the RMSE moves only where the
ball touches the arm before the clearance.

This module makes the throws (`sim.catch.run_catch`) and the figure; the recording
of a sweep is `estim.recording.sweep`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import itertools
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from estim import Camera
from estim.errors import InvalidInputError
from estim.evaluation.sweep import SweepPoint, SweepResult, ThrowSummary, summarise_point
from estim.io.atomic import atomic_output, check_output_path
from estim.io.dataset import MAX_FRAMES
from estim.parallel import ExecutorSpec, parallel_map
from estim.typing import FloatArray
from estim.validation import as_choice, as_float, as_int
from sim.catch import best_estimator, catch_estimators, run_catch
from sim.scenario import Scenario

PARAMETERS: dict[str, str] = {
    "sigma_px": "pixel noise sigma [px]",
    "rate_hz": "frame rate [Hz]",
    "baseline_m": "camera baseline [m]",
    "latency_s": "processing latency [s]",
    "outlier_probability": "outlier probability",
}
PLANE_CLEARANCE_M = 0.2  # the RMSE's prediction: from the last frame with the ball this far from the plane


# ---------------------------------------------------------------------- scenario variants
def _convergence_points(cam_a: Camera, cam_b: Camera) -> tuple[FloatArray, FloatArray]:
    """On each optical axis, the point nearest the other axis (3 m ahead if they are parallel)."""
    ca, cb = cam_a.c_world, cam_b.c_world
    da, db = cam_a.T_world_cam[:3, 2], cam_b.T_world_cam[:3, 2]
    w = ca - cb
    b, d, e = da @ db, da @ w, db @ w
    denom = 1.0 - b * b
    if denom < 1e-9:
        return ca + 3.0 * da, cb + 3.0 * db
    s, t = (b * e - d) / denom, (e - b * d) / denom  # closest points of two lines
    return ca + s * da, cb + t * db


def with_baseline(scenario: Scenario, baseline_m: float) -> Scenario:
    """The scenario with its two cameras `baseline_m` apart (the module docstring)."""
    baseline_m = as_float(baseline_m, "baseline_m", positive=True)
    cam_a, cam_b = scenario.cameras[:2]
    mid = 0.5 * (cam_a.c_world + cam_b.c_world)
    half = 0.5 * baseline_m * (cam_b.c_world - cam_a.c_world) / np.linalg.norm(cam_b.c_world - cam_a.c_world)
    aim_a, aim_b = _convergence_points(cam_a, cam_b)
    moved = tuple(Camera.look_at(cam.K, centre, aim, cam.size_px, dist=cam.dist, name=cam.name)
                  for cam, centre, aim in ((cam_a, mid - half, aim_a), (cam_b, mid + half, aim_b)))
    return dataclasses.replace(scenario, cameras=moved + tuple(scenario.cameras[2:]))


def with_rate(scenario: Scenario, rate_hz: float) -> Scenario:
    """The scenario at `rate_hz`, keeping the time of its last frame (at most
    `estim.io.dataset.MAX_FRAMES` frames, else `InvalidInputError`)."""
    rate_hz = as_float(rate_hz, "rate_hz", positive=True)
    window_s = (scenario.n_frames - 1) * scenario.frame_period_s
    frames = window_s * rate_hz + 1e-9
    if not frames < MAX_FRAMES:  # before any simulation: a rate of 1e9 Hz would run for ever
        raise InvalidInputError(f"rate_hz = {rate_hz:g} makes {frames:.3g} frames over the scenario's "
                                f"{window_s:g} s observation window; at most {MAX_FRAMES} frames "
                                f"(estim.io.dataset.MAX_FRAMES), so rate_hz <= {(MAX_FRAMES - 1) / window_s:g}")
    n_frames = max(2, math.floor(frames) + 1)
    return dataclasses.replace(scenario, frame_period_s=1.0 / rate_hz, n_frames=n_frames)


def apply_parameters(scenario: Scenario, values: Mapping[str, float]) -> tuple[Scenario, float]:
    """The scenario at one grid point and the point's latency [s] (0 unless swept)."""
    latency_s = 0.0
    for name, value in values.items():
        if name == "sigma_px":
            scenario = scenario.with_noise(sigma_px=value)
        elif name == "outlier_probability":
            scenario = scenario.with_noise(outlier_probability=value)
        elif name == "rate_hz":
            scenario = with_rate(scenario, value)
        elif name == "baseline_m":
            scenario = with_baseline(scenario, value)
        elif name == "latency_s":
            latency_s = as_float(value, "latency_s", min=0.0)
        else:
            raise InvalidInputError(f"sweep parameter must be one of {', '.join(PARAMETERS)}, got {name!r}")
    return scenario, latency_s


# ---------------------------------------------------------------------- the sweep
def _sweep_throw(scenario: Scenario, parameters: tuple[str, ...], estimator: str, seed: int, mode: str,
                 item: tuple[tuple[float, ...], int]) -> ThrowSummary:
    """One task item (on a worker): throw `i` of the scenario at one grid point."""
    values, throw_index = item
    variant, latency_s = apply_parameters(scenario, dict(zip(parameters, values)))
    r = run_catch(variant, estimator, seed=seed, throw_index=throw_index, mode=mode, latency_s=latency_s)
    # the last prediction while the ball is still PLANE_CLEARANCE_M from the catch plane: nearer, it
    # may touch the cup (where the arm is, and so the latency, changes what the cameras see next)
    plane = variant.catch_plane
    finite = [f.crossing_error_m for f in r.frames[:variant.n_frames]
              if math.isfinite(f.crossing_error_m) and np.isfinite(f.ball_world).all()
              and abs(float(plane.signed_distance(f.ball_world))) >= PLANE_CLEARANCE_M]
    return ThrowSummary(outcome=r.outcome, final_error_m=finite[-1] if finite else math.nan)


def run_sweep(
    scenario: Scenario,
    grid: Mapping[str, Sequence[float]],
    n_throws: int,
    *,
    estimator: str | None = None,
    seed: int = 0,
    mode: str = "analytic",
    executor: ExecutorSpec = None,
    progress: bool = False,
) -> SweepResult:
    """Catch rate and crossing RMSE at every point of a one- or two-parameter grid.

    Parameters
    ----------
    scenario : Scenario
        The base scenario; each point changes only the swept parameters.
    grid : mapping
        One or two names of `PARAMETERS` -> their values (each a non-empty sequence).
    n_throws : int
        Throws per point (the same seeded throws at every point).
    estimator : str, optional
        `sim.catch.catch_estimators` name; default `best_estimator(scenario)`.
    seed : int
    mode : {"analytic", "render"}
    executor : ExecutorSpec
        Where the throws run (`estim.parallel`); one throw per task.
    progress : bool
        One bar over all ``points * n_throws`` throws.
    """
    if not isinstance(grid, Mapping) or not 1 <= len(grid) <= 2:
        raise InvalidInputError(f"grid must map one or two sweep parameters to values, got {grid!r}")
    parameters = tuple(grid)
    grids: list[tuple[float, ...]] = []
    for name in parameters:
        if name not in PARAMETERS:
            raise InvalidInputError(f"grid: sweep parameter must be one of {', '.join(PARAMETERS)}, got {name!r}")
        values = tuple(float(v) for v in grid[name])
        if not values or not all(math.isfinite(v) for v in values):
            raise InvalidInputError(f"grid[{name!r}] must be a non-empty sequence of finite numbers, got {values!r}")
        grids.append(values)
    n_throws = as_int(n_throws, "n_throws", min=1)
    seed = as_int(seed, "seed", min=0)
    mode = as_choice(mode, "mode", ("analytic", "render"))
    name = estimator or best_estimator(scenario)
    if name not in catch_estimators():
        raise InvalidInputError(f"estimator must be one of {', '.join(catch_estimators())}, got {name!r}")
    points = list(itertools.product(*grids))
    for values in points:  # every variant is valid before any work starts
        apply_parameters(scenario, dict(zip(parameters, values)))
    items = [(values, i) for values in points for i in range(n_throws)]
    fn = functools.partial(_sweep_throw, scenario, parameters, name, seed, mode)
    summaries = parallel_map(fn, items, executor=executor, chunk_size=1, progress=progress,
                             desc=f"sweep {scenario.name} over {' x '.join(parameters)}", unit="throw")
    out = tuple(summarise_point(j, values, summaries[j * n_throws:(j + 1) * n_throws], seed)
                for j, values in enumerate(points))
    return SweepResult(scenario=scenario.name, estimator=name, seed=seed, mode=mode, n_throws=n_throws,
                       parameters=parameters, grids=tuple(grids), points=out)


# ---------------------------------------------------------------------- outputs
def _axis_scale(name: str) -> tuple[float, str]:
    """Display factor and label of a parameter (latency in ms)."""
    if name == "latency_s":
        return 1e3, "processing latency [ms]"
    return 1.0, PARAMETERS[name]


def sweep_figure(result: SweepResult) -> Any:
    """A matplotlib figure: catch rate (95 % Wilson intervals) and crossing RMSE (95 % bootstrap
    intervals) against the first parameter, one line per value of the second (drawn side by
    side, slightly apart, so that the intervals do not hide each other)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, NullFormatter

    fig, (ax_rate, ax_rmse) = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    sx, xlabel = _axis_scale(result.parameters[0])
    x = np.array(result.grids[0]) * sx
    series: list[tuple[str | None, list[SweepPoint]]]
    if len(result.parameters) == 1:
        series = [(None, list(result.points))]
    else:
        s2, label2 = _axis_scale(result.parameters[1])
        n2 = len(result.grids[1])
        series = [(f"{v * s2:g}", [result.points[i * n2 + j] for i in range(len(result.grids[0]))])
                  for j, v in enumerate(result.grids[1])]
    log_x = x.min() > 0 and x.max() / x.min() >= 8
    step = float(np.min(np.diff(np.sort(x)))) if x.size > 1 else 1.0
    colors = plt.cm.viridis(np.linspace(0.0, 0.9, len(series)))
    for k, ((label, pts), color) in enumerate(zip(series, colors)):
        off = (k - (len(series) - 1) / 2) * 0.05  # the dodge: in octaves on a log axis, in steps otherwise
        xk = x * 2.0**off if log_x else x + off * step
        rate = np.array([100 * p.catch_rate for p in pts])
        lo, hi = (np.array([100 * p.catch_rate_ci[i] for p in pts]) for i in (0, 1))
        ax_rate.errorbar(xk, rate, yerr=[rate - lo, hi - rate], fmt="o-", color=color, ms=4, lw=1.5, capsize=3,
                         label=label)
        rmse = np.array([1e3 * p.crossing_rmse_m for p in pts])
        rlo, rhi = (np.array([1e3 * p.crossing_rmse_ci_m[i] for p in pts]) for i in (0, 1))
        ax_rmse.errorbar(xk, rmse, yerr=[rmse - rlo, rhi - rmse], fmt="o-", color=color, ms=4, lw=1.5, capsize=3,
                         label=label)
    plain = FuncFormatter(lambda v, _: f"{v:g}")
    for ax in (ax_rate, ax_rmse):
        ax.set_xlabel(xlabel)
        ax.grid(True, alpha=0.3)
        if log_x:
            ax.set_xscale("log", base=2)
            ax.set_xticks(x, [f"{v:g}" for v in x])
            ax.xaxis.set_minor_formatter(NullFormatter())
    ax_rate.set_ylabel("catch rate [%]  (95 % Wilson interval)")
    ax_rate.set_ylim(min(100.0, max(0.0, ax_rate.get_ylim()[0])), 101.0)
    ax_rmse.set_ylabel("final crossing RMSE [mm]  (95 % bootstrap interval)")
    if log_x:
        ax_rmse.set_yscale("log")
        ax_rmse.yaxis.set_major_formatter(plain)
        ax_rmse.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}" if f"{v:g}"[0] in "25" else ""))
    if len(result.parameters) == 2:
        ax_rate.legend(title=label2, fontsize=8, title_fontsize=8, loc="lower left")
    fig.suptitle(f"{result.scenario}: {result.estimator}, the same {result.n_throws} seeded throws at every point "
                 f"({result.mode} detections)", fontsize=10)
    return fig


def write_outputs(result: SweepResult, *, csv_path: Path | None = None, png_path: Path | None = None,
                  rrd_path: Path | None = None, overwrite: bool = False) -> list[Path]:
    """Write the CSV, the figure (PNG) and the Rerun recording that were asked for.

    Every target is checked first (`estim.io.atomic.check_output_path`: an existing
    file without `overwrite` raises `OutputExistsError`, a missing folder or a wrong
    suffix `DatasetError`), then each is written to a temporary file and all are
    published together when every one is complete: an error or Ctrl-C leaves none.
    The recording is written last (`estim.recording.write_sweep_recording`, through
    its own temporary file), so the others are published only once it is.
    """
    targets = [(path, what, suffix) for path, what, suffix in
               ((csv_path, "sweep CSV", ".csv"), (png_path, "sweep figure", ".png"),
                (rrd_path, "sweep recording", ".rrd")) if path is not None]
    for path, what, suffix in targets:
        check_output_path(path, overwrite=overwrite, suffix=suffix, what=what)
    png = None
    if png_path is not None or rrd_path is not None:
        import matplotlib.pyplot as plt

        fig = sweep_figure(result)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        plt.close(fig)
        png = buf.getvalue()
    with contextlib.ExitStack() as stack:
        tmp = {what: stack.enter_context(atomic_output(path, overwrite=overwrite, what=what))
               for path, what, _ in targets if what != "sweep recording"}
        if csv_path is not None:
            tmp["sweep CSV"].write_text(result.csv_text())
        if png_path is not None:
            tmp["sweep figure"].write_bytes(png)  # type: ignore[arg-type]
        if rrd_path is not None:
            from estim.recording.sweep import write_sweep_recording

            write_sweep_recording(rrd_path, result, png=png, overwrite=overwrite)
    return [Path(path) for path, _, _ in targets]
