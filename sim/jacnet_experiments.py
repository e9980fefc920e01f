"""The experiments of Valencia 1996 (network of Jacobians) in the workcell: `estim jacnet`.

docs/sources.md (Valencia 1996); the paper's section 5. `run_experiments` measures the
paper's 5 x 17 x 8 grid in `sim.workcell` (analytic mode by default: projected
LED centres plus pixel noise; ``mode="rendered"`` differences rendered LED-on /
LED-off images, about 50x slower: 4-5 minutes), fits the network with finite differences
(the paper) and/or the GTSAM factor graph, and reproduces:

Table I
    The arm is positioned at every box centre of the grid (the centre of each
    cell between 8 neighbouring nodes: 4 x 16 x 7 = 448 points for 5 x 17 x 8;
    the paper reports 513 points "distributed as explained below", which no
    box-centre count of its grid gives). The target of each point is what the
    unbumped cameras see with the end point exactly there (the workcell's
    noise-free projection of the true point, "where the operator clicks"); the
    network never sees the point. Each run is the open-loop move (eq. 13) and
    exactly two modified-Newton corrections (`estim.jacnet.position` with a
    vanishing tolerance, so that it never stops early, and ``max_cycles=2``).
    A wrapper around the plant records, after every move, the TRUE position the
    tool landed at (the workcell's repeatability noise included); the error
    after k cycles [mm] is ``|p_tool_k - p_box_centre|``.
Table II
    The same errors split into the paper's two zones, "a central parallelepiped
    (zone 1) and the rest (zone 2), each one containing half of the test
    points": points are ranked by their normalised Chebyshev distance from the
    centre of the grid (``max_a |p_a - centre_a| / half_extent_a``, ties by the
    normalised Euclidean distance) and the first half is zone 1.
Camera bump
    After measuring, both cameras are turned by `bump_deg` (default 10 deg) in
    yaw (about the world vertical through the camera centre; left +, right -)
    and pitch (about the camera's x axis), in a second workcell with the same
    arm. 25 random points inside the grid (seeded) that both bumped cameras see
    are targeted with what the BUMPED cameras see of them, and the network
    measured with the unbumped cameras positions the arm with
    ``position(net, target, bumped_plant, tol_px=3.0, max_cycles=10)``: the
    reported cycles are that call's ``r.cycles`` (paper: <= 5 on all 25). The
    paper's 3 px is a sum over the coordinates; `position` stops on the
    Euclidean norm, so the summed (L1) error at the stop is reported beside it.
Storage
    `JacobianNetwork.nbytes_per_node` (float32 c, q, J: 60 bytes for
    dv = dm = 3) and the total, against the paper's 80 bytes / 55 KB, plus the
    size of the saved ``.npz`` file.
Scale case
    The paper's industrial cell (8-10x the volume, nodes twice as dense,
    < 3.5 MB): `estim.bench.jacnet.make_case("industrial")`, 20 x 68 x 32 =
    43,520 nodes on the analytic SCARA plant (`estim.jacnet.analytic`: the
    workcell's arm cannot reach twice the workspace, and measuring 300,000
    poses in pybullet is needlessly slow). Fit and query times, storage, and
    positioning errors at random points (noise-free plant).

Seeds and workers
    Node i of the grid, Table I run i and bump run i each draw their noise from
    their own generator, ``default_rng([seed, stream, i])`` (streams 0, 1, 4;
    `sim.workcell.measure.item_rng`; both fits see the same runs' noise), so
    ``executor=`` (``estim jacnet --workers N`` / ``--scheduler``) runs them as
    batches on Dask, each task in a workcell (pybullet client) built on the worker,
    and the report less its wall times (``as_dict(timings=False)``, what ``--json``
    writes) is the same for 1, 2 or N workers and any ``chunk_size``.

Rerun (``rrd=path``): the cameras, the nodes in 3-D and in each image, every
node's Jacobian as image arrows per motor axis and fit, and a few positioning
runs (Table I and bump) cycle by cycle on the ``cycle`` timeline
(`estim.recording`, section "Jacobian network").
"""

from __future__ import annotations

import functools
import math
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from estim import Camera
from estim.errors import InvalidInputError
from estim.jacnet import JacobianNetwork, PositioningResult, position
from estim.bench import jacnet as jacnet_bench
from estim.parallel import ExecutorSpec, check_executor, executor_scope, n_workers, parallel_map
from estim.typing import FloatArray, NDArray
from estim.jacnet.samples import save_samples
from sim.workcell import GridSpec, Workcell, WorkcellPlant, measure_grid, mm_per_px
from sim.workcell.measure import item_rng

