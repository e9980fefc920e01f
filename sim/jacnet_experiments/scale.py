"""The scale case: the paper's industrial cell on the analytic SCARA plant (`estim.bench.jacnet`).

20 x 68 x 32 = 43,520 nodes (8-10x the workcell's volume, nodes twice as dense; the workcell's
arm cannot reach twice its workspace). Per fit: fit and query times, the Jacobians' error,
storage, and positioning errors at random points (noise-free plant) after 0, 1, 2 cycles.
"""

from __future__ import annotations

import time

import numpy as np
from tqdm import tqdm

from estim.bench import jacnet as jacnet_bench
from estim.jacnet import position
from sim.jacnet_experiments.results import TABLE_CYCLES, ScaleResult
from sim.jacnet_experiments.runs import NEVER_TOL_PX, TrackedPlant, padded
from sim.workcell import mm_per_px

__all__ = ["scale_case_result"]


def scale_case_result(fits: tuple[str, ...], seed: int, progress: bool, n_targets: int = 200) -> ScaleResult:
    """The scale case for each method of `fits` (seeded by `seed`; `n_targets` random test points)."""
    rng = np.random.default_rng([seed, 3])
    bar = tqdm(total=1 + 2 * len(fits), desc="scale case (43,520 nodes)", disable=not progress)
    t0 = time.perf_counter()
    case = jacnet_bench.make_case("industrial", rng=np.random.default_rng(seed))
    measure_s = time.perf_counter() - t0
    bar.update(1)
    lo = np.asarray(case.origin_world)
    hi = lo + case.spacing_m * (np.array(case.shape) - 1)
    # random test points inside the grid, kept half a step away from its faces
    p = lo + 0.5 * case.spacing_m + (hi - lo - case.spacing_m) * rng.random((n_targets, 3))
    c = case.plant.visual_from_world(p)
    keep = np.isfinite(c).all(axis=1)
    p, c = p[keep], c[keep]
    scale = float(np.median([mm_per_px(cam, p) for cam in (case.plant.cam_left, case.plant.cam_right)]))
    fit_s, query, jerr, errors = {}, {}, {}, {}
    for method in fits:
        net, fit_s[method] = jacnet_bench.time_fit(case.samples, method)
        bar.update(1)
        query[method] = jacnet_bench.time_query(net, jacnet_bench.random_targets(case, 2000, rng), rng)
        jerr[method] = float(np.median(jacnet_bench.jacobian_errors(case, net)))
        tracked = TrackedPlant(case.plant, case.plant.forward_kinematics)
        e = np.full((p.shape[0], TABLE_CYCLES + 1), np.nan)
        for i in range(p.shape[0]):
            tracked.reset()
            position(net, c[i], tracked, tol_px=NEVER_TOL_PX, max_cycles=TABLE_CYCLES)
            e[i] = 1e3 * np.linalg.norm(padded(tracked.p, TABLE_CYCLES + 1, 3) - p[i], axis=1)
        errors[method] = tuple(float(v) for v in np.nanmean(e, axis=0))
        bar.update(1)
    bar.close()
    bpn = 4 * (case.samples.dim_visual + case.samples.dim_motor + case.samples.dim_visual * case.samples.dim_motor)
    return ScaleResult(case.shape, case.samples.n_nodes, measure_s, fit_s, query, jerr, errors, scale, bpn,
                       bpn * case.samples.n_nodes, int(p.shape[0]))
