"""`run_experiments`: the grid measured once, each fit, Tables I and II, the camera bump, the scale case.

See the package docstring (`sim.jacnet_experiments`) for what each experiment does.
"""

from __future__ import annotations

import functools
import math
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from estim.errors import InvalidInputError
from estim.jacnet import JacobianNetwork
from estim.jacnet.samples import save_samples
from estim.parallel import ExecutorSpec, check_executor, executor_scope, n_workers
from sim.jacnet_experiments.points import box_centres, bump_points, bumped_cameras, central_half, renamed, seen_at
from sim.jacnet_experiments.results import FITS, PAPER, TABLE_CYCLES, FitResult, JacnetReport
from sim.jacnet_experiments.runs import BUMP_MAX_CYCLES, NEVER_TOL_PX, bump_result, error_table, run_series
from sim.jacnet_experiments.scale import scale_case_result
from sim.workcell import GridSpec, Workcell, measure_grid, mm_per_px

__all__ = ["MOTOR_NAMES", "file_bytes", "run_experiments"]

MOTOR_NAMES = ("column", "shoulder", "elbow")


def file_bytes(net: JacobianNetwork) -> int:
    """Size of `net` saved as ``.npz`` (float32, deflated) [bytes]."""
    with tempfile.TemporaryDirectory() as tmp:
        return int(net.save(Path(tmp) / "net.npz").stat().st_size)