__all__ = [
    "PAPER",
    "TIMING_KEYS",
    "BumpResult",
    "ErrorTable",
    "FitResult",
    "JacnetReport",
    "ScaleResult",
    "box_centres",
    "bumped_cameras",
    "central_half",
    "run_experiments",
]

#: The paper's numbers (Valencia 1996, section 5; docs/sources.md).
PAPER: dict[str, Any] = {
    "n_points": 513,
    "table1_mean_mm": (3.41, 2.71, 2.55),
    "table1_std_mm": (4.10, 2.91, 2.47),
    "table2_central_mean_mm": (3.326, 2.516, 2.407),
    "table2_outer_mean_mm": (3.486, 2.902, 2.701),
    "bump_deg": 10.0,
    "bump_points": 25,
    "bump_tol_px": 3.0,
    "bump_max_cycles": 5,
    "bytes_per_node": 80,
    "total_bytes": 55_000,
    "scale_total_bytes": 3_500_000,
    "mm_per_px": 2.0,
}

FITS = ("finite_difference", "factor_graph")
#: Table I runs exactly 0, 1, 2 feedback cycles: a tolerance no measurement reaches.
_NEVER_TOL_PX = 1e-9
_TABLE_CYCLES = 2
_N_LOGGED_RUNS = 5
_BUMP_MAX_CYCLES = 10
#: Wall times in `JacnetReport.as_dict` (top level, per fit, scale case): measurements, not results.
TIMING_KEYS = ("measure_s", "elapsed_s", "fit_s", "query_us")
_MOTOR_NAMES = ("column", "shoulder", "elbow")


# ---------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class ErrorTable:
    """Positioning errors at the test points after 0, 1, 2 feedback cycles (Tables I and II).

    Attributes
    ----------
    points_world : array, shape (M, 3)
        The true test points [m].
    central : bool array, shape (M,)
        Zone 1 of Table II (`central_half`).
    errors_mm : array, shape (M, 3)
        ``|p_tool - p|`` [mm] after 0, 1, 2 cycles (true landed tool position); NaN
        where the run stopped (not visible).
    errors_px : array, shape (M, 3)
        ``|c* - c|`` Euclidean [px] after each measurement.
    errors_l1_px : array, shape (M, 3)
        Summed over the coordinates [px] (the paper's "adding up the differences").
    """

    points_world: FloatArray
    central: NDArray[np.bool_]
    errors_mm: FloatArray
    errors_px: FloatArray
    errors_l1_px: FloatArray

    @property
    def n_points(self) -> int:
        return int(self.points_world.shape[0])

    @property
    def n_failed(self) -> int:
        """Runs that did not get all three measurements."""
        return int(np.isnan(self.errors_mm).any(axis=1).sum())

    def _rows(self, zone: str) -> FloatArray:
        if zone == "all":
            return self.errors_mm
        if zone == "central":
            return self.errors_mm[self.central]
        if zone == "outer":
            return self.errors_mm[~self.central]
        raise InvalidInputError(f"zone must be 'all', 'central' or 'outer', got {zone!r}")

    def mean_mm(self, zone: str = "all") -> FloatArray:
        """Mean error [mm] after 0, 1, 2 cycles, shape (3,)."""
        return np.nanmean(self._rows(zone), axis=0)

    def std_mm(self, zone: str = "all") -> FloatArray:
        """Standard deviation [mm] after 0, 1, 2 cycles, shape (3,)."""
        return np.nanstd(self._rows(zone), axis=0, ddof=1)

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"n_points": self.n_points, "n_failed": self.n_failed,
                               "n_central": int(self.central.sum())}
        for zone in ("all", "central", "outer"):
            out[zone] = {"mean_mm": _floats(self.mean_mm(zone)), "std_mm": _floats(self.std_mm(zone))}
        out["median_mm"] = _floats(np.nanmedian(self.errors_mm, axis=0))
        out["max_mm"] = _floats(np.nanmax(self.errors_mm, axis=0))
        out["mean_px"] = _floats(np.nanmean(self.errors_px, axis=0))
        out["fraction_l1_le_3px"] = _floats(np.mean(self.errors_l1_px <= 3.0, axis=0))
        return out


