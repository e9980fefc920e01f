"""Learning on against learning off after the paper's camera bump (`estim jacnet learn`).

The future work of Valencia 1996 (sections 4 and 6; `docs/sources.md`): a network
that improves where feedback is slow. The grid is measured with the unbumped
cameras (analytic mode, as `estim jacnet`), then both cameras are turned by
`bump_deg` in yaw and pitch (`sim.jacnet_experiments.bumped_cameras`: the paper's
10 deg), and the same sequence of `n_positionings` random targets inside the grid
(what the BUMPED cameras see with the tool there) is positioned twice, with the
same noise draws:

* learning off: `estim.jacnet.LearningNetwork` with ``learn=False`` (exactly
  `estim.jacnet.position` with the fixed network);
* learning on: Broyden updates, node insertion, bump detection and local
  re-anchoring (`estim.jacnet.learning`).

Each positioning stops at ``tol_px`` (3 px, the paper's bump precision) or
`max_cycles`. The curves are the cycles per positioning against the number of
positionings made; the summary gives the mean over the first and the second
half and the largest count.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from estim.errors import InvalidInputError
from estim.jacnet import JacobianNetwork
from estim.jacnet.learning import LearningNetwork, LearningOptions
from estim.typing import FloatArray, NDArray
from estim.validation import as_float, as_int
from sim.workcell.cell import Workcell
from sim.workcell.measure import GridSpec, measure_grid
from sim.workcell.plant import WorkcellPlant

__all__ = ["LearningCurve", "LearningComparison", "run_learning"]


@dataclass(frozen=True, eq=False)
class LearningCurve:
    """One pass over the targets.

    Attributes
    ----------
    learn : bool
    cycles : int array, shape (M,)
        Feedback corrections to reach `tol_px`, per positioning in order.
    converged : bool array, shape (M,)
    open_loop_px : array, shape (M,)
        The miss after the open-loop move [px].
    final_mm : array, shape (M,)
        True distance of the tool from the target point at the end [mm] (simulator truth).
    n_nodes_end : int
        Nodes at the end (measured plus inserted).
    bump_detected_at : int
        Positioning (0-based) at which the bump was detected, -1 if never.
    """

    learn: bool
    cycles: NDArray[np.int64]
    converged: NDArray[np.bool_]
    open_loop_px: FloatArray
    final_mm: FloatArray
    n_nodes_end: int
    bump_detected_at: int

    def running_mean(self, window: int = 10) -> FloatArray:
        """Mean cycles over the last `window` positionings, per positioning (M,)."""
        c = self.cycles.astype(np.float64)
        cs = np.concatenate([[0.0], np.cumsum(c)])
        idx = np.arange(1, c.size + 1)
        lo = np.maximum(0, idx - int(window))
        return (cs[idx] - cs[lo]) / (idx - lo)

    def as_dict(self) -> dict[str, Any]:
        half = self.cycles.size // 2
        return {"learn": self.learn, "cycles": self.cycles.tolist(), "converged": self.converged.tolist(),
                "open_loop_px": [round(float(v), 3) for v in self.open_loop_px],
                "final_mm": [round(float(v), 3) for v in self.final_mm],
                "mean_cycles": float(self.cycles.mean()),
                "mean_cycles_first_half": float(self.cycles[:half].mean()) if half else None,
                "mean_cycles_second_half": float(self.cycles[half:].mean()),
                "max_cycles_used": int(self.cycles.max()), "all_converged": bool(self.converged.all()),
                "n_nodes_end": self.n_nodes_end, "bump_detected_at": self.bump_detected_at}


@dataclass(frozen=True, eq=False)
class LearningComparison:
    """Learning off and on over the same targets after the bump."""

    off: LearningCurve
    on: LearningCurve
    bump_deg: float
    tol_px: float
    max_cycles: int
    seed: int
    wall_s: float

    def table(self) -> str:
        """Both curves summarised (mean cycles to `tol_px` over windows of positionings)."""
        lines = [f"Learning after a {self.bump_deg:g} deg camera bump (yaw and pitch), cycles to {self.tol_px:g} px"]
        for c in (self.off, self.on):
            d = c.as_dict()
            first = c.cycles[:10].mean()
            upto50 = c.cycles[:50]
            lines.append(f"learning {'on ' if c.learn else 'off'}: mean {d['mean_cycles']:.2f} (first 10: {first:.2f}, "
                         f"positionings 26-50: {upto50[25:].mean() if upto50.size > 25 else float('nan'):.2f}), "
                         f"max {d['max_cycles_used']}, all converged: {d['all_converged']}, "
                         f"nodes at the end {c.n_nodes_end}, bump detected at positioning {c.bump_detected_at}")
        lines.append(f"wall {self.wall_s:.1f} s")
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        return {"bump_deg": self.bump_deg, "tol_px": self.tol_px, "max_cycles": self.max_cycles, "seed": self.seed,
                "wall_s": self.wall_s, "off": self.off.as_dict(), "on": self.on.as_dict()}


def run_learning(
    *,
    seed: int = 0,
    n_positionings: int = 60,
    bump_deg: float = 10.0,
    tol_px: float = 3.0,
    max_cycles: int = 10,
    n_warmup: int = 10,
    grid: GridSpec | None = None,
    options: LearningOptions | None = None,
    progress: bool = False,
) -> LearningComparison:
    """Measure, bump, and position the same targets with learning off and on (module docstring).

    Parameters
    ----------
    seed : int
    n_positionings : int
        Targets after the bump (the curves' length).
    bump_deg : float
        Yaw and pitch of the bump [deg].
    tol_px : float
        Stop when the visual error is below this [px].
    max_cycles : int
        Most corrections per positioning.
    n_warmup : int
        Positionings before the bump, with the unbumped cameras (the residuals'
        normal size, which the bump detector compares with).
    grid : GridSpec, optional
        Default the paper's 5 x 17 x 8.
    options : LearningOptions, optional
    progress : bool

    Returns
    -------
    LearningComparison
    """
    from sim.jacnet_experiments import bump_points, bumped_cameras

    t0 = time.perf_counter()
    seed = as_int(seed, "seed", min=0)
    n_positionings = as_int(n_positionings, "n_positionings", min=1)
    n_warmup = as_int(n_warmup, "n_warmup", min=0)
    bump_deg = as_float(bump_deg, "bump_deg", min=0.0, max=30.0)
    grid = GridSpec() if grid is None else grid
    if not isinstance(grid, GridSpec):
        raise InvalidInputError(f"grid must be a GridSpec, got {type(grid).__name__}")
    cell = Workcell()
    bumped = Workcell(bumped_cameras(cell.cameras, bump_deg, -bump_deg), repeatability=cell.repeatability,
                      sigma_px=cell.sigma_px)
    try:
        m = measure_grid(cell, grid, "analytic", rng=np.random.default_rng([seed, 0]), progress=progress)
        net = JacobianNetwork.fit(m.samples, method="factor_graph")
        warm_p, warm_c, _ = bump_points(cell, cell, grid, max(n_warmup, 1), np.random.default_rng([seed, 5]))
        pts, tgt, _ = bump_points(cell, bumped, grid, n_positionings, np.random.default_rng([seed, 6]))
        curves = []
        for learn in (False, True):
            # the warm-up positionings (unbumped cameras) and then the bumped sequence, one network throughout
            ln_targets = np.concatenate([warm_c[:n_warmup], tgt])
            ln_points = np.concatenate([warm_p[:n_warmup], pts])
            curve = _two_cells(net, learn, options, cell, bumped, ln_targets, ln_points, n_warmup, tol_px,
                               max_cycles, seed)
            curves.append(curve)
    finally:
        cell.close()
        bumped.close()
    return LearningComparison(curves[0], curves[1], bump_deg, float(tol_px), int(max_cycles), seed,
                              time.perf_counter() - t0)


def _two_cells(net: JacobianNetwork, learn: bool, options: LearningOptions | None, cell: Workcell, bumped: Workcell,
               targets: FloatArray, points: FloatArray, n_warmup: int, tol_px: float, max_cycles: int,
               seed: int) -> LearningCurve:
    """Warm-up positionings in `cell`, then the rest in `bumped`, with one learning network; curve of the rest."""
    ln = LearningNetwork(net, options, learn=learn)
    plants = (WorkcellPlant(cell, "analytic", np.random.default_rng([seed, 7])),
              WorkcellPlant(bumped, "analytic", np.random.default_rng([seed, 8])))
    m = targets.shape[0] - n_warmup
    cycles, conv = np.zeros(m, np.int64), np.zeros(m, bool)
    ol, fin = np.full(m, np.nan), np.full(m, np.nan)
    detected = -1
    for i in range(targets.shape[0]):
        plant = plants[0] if i < n_warmup else plants[1]
        r, ev = ln.position(targets[i], plant, tol_px=tol_px, max_cycles=max_cycles)
        j = i - n_warmup
        if j < 0:
            continue
        cycles[j], conv[j], ol[j] = r.cycles, r.converged, ev.open_loop_error_px
        fin[j] = 1e3 * float(np.linalg.norm(plant.last_tool_position() - points[i]))
        if ev.bump_detected and detected < 0:
            detected = j
    return LearningCurve(learn, cycles, conv, ol, fin, ln.n_nodes, detected)
