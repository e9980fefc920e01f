"""The records of `run_experiments` and the report: Tables I and II, the camera bump, fits, the scale case.

Each record is a frozen dataclass with an ``as_dict`` (JSON-ready; what ``estim jacnet --json``
writes); `JacnetReport` gathers them, checks the headline targets (`JacnetReport.checks`) and
prints the tables beside the paper's numbers (`PAPER`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from estim.errors import InvalidInputError
from estim.jacnet import JacobianNetwork
from estim.typing import FloatArray, NDArray

__all__ = ["FITS", "PAPER", "TABLE_CYCLES", "TIMING_KEYS", "BumpResult", "ErrorTable", "FitResult", "JacnetReport",
           "ScaleResult", "json_floats"]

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
#: Table I runs exactly 0, 1, 2 feedback cycles (`NEVER_TOL_PX` in `sim.jacnet_experiments.runs`).
TABLE_CYCLES = 2
#: Wall times in `JacnetReport.as_dict` (top level, per fit, scale case): measurements, not results.
TIMING_KEYS = ("measure_s", "elapsed_s", "fit_s", "query_us")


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
            out[zone] = {"mean_mm": json_floats(self.mean_mm(zone)), "std_mm": json_floats(self.std_mm(zone))}
        out["median_mm"] = json_floats(np.nanmedian(self.errors_mm, axis=0))
        out["max_mm"] = json_floats(np.nanmax(self.errors_mm, axis=0))
        out["mean_px"] = json_floats(np.nanmean(self.errors_px, axis=0))
        out["fraction_l1_le_3px"] = json_floats(np.mean(self.errors_l1_px <= 3.0, axis=0))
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
            "final_error_px": json_floats(self.final_error_px),
            "final_error_l1_px": json_floats(self.final_error_l1_px),
            "final_error_mm": json_floats(self.final_error_mm),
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
        for k in range(TABLE_CYCLES + 1):
            row = f"  {k:<8}{PAPER['table1_mean_mm'][k]:>8.2f} +- {PAPER['table1_std_mm'][k]:<4.2f}"
            row += "".join(f"{f.table.mean_mm()[k]:>14.2f} +- {f.table.std_mm()[k]:<4.2f}" for f in self.fits)
            lines.append(row)
        lines += ["", "Table II: mean error [mm], central half (zone 1) / outer half (zone 2)"]
        lines.append(f"  {'cycles':<8}{'paper':>16}" + "".join(f"{f.method:>22}" for f in self.fits))
        for k in range(TABLE_CYCLES + 1):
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


def json_floats(a: FloatArray) -> list[float | None]:
    """`a` flattened to Python floats for JSON, None where not finite."""
    return [None if not np.isfinite(v) else float(v) for v in np.asarray(a, dtype=np.float64).ravel()]
