"""``estim bench jacnet``: lookup + one Newton step, fits and storage of the network of Jacobians.

Nothing here asserts a time: the functions measure and return numbers, for a CLI
or a notebook to report (`run_jacnet_bench` gives the command's `BenchReport`).
Targets: lookup + one Newton step <= 10 us per query at 680 nodes and <= 15 us at
~43,500 nodes; factor-graph fit <= 0.2 s at 680 nodes and <= 20 s at ~43,500;
<= 80 bytes per node. The single-query path uses the
cell grid of `estim.jacnet.lookup`, built once per network (``index_build_s``).

Cases, both on `estim.jacnet.analytic.ScaraPlant`:

* ``"paper"``: the paper's grid, 5 x 17 x 8 = 680 nodes at 5 cm, 15 mm probes.
* ``"industrial"``: 8x the volume with nodes twice as dense (2x per axis each),
  20 x 68 x 32 = 43,520 nodes at 2.5 cm (the scene scaled by 2 so that the
  cameras still see it all).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

from estim.bench.report import BenchReport, BenchRow, machine_info
from estim.bench.timing import best_of, time_calls
from estim.errors import InvalidInputError
from estim.jacnet.analytic import ScaraPlant, grid_points, measure_grid
from estim.jacnet.network import JacobianNetwork
from estim.jacnet.samples import GridSamples
from estim.typing import FloatArray

__all__ = ["BenchCase", "jacobian_errors", "make_case", "random_targets", "run", "run_jacnet_bench", "time_fit",
           "time_query"]


@dataclass(frozen=True, eq=False)
class BenchCase:
    """A plant and its measured grid."""

    name: str
    plant: ScaraPlant
    samples: GridSamples
    shape: tuple[int, int, int]
    spacing_m: float
    origin_world: tuple[float, float, float]


def make_case(
    name: str = "paper",
    *,
    sigma_px: float = 0.5,
    sigma_q: tuple[float, float, float] = (1e-3, 3e-3, 3e-3),
    rng: np.random.Generator | None = None,
) -> BenchCase:
    """Build the ``"paper"`` (680 nodes) or ``"industrial"`` (43,520 nodes) case.

    Noise: `sigma_px` [px] on every pixel coordinate, `sigma_q` (z [m], shoulder
    [rad], elbow [rad]) on every recorded motor coordinate; `rng` defaults to a
    fixed seed (0) so that the benchmark is reproducible.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    if name == "paper":
        scale, shape, spacing = 1.0, (5, 17, 8), 0.05
    elif name == "industrial":
        scale, shape, spacing = 2.0, (20, 68, 32), 0.025
    else:
        raise InvalidInputError(f"case must be 'paper' or 'industrial', got {name!r}")
    plant = ScaraPlant.default(scale=scale)
    centre = scale * np.array([0.35, 0.0, 0.175])
    origin = centre - spacing * (np.array(shape) - 1) / 2.0
    samples = measure_grid(plant, shape, spacing, origin, probe_m=0.015, sigma_px=sigma_px,
                           sigma_q=sigma_q if sigma_px or any(sigma_q) else 0.0, rng=rng)
    return BenchCase(name, plant, samples, shape, spacing, tuple(origin.tolist()))


def random_targets(case: BenchCase, n: int, rng: np.random.Generator) -> FloatArray:
    """Visual coordinates (n, dv) [px] of uniformly random Cartesian points inside the grid."""
    lo = np.asarray(case.origin_world)
    hi = lo + case.spacing_m * (np.array(case.shape) - 1)
    p = lo + (hi - lo) * rng.random((n, 3))
    return case.plant.visual_from_world(p)


def time_query(
    net: JacobianNetwork, targets: FloatArray, rng: np.random.Generator, repeats: int = 3
) -> dict[str, float]:
    """Per-query cost of nearest-node lookup + eq. 13 + one modified-Newton step [us].

    The "measurement" of the Newton step is the target plus 1 px noise (the plant's
    own cost is not the network's). Returns the best of `repeats` runs for the
    single-query fast path (``single_us``, wall; ``single_cpu_us``, the process's CPU time, which a
    loaded machine inflates less; the one-off build of its lookup grid: ``index_build_s``), the same
    through the validated public `motor_for` (``public_single_us``), and the batch path (``batch_us`` per target).
    """
    targets = np.ascontiguousarray(targets, dtype=np.float64)
    index_build_s = time_calls(net.lookup_grid, 1).best_s  # built once per network, on the first single query
    measured = targets + rng.standard_normal(targets.shape)
    rows = list(zip(targets, measured))
    J = net.node_J

    def single() -> None:
        for c, c_meas in rows:
            q, i = net.motor_for_point(c)
            net.newton_step(q, i, c, c_meas)  # one modified-Newton correction, q + J_i (c - c_meas)

    def public() -> None:
        for c, c_meas in rows:
            q = net.motor_for(c)
            i, _ = net.nearest(c)
            q + J[i] @ (c - c_meas)

    def batch() -> None:
        q = net.motor_for(targets)
        idx, _ = net.nearest(targets)
        q + np.einsum("mav,mv->ma", J[idx], targets - measured)

    t_single = time_calls(single, repeats)
    n = len(rows)
    return {"single_us": 1e6 * t_single.best_s / n, "single_cpu_us": 1e6 * t_single.best_cpu_s / n,
            "public_single_us": 1e6 * best_of(public, repeats) / n, "batch_us": 1e6 * best_of(batch, repeats) / n,
            "index_build_s": index_build_s}