def run_experiments(
    fit: str = "both",
    *,
    seed: int = 0,
    mode: str = "analytic",
    n_bump_points: int = 25,
    scale_case: bool = True,
    quick: bool = False,
    progress: bool = True,
    rrd: str | Path | None = None,
    bump_deg: float = 10.0,
    samples_out: str | Path | None = None,
    executor: ExecutorSpec = None,
    chunk_size: int | None = None,
) -> JacnetReport:
    """Run the paper's experiments (module docstring) and return the report.

    Parameters
    ----------
    fit : {"factor_graph", "finite_difference", "both"}
    seed : int
        Seeds every draw (measurement noise, plants, bump points, scale case). Node i
        of the grid draws from ``default_rng([seed, 0, i])``, Table I run i (both fits
        alike) from ``default_rng([seed, 1, i])`` and bump run i from
        ``default_rng([seed, 4, i])`` (`sim.workcell.measure.item_rng`): the report is
        the same for any `executor` and any `chunk_size`.
    samples_out : path, optional
        Also write the measured grid (`estim.jacnet.save_samples`); an existing
        file is not replaced.
    mode : {"analytic", "rendered"} ("render" accepted)
        How the workcell sees the end point while measuring and positioning.
    n_bump_points : int
        Points of the camera-bump experiment (paper: 25).
    scale_case : bool
        Run the 43,520-node industrial case (`sim.jacnet_experiments.scale`).
    quick : bool
        Skip the scale case whatever `scale_case` says.
    progress : bool
        tqdm progress bars.
    rrd : path, optional
        Write a Rerun recording there (``.rrd``; must not exist).
    bump_deg : float
        Camera bump in yaw and in pitch [deg].
    executor : ExecutorSpec
        Where the grid's nodes and the Table I and bump runs go (`estim.parallel`):
        None (a plain loop here), a number of workers (a Dask LocalCluster, one for
        the whole run), a scheduler address, a `dask.distributed.Client` or a
        `concurrent.futures.Executor`. Each task builds its own workcell (pybullet
        client); the fits and the scale case run here.
    chunk_size : int, optional
        Nodes or runs per task (default: `estim.parallel.parallel_map`'s, at most 64).

    Returns
    -------
    JacnetReport
    """
    t_start = time.perf_counter()
    if fit == "both":
        fits = FITS
    elif fit in FITS:
        fits = (fit,)
    else:
        raise InvalidInputError(f"fit must be 'finite_difference', 'factor_graph' or 'both', got {fit!r}")
    if mode == "render":
        mode = "rendered"
    if mode not in ("analytic", "rendered"):
        raise InvalidInputError(f"mode must be 'analytic' or 'rendered', got {mode!r}")
    if int(n_bump_points) != n_bump_points or n_bump_points < 1:
        raise InvalidInputError(f"n_bump_points must be a positive integer, got {n_bump_points!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidInputError(f"seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    check_executor(executor)
    if chunk_size is not None and (isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1):
        raise InvalidInputError(f"chunk_size must be an integer >= 1, got {chunk_size!r}")
    grid = GridSpec()
    rec = None
    # picklable recipes of the two workcells: each task on a worker builds its own
    make_cell: Callable[[], Workcell] = functools.partial(Workcell)
    cell = make_cell()
    make_bumped: Callable[[], Workcell] = functools.partial(
        Workcell, bumped_cameras(cell.cameras, bump_deg, -bump_deg), repeatability=cell.repeatability,
        sigma_px=cell.sigma_px)
    bumped_cell = make_bumped()
    try:
        with executor_scope(executor) as ex:  # one cluster for the grid and every run
            t0 = time.perf_counter()
            m = measure_grid(cell if ex is None else make_cell, grid, mode, seed=(seed, 0),  # type: ignore[arg-type]
                             executor=ex, chunk_size=chunk_size, progress=progress)
            measure_s = time.perf_counter() - t0
            if samples_out is not None:  # the measured grid as a file (truth kept apart, never in the samples)
                save_samples(m.samples, samples_out, truth={"node_p_world": m.node_p_world,
                                                            "probe_p_world": m.probe_p_world},
                             metadata={"workcell_mode": mode, "seed": int(seed), "grid_shape": list(grid.shape)})
            points = box_centres(grid)
            central = central_half(points, grid)
            targets = seen_at(cell, points)
            seen = np.isfinite(targets).all(axis=1)
            points, targets, central = points[seen], targets[seen], central[seen]
            scale = float(np.median([mm_per_px(cam, points) for cam in cell.cameras]))
            bump_p, bump_c, bump_shift = bump_points(cell, bumped_cell, grid, int(n_bump_points),
                                                      np.random.default_rng([seed, 2]))
            if rrd is not None:
                from estim import recording

                cams = (*cell.cameras, *renamed(bumped_cell.cameras, "_bumped"))
                rec = recording.JacnetRecorder.open(rrd, cams, cell.cameras, m.samples.node_c_px, m.node_p_world,
                                                    fits=fits, experiments=("table1", "bump"),
                                                    recording_id=f"jacnet-seed{seed}")
            results = []
            for method in fits:
                t0 = time.perf_counter()
                net = JacobianNetwork.fit(m.samples, method=method)
                fit_s = time.perf_counter() - t0
                log_table = log_bump = None
                if rec is not None:
                    # a motor step that moves the tool about 2 cm: column 2 cm, joints 2 cm / 0.35 m
                    rec.log_jacobians(cell.cameras, net.node_c_px, net.node_J, method,
                                      motor_step=(0.02, 0.02 / 0.35, 0.02 / 0.35), motor_names=MOTOR_NAMES)
                    log_table = rec.positioning_logger(cell.cameras, "table1", method)
                    log_bump = rec.positioning_logger(renamed(bumped_cell.cameras, "_bumped"), "bump", method)
                runs = run_series(ex, cell, make_cell, net, mode, (seed, 1), targets, NEVER_TOL_PX, TABLE_CYCLES,
                             chunk_size, progress, f"Table I ({method})")
                table = error_table(runs, points, targets, central, log_table)
                # 25 short runs: one task per worker (each task builds a workcell of its own)
                bump_chunk = chunk_size if chunk_size is not None or ex is None else math.ceil(
                    bump_c.shape[0] / n_workers(ex))
                runs = run_series(ex, bumped_cell, make_bumped, net, mode, (seed, 4), bump_c, PAPER["bump_tol_px"],
                             BUMP_MAX_CYCLES, bump_chunk, progress, f"camera bump ({method})")
                bump = bump_result(runs, bump_p, bump_c, bump_shift, bump_deg, -bump_deg, PAPER["bump_tol_px"],
                             BUMP_MAX_CYCLES, log_bump)
                results.append(FitResult(method, fit_s, net, table, bump, file_bytes(net)))
    except BaseException:  # also Ctrl-C: the cluster's work is cancelled, one started here closed
        if rec is not None:
            rec.abort()  # no half-written recording
        raise
    finally:
        cell.close()
        bumped_cell.close()
        if rec is not None:
            rec.finish()  # the error plots, then the file (a no-op after abort)
    scale_result = scale_case_result(fits, seed, progress) if scale_case and not quick else None
    notes = [f"measured in {mode} mode"]
    if mode == "analytic":
        notes[0] += (" (projected LED centres + pixel noise; --render differences rendered LED images, ~50x slower: "
                     "minutes)")
    notes.append(f"{points.shape[0]} box centres of the {grid.shape[0]}x{grid.shape[1]}x{grid.shape[2]} grid "
                 f"({grid.shape[0] - 1}x{grid.shape[1] - 1}x{grid.shape[2] - 1}); the paper used {PAPER['n_points']} "
                 "points")
    notes.append("targets: the noise-free view of each true point (where the operator clicks); errors [mm]: true "
                 "landed tool position (repeatability included) after each move")
    notes.append(f"Table II zone 1: the {int(central.sum())} points nearest the grid centre in normalised Chebyshev "
                 "distance (the paper: a central parallelepiped with half the points)")
    notes.append(f"bump: left camera yaw +{bump_deg:g} deg, right -{bump_deg:g} deg, both pitch -{bump_deg:g} deg; "
                 "cycles stop on the Euclidean visual error (the paper sums the coordinates: the summed error is "
                 "reported too)")
    notes.append("scale case on the analytic SCARA plant (estim.bench.jacnet 'industrial'): the workcell's arm cannot "
                 "reach twice the workspace" if scale_result is not None else "scale case skipped")
    return JacnetReport(seed=int(seed), mode=mode, grid_shape=grid.shape, n_nodes=m.samples.n_nodes, mm_per_px=scale,
                        measure_s=measure_s, fits=tuple(results), scale=scale_result,
                        elapsed_s=time.perf_counter() - t_start, notes=tuple(notes))
