"""`estim compare`: simulate a scenario's seeded throws and compare every estimator on them.

The comparison itself (per-frame crossing predictions from the frames so far,
RMSE, efficiency against the Cramér-Rao bound, NEES, cost per update) is
`estim.evaluation`; this module only makes the throws (pybullet physics,
rendered or analytic detections) and records the first one.

The truth is the model crossing of the simulated release state (pybullet's
trajectory matches the model to micrometres, `sim/world.py`).
"""

from __future__ import annotations

import functools
from collections.abc import Iterator, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from estim.ballistic.crossing import Crossing
from estim.ballistic.registry import EstimatorSpec
from estim.evaluation import (
    Comparison,
    Contender,
    Prediction,
    RowOutcome,
    Setup,
    ThrowPredictions,
    TrueThrow,
    compare_estimators,
    default_contenders,
    evaluate_throw,
    summarise,
    truth_crossing,
    write_json,
)
from estim.io import Throw
from estim.parallel import ExecutorSpec, parallel_map
from sim.generate import check_generation, iter_throws
from sim.scenario import Scenario

__all__ = ["Comparison", "Contender", "compare", "default_estimators", "setup_of", "write_json"]


def _spin_of(scenario: Scenario) -> tuple[float, float, float] | None:
    """The scenario's mean spin [rad/s] when its ball spins and feels it (None otherwise)."""
    if not (scenario.throw.has_spin and scenario.ball.magnus_k > 0):
        return None
    return tuple(float(c) for c in scenario.throw.spin_radps)  # type: ignore[return-value]


STEREO_ONLY_BACKENDS = ("thesis",)  # the thesis's method is stereo-pixel only


def default_estimators(scenario: Scenario) -> tuple[Contender, ...]:
    """The rows `estim compare` runs on `scenario` (`estim.evaluation.default_contenders`): with spin,
    the spin-aware estimators beside the spin-blind ones; without the stereo-only thesis method
    on a rig of other than two cameras."""
    rows = default_contenders(scenario.ball.drag_k_per_m, _spin_of(scenario))
    if len(scenario.cameras) != 2:
        rows = tuple(r for r in rows if r.spec.backend not in STEREO_ONLY_BACKENDS)
    return rows


def setup_of(scenario: Scenario) -> Setup:
    """What the estimators of a comparison share on `scenario` (the ball's Magnus constant included)."""
    return Setup(sensor=scenario.rig, plane=scenario.catch_plane,
                 sigma_px=max(scenario.noise.sigma_px, 0.1),  # noise-free scenarios still need a positive sigma
                 g=scenario.g, drag_k_per_m=scenario.ball.drag_k_per_m,
                 frame_period_s=scenario.frame_period_s, spin_radps=_spin_of(scenario),
                 magnus_k=scenario.ball.magnus_k)


def compare(
    scenario: Scenario,
    *,
    n_throws: int = 20,
    seed: int = 0,
    mode: str | None = None,
    estimators: Sequence[Contender | EstimatorSpec | str] | None = None,
    progress: bool = True,
    rrd: Path | None = None,
    overwrite: bool = False,
    executor: ExecutorSpec = None,
) -> Comparison:
    """Simulate `n_throws` seeded throws and compare `estimators` on them (default
    `default_estimators`); optionally log the first throw to a Rerun recording.

    With an `executor` (`estim.parallel`: a number of workers, a scheduler address, a
    `dask.distributed.Client` or a `concurrent.futures.Executor`) each task simulates
    some throws in its own pybullet world and evaluates them there (`evaluate_throw`
    depends only on its throw); the statistics are those of the plain loop (only the
    measured costs differ)."""
    rows = [Contender.of(e) for e in (estimators if estimators is not None else default_estimators(scenario))]
    mode = mode or scenario.noise.mode
    if executor is not None:
        return _compare_on(executor, scenario, rows, n_throws, seed, mode, progress, rrd, overwrite)
    kept: list[Throw] = []

    def throws() -> Iterator[TrueThrow]:
        for throw in iter_throws(scenario, seed, n_throws, mode, keep_images=rrd is not None and mode == "render"):
            if not kept:
                kept.append(throw)
            yield TrueThrow.of(throw)

    comparison = compare_estimators(throws(), setup_of(scenario), rows, scenario=scenario.name, seed=seed, mode=mode,
                                    n_throws=n_throws, progress=progress)
    if rrd is not None and comparison.first_throw is not None:
        first = comparison.first_throw
        _record(rrd, scenario, rows, kept[0], dict(first.predictions), first.truth, overwrite=overwrite)
    return comparison