@dataclass(frozen=True, eq=False)
class BumpResult:
    """The camera-bump experiment: a network measured before, cameras turned after.

    Attributes
    ----------
    yaw_deg, pitch_deg : float
        The bump of each camera [deg] (left yaw +, right yaw -).
    points_world : array, shape (P, 3)
        The target points [m].
    shift_px : array, shape (P,)
        How far the bump moved each target in visual space [px].
    cycles : int array, shape (P,)
        ``position(..., tol_px, max_cycles).cycles``.
    converged : bool array, shape (P,)
    final_error_px, final_error_l1_px, final_error_mm : arrays, shape (P,)
        At the stop: Euclidean and summed visual error [px], true tool error [mm].
    outside_region : bool array, shape (P,)
        The bumped target lay beyond its nearest node's extrapolation radius.
    tol_px : float
    max_cycles : int
    """

    yaw_deg: float
    pitch_deg: float
    points_world: FloatArray
    shift_px: FloatArray
    cycles: NDArray[np.int64]
    converged: NDArray[np.bool_]
    final_error_px: FloatArray
    final_error_l1_px: FloatArray
    final_error_mm: FloatArray
    outside_region: NDArray[np.bool_]
    tol_px: float
    max_cycles: int

    @property
    def n_points(self) -> int:
        return int(self.cycles.shape[0])

    @property
    def max_cycles_used(self) -> int:
        return int(self.cycles.max()) if self.n_points else 0

    def as_dict(self) -> dict[str, Any]:
        return {
            "yaw_deg": self.yaw_deg, "pitch_deg": self.pitch_deg, "n_points": self.n_points,
            "tol_px": self.tol_px, "max_cycles": self.max_cycles,
            "cycles": [int(c) for c in self.cycles], "converged": [bool(c) for c in self.converged],
            "n_converged": int(self.converged.sum()), "max_cycles_used": self.max_cycles_used,
            "mean_cycles": float(np.mean(self.cycles)) if self.n_points else math.nan,
            "mean_shift_px": float(np.mean(self.shift_px)) if self.n_points else math.nan,
            "n_outside_region": int(self.outside_region.sum()),
            "final_error_px": _floats(self.final_error_px), "final_error_l1_px": _floats(self.final_error_l1_px),
            "final_error_mm": _floats(self.final_error_mm),
        }


@dataclass(frozen=True, eq=False)
class FitResult:
    """One fit of the network and its experiments.

    Attributes
    ----------
    method : str
    fit_s : float
        Wall time of `JacobianNetwork.fit` [s].
    network : JacobianNetwork
    table : ErrorTable
    bump : BumpResult
    file_bytes : int
        Size of the network saved as ``.npz`` (float32, deflated) [bytes].
    """

    method: str
    fit_s: float
    network: JacobianNetwork
    table: ErrorTable
    bump: BumpResult
    file_bytes: int

    def as_dict(self) -> dict[str, Any]:
        return {"method": self.method, "fit_s": self.fit_s, "table": self.table.as_dict(),
                "bump": self.bump.as_dict(), "bytes_per_node": self.network.nbytes_per_node,
                "total_bytes": self.network.nbytes_per_node * self.network.n_nodes, "file_bytes": self.file_bytes}


@dataclass(frozen=True, eq=False)
class ScaleResult:
    """The industrial-cell scale case on the analytic plant (`estim.bench.jacnet`).

    Attributes
    ----------
    shape : (int, int, int)
    n_nodes : int
    measure_s : float
        Generating the samples [s].
    fit_s : dict
        Fit wall time per method [s].
    query_us : dict
        Per method, `estim.bench.jacnet.time_query` (lookup + eq. 13 + one Newton step) [us].
    median_J_rel_error : dict
        Per method, median relative Frobenius error of the node Jacobians.
    errors_mm : dict
        Per method, mean positioning error [mm] at random points after 0, 1, 2 cycles.
    mm_per_px : float
        Median image scale of that plant over the targets [mm/px].
    bytes_per_node, total_bytes : int
    n_targets : int
    """

    shape: tuple[int, int, int]
    n_nodes: int
    measure_s: float
    fit_s: dict[str, float]
    query_us: dict[str, dict[str, float]]
    median_J_rel_error: dict[str, float]
    errors_mm: dict[str, tuple[float, float, float]]
    mm_per_px: float
    bytes_per_node: int
    total_bytes: int
    n_targets: int

    def as_dict(self) -> dict[str, Any]:
        return {"shape": list(self.shape), "n_nodes": self.n_nodes, "measure_s": self.measure_s,
                "fit_s": dict(self.fit_s), "query_us": {k: dict(v) for k, v in self.query_us.items()},
                "median_J_rel_error": dict(self.median_J_rel_error),
                "mean_error_mm": {k: list(v) for k, v in self.errors_mm.items()}, "mm_per_px": self.mm_per_px,
                "bytes_per_node": self.bytes_per_node, "total_bytes": self.total_bytes, "n_targets": self.n_targets,
                "paper_total_bytes_below": PAPER["scale_total_bytes"]}


