"""Positioning runs of the experiments, here or on an executor, and the tables made of them.

Run i of a seeded series positions the arm at ``targets[i]`` (`estim.jacnet.position`) drawing
its noise from ``item_rng(seed, i)`` (`sim.workcell.measure.item_rng`), so a series is the same
run here (`executor` None) or in chunks on Dask workers, each chunk in a workcell of its own.
A `TrackedPlant` records after every move the true position the tool landed at; `error_table`
and `bump_result` turn the runs into Table I/II errors and the camera-bump result.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm import tqdm

from estim.jacnet import JacobianNetwork, PositioningResult, position
from estim.parallel import parallel_map
from estim.typing import FloatArray, NDArray
from sim.jacnet_experiments.results import TABLE_CYCLES, BumpResult, ErrorTable
from sim.workcell import Workcell, WorkcellPlant
from sim.workcell.measure import item_rng

__all__ = ["BUMP_MAX_CYCLES", "NEVER_TOL_PX", "N_LOGGED_RUNS", "PositioningRun", "TrackedPlant", "bump_result",
           "error_table", "padded", "run_chunk", "run_one", "run_series", "workcell_tracker"]

#: A tolerance no measurement reaches: Table I runs exactly `TABLE_CYCLES` feedback cycles.
NEVER_TOL_PX = 1e-9
#: Runs of each series drawn in a recording, cycle by cycle.
N_LOGGED_RUNS = 5
#: Most feedback cycles of a camera-bump run.
BUMP_MAX_CYCLES = 10


class TrackedPlant:
    """Wraps a plant q -> c and records, per call, c and the true tool position (`true_position()`)."""

    def __init__(self, plant: Callable[[FloatArray], FloatArray], true_position: Callable[[FloatArray], FloatArray]):
        self.plant = plant
        self.true_position = true_position
        self.c: list[FloatArray] = []
        self.p: list[FloatArray] = []

    def __call__(self, q: FloatArray) -> FloatArray:
        c = np.asarray(self.plant(q), dtype=np.float64)
        self.c.append(c.copy())
        self.p.append(self.true_position(q) if np.isfinite(c).all() else np.full(3, np.nan))
        return c

    def reset(self) -> None:
        """Forget the recorded calls (before the next run)."""
        self.c, self.p = [], []


def workcell_tracker(plant: WorkcellPlant) -> TrackedPlant:
    """`plant` wrapped so that it records the tool's true landed position after each move."""
    # the true position the arm LANDED at (repeatability noise included), not the command's
    return TrackedPlant(plant, lambda q: plant.last_tool_position().copy())


def padded(rows: list[FloatArray], n: int, width: int) -> FloatArray:
    """The first `n` of `rows` as an (n, width) array, NaN rows where there were fewer."""
    out = np.full((n, width), np.nan)
    if rows:
        out[: len(rows)] = np.asarray(rows)[:n]
    return out


# ---------------------------------------------------------------------- experiments
@dataclass(frozen=True, eq=False)
class PositioningRun:
    """One positioning run: every measurement c (k, dv) [px], the true landed tool positions p (k, 3) [m]
    after each move, and `position`'s result."""

    c: FloatArray
    p: FloatArray
    result: PositioningResult


def run_one(cell: Workcell, net: JacobianNetwork, mode: str, seed: tuple[int, ...], tol_px: float,
             max_cycles: int, item: tuple[int, FloatArray]) -> PositioningRun:
    """Run `index` of a seeded series: ``position`` to `target` in `cell`, with its own generator
    ``item_rng(seed, index)`` for the repeatability and pixel noise."""
    index, target = item
    tracked = workcell_tracker(WorkcellPlant(cell, mode, item_rng(seed, index)))
    r = position(net, target, tracked, tol_px=tol_px, max_cycles=max_cycles)
    dv = target.shape[0]
    return PositioningRun(np.asarray(tracked.c, dtype=np.float64).reshape(-1, dv),
                np.asarray(tracked.p, dtype=np.float64).reshape(-1, 3), r)