def _evaluate_throws(scenario: Scenario, seed: int, n_throws: int, mode: str, rows: list[Contender],
                     throw_indices: list[int]) -> list[dict[str, RowOutcome]]:
    """One task of `compare` on an executor: throws `throw_indices` simulated in one world made on the
    worker, every contender on each (throw 0 keeps its predictions, for the recording)."""
    setup = setup_of(scenario)
    return [evaluate_throw(TrueThrow.of(throw), setup, rows, keep_predictions=i == 0)
            for i, throw in zip(throw_indices, iter_throws(scenario, seed, n_throws, mode, throw_indices=throw_indices))]


def _compare_on(executor: ExecutorSpec, scenario: Scenario, rows: list[Contender], n_throws: int, seed: int,
                mode: str, progress: bool, rrd: Path | None, overwrite: bool) -> Comparison:
    """`compare` with the throws spread over `executor` (in throw order, so the statistics are the same)."""
    setup = setup_of(scenario)
    check_generation(scenario, seed, n_throws, mode)
    outcomes = parallel_map(functools.partial(_evaluate_throws, scenario, seed, n_throws, mode, rows),
                            range(n_throws), executor=executor, batched=True, progress=progress,
                            desc=f"compare {scenario.name}", unit="throw")
    throw0 = next(iter_throws(scenario, seed, n_throws, mode, keep_images=rrd is not None and mode == "render",
                              throw_indices=[0]))
    first = ThrowPredictions(truth_crossing(setup, TrueThrow.of(throw0)),
                             {name: o.predictions for name, o in outcomes[0].items()})  # type: ignore[misc]
    outcomes[0] = {name: replace(o, predictions=None) for name, o in outcomes[0].items()}
    comparison = summarise(outcomes, setup, rows, scenario=scenario.name, seed=seed, mode=mode, first_throw=first)
    if rrd is not None:
        _record(rrd, scenario, rows, throw0, dict(first.predictions), first.truth, overwrite=overwrite)
    return comparison


def _record(path: Path, scenario: Scenario, specs: list[Contender], throw: Throw,
            preds: dict[str, list[Prediction | None]], truth: Crossing, *, overwrite: bool) -> None:
    """The first throw: images (when rendered) and detections, the truth, and per estimator after every
    frame its ball position and predicted crossing with their 3-sigma ellipsoids, in 3-D and in the
    catch-plane view, and its crossing error (`estim.recording.write_catch_recording`)."""
    from estim import recording
    from sim.robot.model import ArmParameters

    n = throw.t_s.shape[0]
    frames = np.arange(n)
    series = []
    for spec in specs:
        p, cov, c, c_cov = np.full((n, 3), np.nan), np.full((n, 3, 3), np.nan), np.full((n, 3), np.nan), \
            np.full((n, 3, 3), np.nan)
        for k, pred in enumerate(preds[spec.name]):
            if pred is not None:
                mean, cov6 = pred.estimate.state_at(float(throw.t_s[k]))
                p[k], cov[k] = mean[:3], cov6[:3, :3]
                if pred.crossing is not None:
                    c[k], c_cov[k] = pred.crossing.p_world, pred.crossing.cov_p
        series.append(recording.EstimateSeries(spec.name, frames, throw.t_s,
                                               np.linalg.norm(c - truth.p_world, axis=1), c, c_cov, p, cov))
    recording.write_catch_recording(path, scenario.rig, scenario.catch_plane, throw.track, throw.p_world_true,
                                    truth.p_world, series, images=throw.images, ball_radius_m=scenario.ball.radius_m,
                                    capture_radius_m=ArmParameters().cup_inner_radius_m - scenario.ball.radius_m,
                                    recording_id=f"compare-{scenario.name}", overwrite=overwrite)