@dataclass(frozen=True, eq=False)
class JacnetReport:
    """Everything `run_experiments` measured; `table()` prints it, `as_dict()` is JSON-ready.

    Attributes
    ----------
    seed : int
    mode : "analytic" | "rendered"
    grid_shape : (int, int, int)
    n_nodes : int
    mm_per_px : float
        Median image scale over the box centres and both cameras [mm/px] ("one
        pixel's worth of distance"; the paper: about 2 mm).
    measure_s : float
        Measuring the grid [s].
    fits : tuple of FitResult
    scale : ScaleResult or None
    elapsed_s : float
        The whole run [s].
    notes : tuple of str
        How this differs from the paper.
    """

    seed: int
    mode: str
    grid_shape: tuple[int, int, int]
    n_nodes: int
    mm_per_px: float
    measure_s: float
    fits: tuple[FitResult, ...]
    scale: ScaleResult | None
    elapsed_s: float
    notes: tuple[str, ...]

    def fit(self, method: str) -> FitResult:
        """The result of one fit method."""
        for f in self.fits:
            if f.method == method:
                return f
        raise InvalidInputError(f"no fit {method!r} in this report (have {[f.method for f in self.fits]})")

    def checks(self) -> dict[str, bool]:
        """The headline targets, each True when met (see the module docstring)."""
        out: dict[str, bool] = {}
        for f in self.fits:
            out[f"{f.method}: mean error after 2 cycles <= 1 px ({self.mm_per_px:.2f} mm)"] = bool(
                f.table.mean_mm()[2] <= self.mm_per_px)
            out[f"{f.method}: bump <= {PAPER['bump_max_cycles']} cycles to {f.bump.tol_px:g} px on all "
                f"{f.bump.n_points} points"] = bool(
                f.bump.converged.all() and f.bump.max_cycles_used <= PAPER["bump_max_cycles"])
        if len(self.fits) == 2:
            fd, fg = self.fit("finite_difference"), self.fit("factor_graph")
            out["factor graph: lower 0-cycle error or fewer bump cycles than finite differences"] = bool(
                fg.table.mean_mm()[0] <= fd.table.mean_mm()[0] or fg.bump.cycles.mean() < fd.bump.cycles.mean())
        out[f"storage <= {PAPER['bytes_per_node']} bytes per node"] = bool(
            all(f.network.nbytes_per_node <= PAPER["bytes_per_node"] for f in self.fits))
        if self.scale is not None:
            out[f"scale case total < {PAPER['scale_total_bytes'] / 1e6:g} MB"] = bool(
                self.scale.total_bytes < PAPER["scale_total_bytes"])
        return out

    def as_dict(self, timings: bool = True) -> dict[str, Any]:
        """JSON-ready; ``timings=False`` leaves out every wall time (`TIMING_KEYS`): what is left
        is the same for any executor and chunking (what ``estim jacnet --json`` writes)."""
        out = {
            "seed": self.seed, "mode": self.mode, "grid_shape": list(self.grid_shape), "n_nodes": self.n_nodes,
            "n_box_centres": self.fits[0].table.n_points if self.fits else 0, "mm_per_px": self.mm_per_px,
            "measure_s": self.measure_s, "elapsed_s": self.elapsed_s,
            "paper": {k: list(v) if isinstance(v, tuple) else v for k, v in PAPER.items()},
            "fits": {f.method: f.as_dict() for f in self.fits},
            "scale": None if self.scale is None else self.scale.as_dict(),
            "checks": self.checks(), "notes": list(self.notes),
        }
        if not timings:
            for d in (out, *out["fits"].values(), out["scale"] or {}):
                for key in TIMING_KEYS:
                    d.pop(key, None)
        return out

    def table(self) -> str:
        """The report as text: Tables I and II beside the paper, bump, storage, scale, checks."""
        n_pts = self.fits[0].table.n_points if self.fits else 0
        nx, ny, nz = self.grid_shape
        lines = [(f"Network of Jacobians (Valencia 1996) in the workcell: {nx}x{ny}x{nz} = {self.n_nodes} nodes, "
                  f"{self.mode} mode, seed {self.seed}; 1 px ~ {self.mm_per_px:.2f} mm (paper ~2 mm)"), ""]
        lines.append(f"Table I: error [mm] at {n_pts} box centres (paper: {PAPER['n_points']}), mean +- std")
        head = f"  {'cycles':<8}{'paper':>16}" + "".join(f"{f.method:>22}" for f in self.fits)
        lines.append(head)
        for k in range(_TABLE_CYCLES + 1):
            row = f"  {k:<8}{PAPER['table1_mean_mm'][k]:>8.2f} +- {PAPER['table1_std_mm'][k]:<4.2f}"
            row += "".join(f"{f.table.mean_mm()[k]:>14.2f} +- {f.table.std_mm()[k]:<4.2f}" for f in self.fits)
            lines.append(row)
        lines += ["", "Table II: mean error [mm], central half (zone 1) / outer half (zone 2)"]
        lines.append(f"  {'cycles':<8}{'paper':>16}" + "".join(f"{f.method:>22}" for f in self.fits))
        for k in range(_TABLE_CYCLES + 1):
            row = f"  {k:<8}{PAPER['table2_central_mean_mm'][k]:>8.3f} / {PAPER['table2_outer_mean_mm'][k]:<5.3f}"
            row += "".join(f"{f.table.mean_mm('central')[k]:>14.3f} / {f.table.mean_mm('outer')[k]:<5.3f}"
                           for f in self.fits)
            lines.append(row)
        lines.append("")
        for f in self.fits:
            b = f.bump
            hist = np.bincount(b.cycles, minlength=b.max_cycles + 1)
            lines.append(f"Camera bump ({f.method}): yaw {b.yaw_deg:g} deg, pitch {b.pitch_deg:g} deg, targets moved "
                         f"{np.mean(b.shift_px):.0f} px on average; cycles to {b.tol_px:g} px on {b.n_points} points: "
                         f"max {b.max_cycles_used}, mean {np.mean(b.cycles):.2f}, {int(b.converged.sum())} converged "
                         f"(paper: <= {PAPER['bump_max_cycles']} on all {PAPER['bump_points']})")
            lines.append("  cycles histogram: " + ", ".join(f"{k}: {int(n)}" for k, n in enumerate(hist) if n)
                         + f"; summed error at stop <= 3 px on {int((b.final_error_l1_px <= 3.0).sum())}")
        lines.append("")
        if self.fits:
            net = self.fits[0].network
            total_kb = net.nbytes_per_node * net.n_nodes / 1e3
            lines.append(f"Storage: {net.nbytes_per_node} bytes/node (paper 80), {total_kb:.1f} kB for {net.n_nodes} "
                         "nodes (paper 55 KB); .npz file "
                         + ", ".join(f"{f.method} {f.file_bytes / 1e3:.1f} kB" for f in self.fits))
            lines.append("Fit time: " + ", ".join(f"{f.method} {f.fit_s:.3f} s" for f in self.fits)
                         + f"; measuring the grid {self.measure_s:.1f} s")
        if self.scale is not None:
            s = self.scale
            lines.append(f"Scale case (analytic plant, {s.shape[0]}x{s.shape[1]}x{s.shape[2]} = {s.n_nodes} nodes, "
                         f"8x the volume, 2x denser): {s.total_bytes / 1e6:.2f} MB (paper < 3.5 MB), "
                         f"samples {s.measure_s:.1f} s")
            for m in s.fit_s:
                e = s.errors_mm[m]
                lines.append(f"  {m}: fit {s.fit_s[m]:.2f} s, query {s.query_us[m]['single_us']:.1f} us "
                             f"(lookup + eq. 13 + 1 Newton step), median |J err| {s.median_J_rel_error[m]:.3f}, "
                             f"error at {s.n_targets} points {e[0]:.2f} / {e[1]:.2f} / {e[2]:.2f} mm "
                             f"after 0/1/2 cycles (1 px ~ {s.mm_per_px:.1f} mm)")
        else:
            lines.append("Scale case: skipped")
        lines += ["", "Checks:"]
        lines += [f"  [{'ok' if ok else 'FAIL'}] {name}" for name, ok in self.checks().items()]
        lines += ["", "Notes:"] + [f"  - {n}" for n in self.notes]
        lines.append(f"({self.elapsed_s:.1f} s)")
        return "\n".join(lines)