def run_chunk(make_cell: Callable[[], Workcell], net: JacobianNetwork, mode: str, seed: tuple[int, ...],
               tol_px: float, max_cycles: int, chunk: list[tuple[int, FloatArray]]) -> list[PositioningRun]:
    """One task (on a worker): a workcell of its own, built here and never pickled, and the chunk's runs."""
    with make_cell() as cell:
        return [run_one(cell, net, mode, seed, tol_px, max_cycles, item) for item in chunk]


def run_series(ex: Any, cell: Workcell, make_cell: Callable[[], Workcell], net: JacobianNetwork, mode: str,
               seed: tuple[int, ...], targets: FloatArray, tol_px: float, max_cycles: int, chunk_size: int | None,
               progress: bool, desc: str) -> list[PositioningRun]:
    """Run i positions to ``targets[i]`` drawing from ``item_rng(seed, i)``: here in `cell` (`ex` None), or on
    the resolved executor `ex`, each task in a workcell built by `make_cell`; the same runs either way."""
    items = [(i, np.asarray(targets[i], dtype=np.float64)) for i in range(targets.shape[0])]
    if ex is None:
        return [run_one(cell, net, mode, seed, tol_px, max_cycles, item)
                for item in tqdm(items, desc=desc, unit="point", disable=not progress)]
    task = functools.partial(run_chunk, make_cell, net, mode, seed, float(tol_px), int(max_cycles))
    return parallel_map(task, items, executor=ex, chunk_size=chunk_size, batched=True, progress=progress,
                        desc=desc, unit="point")


def error_table(runs: list[PositioningRun], points: FloatArray, targets: FloatArray, central: NDArray[np.bool_],
                log: Callable[[int, FloatArray, FloatArray, FloatArray, FloatArray], None] | None) -> ErrorTable:
    """Table I/II errors of `runs` at the true `points` (M, 3) [m] with visual `targets` (M, dv) [px];
    `log(i, target, c, p, point)` gets the first `N_LOGGED_RUNS` runs (a recording)."""
    n = TABLE_CYCLES + 1
    e_mm, e_px, e_l1 = (np.full((points.shape[0], n), np.nan) for _ in range(3))
    for i, run in enumerate(runs):
        c = padded(list(run.c), n, targets.shape[1])
        p = padded(list(run.p), n, 3)
        e_mm[i] = 1e3 * np.linalg.norm(p - points[i], axis=1)
        e_px[i] = np.linalg.norm(c - targets[i], axis=1)
        e_l1[i] = np.abs(c - targets[i]).sum(axis=1)
        if log is not None and i < N_LOGGED_RUNS:
            log(i, targets[i], c, p, points[i])
    return ErrorTable(points, central, e_mm, e_px, e_l1)


def bump_result(runs: list[PositioningRun], points: FloatArray, targets: FloatArray, shift_px: FloatArray,
                yaw_deg: float, pitch_deg: float, tol_px: float, max_cycles: int,
                log: Callable[[int, FloatArray, FloatArray, FloatArray, FloatArray], None] | None) -> BumpResult:
    """The camera-bump result of `runs` (`log` as in `error_table`)."""
    m = points.shape[0]
    cycles = np.zeros(m, dtype=np.int64)
    converged = np.zeros(m, dtype=bool)
    outside = np.zeros(m, dtype=bool)
    fin_px, fin_l1, fin_mm = (np.full(m, np.nan) for _ in range(3))
    for i, run in enumerate(runs):
        r = run.result
        cycles[i], converged[i], outside[i] = r.cycles, r.converged, r.outside_region
        fin_px[i] = r.final_error_px
        fin_l1[i] = float(np.abs(r.c_px - targets[i]).sum())
        fin_mm[i] = 1e3 * float(np.linalg.norm(run.p[-1] - points[i]))
        if log is not None and i < N_LOGGED_RUNS:
            log(i, targets[i], run.c, run.p, points[i])
    return BumpResult(float(yaw_deg), float(pitch_deg), points, shift_px, cycles, converged, fin_px, fin_l1, fin_mm,
                      outside, float(tol_px), int(max_cycles))