def time_fit(samples: GridSamples, method: str = "factor_graph", repeats: int = 1,
             cpu: dict[str, float] | None = None) -> tuple[JacobianNetwork, float]:
    """Fit and return the network and the best wall time of `repeats` fits [s].

    `cpu`, if given, receives ``cpu["best_s"]``: the least CPU time (`time.process_time`)
    of the fits, which a loaded machine inflates less than the wall time.
    """
    t = time_calls(lambda: JacobianNetwork.fit(samples, method=method), repeats)
    if cpu is not None:
        cpu["best_s"] = t.best_cpu_s
    return t.result, t.best_s


def jacobian_errors(case: BenchCase, net: JacobianNetwork) -> FloatArray:
    """Relative Frobenius error of each node's Jacobian against the plant's exact one, (N,)."""
    p, _ = grid_points(case.shape, case.spacing_m, case.origin_world)
    J_true = case.plant.true_jacobian(case.plant.inverse_kinematics(p))
    return np.linalg.norm(net.node_J - J_true, axis=(1, 2)) / np.linalg.norm(J_true, axis=(1, 2))


def run(cases: tuple[str, ...] = ("paper", "industrial"), n_queries: int = 2000, seed: int = 0) -> dict[str, dict]:
    """Measure build / fit / query times and Jacobian errors for the cases.

    Returns
    -------
    dict
        Per case: ``n_nodes``, ``measure_s`` (generating the samples),
        ``fit_fd_s``, ``fit_fg_s`` (wall), ``fit_fg_cpu_s`` (CPU time of the same
        fits), ``median_J_err_fd``, ``median_J_err_fg``,
        ``bytes_per_node``, and the `time_query` numbers of the factor-graph
        network.
    """
    rng = np.random.default_rng(seed)
    out: dict[str, dict] = {}
    for name in cases:
        made = time_calls(lambda: make_case(name, rng=np.random.default_rng(seed)), 1)
        case, measure_s = made.result, made.best_s
        # best of 3 where a fit takes well under a second (the least disturbed run)
        repeats = 3 if case.samples.n_nodes <= 5000 else 1
        net_fd, fit_fd_s = time_fit(case.samples, "finite_difference", repeats=repeats)
        fg_cpu: dict[str, float] = {}
        net_fg, fit_fg_s = time_fit(case.samples, "factor_graph", repeats=repeats, cpu=fg_cpu)
        res = {
            "n_nodes": case.samples.n_nodes,
            "measure_s": measure_s,
            "fit_fd_s": fit_fd_s,
            "fit_fg_s": fit_fg_s,
            "fit_fg_cpu_s": fg_cpu["best_s"],
            "fg_solver": net_fg.report.solver if net_fg.report else "",
            "median_J_err_fd": float(np.median(jacobian_errors(case, net_fd))),
            "median_J_err_fg": float(np.median(jacobian_errors(case, net_fg))),
            "bytes_per_node": net_fg.nbytes_per_node,
        }
        res.update(time_query(net_fg, random_targets(case, n_queries, rng), rng))
        out[name] = res
    return out


# the targets each row is reported against (docs/results.md)
QUERY_TARGETS_US = {"paper": 10.0, "industrial": 15.0}
FIT_TARGETS_S = {"paper": 0.2, "industrial": 20.0}


def run_jacnet_bench(quick: bool = False) -> BenchReport:
    """The rows of ``estim bench jacnet``: `run` on the paper case, and on the industrial one too
    unless `quick`, one case at a time under a progress bar (the industrial case takes about a minute)."""
    from tqdm import tqdm

    cases = ("paper",) if quick else ("paper", "industrial")
    results = {}
    for name in tqdm(cases, desc="bench jacnet (industrial case ~1 min)", unit="case", file=sys.stderr):
        results.update(run(cases=(name,), n_queries=500 if quick else 2000))
    rows = []
    for name, r in results.items():
        label = f"{name} ({r['n_nodes']} nodes)"
        rows += [
            BenchRow(f"{label}: lookup + Newton step", r["single_us"], "us/query",
                     f"target <= {QUERY_TARGETS_US[name]:.0f} us"),
            BenchRow(f"{label}: same, CPU time", r["single_cpu_us"], "us/query", "less inflated by load"),
            BenchRow(f"{label}: same through public motor_for", r["public_single_us"], "us/query"),
            BenchRow(f"{label}: batch of targets", r["batch_us"], "us/target"),
            BenchRow(f"{label}: factor-graph fit", r["fit_fg_s"], "s", f"target <= {FIT_TARGETS_S[name]:g} s"),
            BenchRow(f"{label}: factor-graph fit, CPU time", r["fit_fg_cpu_s"], "s", "less inflated by load"),
            BenchRow(f"{label}: finite-difference fit", r["fit_fd_s"], "s"),
            BenchRow(f"{label}: median Jacobian error, FD", 100 * r["median_J_err_fd"], "%"),
            BenchRow(f"{label}: median Jacobian error, factor graph", 100 * r["median_J_err_fg"], "%"),
            BenchRow(f"{label}: storage", r["bytes_per_node"], "bytes/node", "target <= 80 (paper: 80)"),
        ]
    return BenchReport(tuple(rows), machine_info(), title="estim bench jacnet")