def _floats(a: FloatArray) -> list[float | None]:
    return [None if not np.isfinite(v) else float(v) for v in np.asarray(a, dtype=np.float64).ravel()]


# ---------------------------------------------------------------------- geometry of the experiments
def box_centres(grid: GridSpec) -> FloatArray:
    """Centres (M, 3) [m] of the cells between 8 neighbouring nodes: (nx-1)(ny-1)(nz-1) points, C order."""
    shape = np.array(grid.shape) - 1
    if (shape < 1).any():
        raise InvalidInputError(f"the grid {grid.shape} has no box (need >= 2 nodes per axis)")
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), axis=-1).reshape(-1, 3)
    return np.asarray(grid.origin_world) + grid.spacing_m * (idx + 0.5)


def central_half(points_world: FloatArray, grid: GridSpec) -> NDArray[np.bool_]:
    """Zone 1 of Table II: the half of the points nearest the grid's centre in normalised Chebyshev distance.

    ``d = max_a |p_a - centre_a| / half_extent_a`` (a parallelepiped of the grid's
    proportions), ties broken by the normalised Euclidean distance; the first
    ``M // 2`` points are zone 1.
    """
    lo = np.asarray(grid.origin_world)
    half = 0.5 * grid.spacing_m * (np.array(grid.shape) - 1)
    rel = (points_world - (lo + half)) / half
    order = np.lexsort((np.linalg.norm(rel, axis=1), np.abs(rel).max(axis=1)))
    central = np.zeros(points_world.shape[0], dtype=bool)
    central[order[: points_world.shape[0] // 2]] = True
    return central


def bumped_cameras(cameras: tuple[Camera, Camera], yaw_deg: float, pitch_deg: float) -> tuple[Camera, Camera]:
    """The (left, right) cameras turned in place: yaw about the world z axis through the camera
    centre (left +yaw, right -yaw), then pitch about the camera's own x axis.

    ``R_world_cam' = Rz(+-yaw) R_world_cam Rx(pitch)``; position, K and distortion unchanged.
    """
    out = []
    for sign, cam in zip((1.0, -1.0), cameras):
        T = cam.T_world_cam.copy()
        T[:3, :3] = (Rotation.from_euler("z", sign * yaw_deg, degrees=True).as_matrix() @ T[:3, :3]
                     @ Rotation.from_euler("x", pitch_deg, degrees=True).as_matrix())
        out.append(Camera(cam.K, T, cam.size_px, cam.dist, cam.name))
    return out[0], out[1]


def _seen_at(cell: Workcell, p_world: FloatArray) -> FloatArray:
    """What the cameras of `cell` see (noise-free) with the end point exactly at each point: (M, dv), NaN = not seen.

    The true inverse kinematics is used only to place the simulated arm (this is the
    operator showing the target), never by the network.
    """
    q = cell.geometry.inverse_kinematics(p_world, cell.gripper_yaw_rad)
    out = np.full((p_world.shape[0], cell.dim_visual), np.nan)
    for i, qi in enumerate(q):
        cell.set_joints(cell.command(qi))
        obs = cell.observe("analytic", pixel_noise=False)
        out[i] = obs.c_px
    return out


class _TrackedPlant:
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
        self.c, self.p = [], []


def _workcell_tracker(plant: WorkcellPlant) -> _TrackedPlant:
    # the true position the arm LANDED at (repeatability noise included), not the command's
    return _TrackedPlant(plant, lambda q: plant.last_tool_position().copy())


def _padded(rows: list[FloatArray], n: int, width: int) -> FloatArray:
    out = np.full((n, width), np.nan)
    if rows:
        out[: len(rows)] = np.asarray(rows)[:n]
    return out


# ---------------------------------------------------------------------- experiments
@dataclass(frozen=True, eq=False)
class _Run:
    """One positioning run: every measurement c (k, dv) [px], the true landed tool positions p (k, 3) [m]
    after each move, and `position`'s result."""

    c: FloatArray
    p: FloatArray
    result: PositioningResult


def _run_one(cell: Workcell, net: JacobianNetwork, mode: str, seed: tuple[int, ...], tol_px: float,
             max_cycles: int, item: tuple[int, FloatArray]) -> _Run:
    """Run `index` of a seeded series: ``position`` to `target` in `cell`, with its own generator
    ``item_rng(seed, index)`` for the repeatability and pixel noise."""
    index, target = item
    tracked = _workcell_tracker(WorkcellPlant(cell, mode, item_rng(seed, index)))
    r = position(net, target, tracked, tol_px=tol_px, max_cycles=max_cycles)
    dv = target.shape[0]
    return _Run(np.asarray(tracked.c, dtype=np.float64).reshape(-1, dv),
                np.asarray(tracked.p, dtype=np.float64).reshape(-1, 3), r)


def _runs_task(make_cell: Callable[[], Workcell], net: JacobianNetwork, mode: str, seed: tuple[int, ...],
               tol_px: float, max_cycles: int, chunk: list[tuple[int, FloatArray]]) -> list[_Run]:
    """One task (on a worker): a workcell of its own, built here and never pickled, and the chunk's runs."""
    with make_cell() as cell:
        return [_run_one(cell, net, mode, seed, tol_px, max_cycles, item) for item in chunk]


def _runs(ex: Any, cell: Workcell, make_cell: Callable[[], Workcell], net: JacobianNetwork, mode: str,
          seed: tuple[int, ...], targets: FloatArray, tol_px: float, max_cycles: int, chunk_size: int | None,
          progress: bool, desc: str) -> list[_Run]:
    """Run i positions to ``targets[i]`` drawing from ``item_rng(seed, i)``: here in `cell` (`ex` None), or on
    the resolved executor `ex`, each task in a workcell built by `make_cell`; the same runs either way."""
    items = [(i, np.asarray(targets[i], dtype=np.float64)) for i in range(targets.shape[0])]
    if ex is None:
        return [_run_one(cell, net, mode, seed, tol_px, max_cycles, item)
                for item in tqdm(items, desc=desc, unit="point", disable=not progress)]
    task = functools.partial(_runs_task, make_cell, net, mode, seed, float(tol_px), int(max_cycles))
    return parallel_map(task, items, executor=ex, chunk_size=chunk_size, batched=True, progress=progress,
                        desc=desc, unit="point")


def _table(runs: list[_Run], points: FloatArray, targets: FloatArray, central: NDArray[np.bool_],
           log: Callable[[int, FloatArray, FloatArray, FloatArray, FloatArray], None] | None) -> ErrorTable:
    n = _TABLE_CYCLES + 1
    e_mm, e_px, e_l1 = (np.full((points.shape[0], n), np.nan) for _ in range(3))
    for i, run in enumerate(runs):
        c = _padded(list(run.c), n, targets.shape[1])
        p = _padded(list(run.p), n, 3)
        e_mm[i] = 1e3 * np.linalg.norm(p - points[i], axis=1)
        e_px[i] = np.linalg.norm(c - targets[i], axis=1)
        e_l1[i] = np.abs(c - targets[i]).sum(axis=1)
        if log is not None and i < _N_LOGGED_RUNS:
            log(i, targets[i], c, p, points[i])
    return ErrorTable(points, central, e_mm, e_px, e_l1)


def _bump(runs: list[_Run], points: FloatArray, targets: FloatArray, shift_px: FloatArray, yaw_deg: float,
          pitch_deg: float, tol_px: float, max_cycles: int,
          log: Callable[[int, FloatArray, FloatArray, FloatArray, FloatArray], None] | None) -> BumpResult:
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
        if log is not None and i < _N_LOGGED_RUNS:
            log(i, targets[i], run.c, run.p, points[i])
    return BumpResult(float(yaw_deg), float(pitch_deg), points, shift_px, cycles, converged, fin_px, fin_l1, fin_mm,
                      outside, float(tol_px), int(max_cycles))


def _bump_points(cell: Workcell, bumped: Workcell, grid: GridSpec, n: int, rng: np.random.Generator
                 ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """`n` random points inside the grid that both the original and the bumped cameras see;
    their bumped targets and how far the bump moved them [px]."""
    lo = np.asarray(grid.origin_world)
    hi = lo + grid.spacing_m * (np.array(grid.shape) - 1)
    pts, tgt, shift = [], [], []
    for _ in range(50):
        p = lo + (hi - lo) * rng.random((2 * n, 3))
        c_bumped = _seen_at(bumped, p)
        c_orig = _seen_at(cell, p)
        ok = np.isfinite(c_bumped).all(axis=1) & np.isfinite(c_orig).all(axis=1)
        pts.append(p[ok])
        tgt.append(c_bumped[ok])
        shift.append(np.linalg.norm(c_bumped[ok] - c_orig[ok], axis=1))
        if sum(len(a) for a in pts) >= n:
            break
    p, c, s = (np.concatenate(a)[:n] for a in (pts, tgt, shift))
    if p.shape[0] < n:
        raise InvalidInputError(f"only {p.shape[0]} of {n} bump points are visible in the bumped cameras")
    return p, c, s


def _scale_case(fits: tuple[str, ...], seed: int, progress: bool, n_targets: int = 200) -> ScaleResult:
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
        tracked = _TrackedPlant(case.plant, case.plant.forward_kinematics)
        e = np.full((p.shape[0], _TABLE_CYCLES + 1), np.nan)
        for i in range(p.shape[0]):
            tracked.reset()
            position(net, c[i], tracked, tol_px=_NEVER_TOL_PX, max_cycles=_TABLE_CYCLES)
            e[i] = 1e3 * np.linalg.norm(_padded(tracked.p, _TABLE_CYCLES + 1, 3) - p[i], axis=1)
        errors[method] = tuple(float(v) for v in np.nanmean(e, axis=0))
        bar.update(1)
    bar.close()
    bpn = 4 * (case.samples.dim_visual + case.samples.dim_motor + case.samples.dim_visual * case.samples.dim_motor)
    return ScaleResult(case.shape, case.samples.n_nodes, measure_s, fit_s, query, jerr, errors, scale, bpn,
                       bpn * case.samples.n_nodes, int(p.shape[0]))


def _file_bytes(net: JacobianNetwork) -> int:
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
        Run the 43,520-node industrial case (about a minute with the factor graph).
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
            targets = _seen_at(cell, points)
            seen = np.isfinite(targets).all(axis=1)
            points, targets, central = points[seen], targets[seen], central[seen]
            scale = float(np.median([mm_per_px(cam, points) for cam in cell.cameras]))
            bump_p, bump_c, bump_shift = _bump_points(cell, bumped_cell, grid, int(n_bump_points),
                                                      np.random.default_rng([seed, 2]))
            if rrd is not None:
                from estim import recording

                cams = (*cell.cameras, *_renamed(bumped_cell.cameras, "_bumped"))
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
                                      motor_step=(0.02, 0.02 / 0.35, 0.02 / 0.35), motor_names=_MOTOR_NAMES)
                    log_table = rec.positioning_logger(cell.cameras, "table1", method)
                    log_bump = rec.positioning_logger(_renamed(bumped_cell.cameras, "_bumped"), "bump", method)
                runs = _runs(ex, cell, make_cell, net, mode, (seed, 1), targets, _NEVER_TOL_PX, _TABLE_CYCLES,
                             chunk_size, progress, f"Table I ({method})")
                table = _table(runs, points, targets, central, log_table)
                # 25 short runs: one task per worker (a task builds a workcell, ~25 ms)
                bump_chunk = chunk_size if chunk_size is not None or ex is None else math.ceil(
                    bump_c.shape[0] / n_workers(ex))
                runs = _runs(ex, bumped_cell, make_bumped, net, mode, (seed, 4), bump_c, PAPER["bump_tol_px"],
                             _BUMP_MAX_CYCLES, bump_chunk, progress, f"camera bump ({method})")
                bump = _bump(runs, bump_p, bump_c, bump_shift, bump_deg, -bump_deg, PAPER["bump_tol_px"],
                             _BUMP_MAX_CYCLES, log_bump)
                results.append(FitResult(method, fit_s, net, table, bump, _file_bytes(net)))
    except BaseException:  # also Ctrl-C: the cluster's work is cancelled, one started here closed
        if rec is not None:
            rec.abort()  # no half-written recording
        raise
    finally:
        cell.close()
        bumped_cell.close()
        if rec is not None:
            rec.finish()  # the error plots, then the file (a no-op after abort)
    scale_result = _scale_case(fits, seed, progress) if scale_case and not quick else None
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


def _renamed(cameras: tuple[Camera, ...], suffix: str) -> tuple[Camera, ...]:
    return tuple(Camera(c.K, c.T_world_cam, c.size_px, c.dist, c.name + suffix) for c in cameras)
