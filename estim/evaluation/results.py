"""The values a comparison returns: one `EstimatorResult` per estimator, the `Comparison` table.

The JSON keys of `Comparison.as_dict` are what `estim compare --json` writes.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from estim.ballistic.crossing import Crossing
from estim.errors import InvalidInputError
from estim.evaluation.causal import Prediction
from estim.io.atomic import write_json_atomic
from estim.typing import FloatArray


@dataclass(frozen=True)
class EstimatorResult:
    """One estimator over every throw of a comparison (errors in the catch plane).

    Attributes
    ----------
    name : str
        The row's label (an estimator name, or e.g. "gtsam_known_drag").
    per_frame_rms_mm : array, shape (N,)
        RMS over throws of the crossing error predicted after frame k [mm]; NaN
        where no throw had a prediction yet.
    final_rmse_mm : float
        RMS of the crossing error after the last frame [mm].
    max_error_from_6_mm : float
        Worst error after samples 6..N over all throws [mm] (the thesis's figure of merit).
    bound_rms_mm : float
        RMS of the Cramér-Rao bound of the same frames [mm].
    efficiency : float
        final_rmse / bound_rms (1 = efficient).
    nees_mean, nees_interval : float, (float, float)
        Average NEES of the final crossing (2 dof) and its 95 % chi-square interval.
    cost_per_update_ms : float
        Online: median `update`; batch: one solve on all frames [ms].
    frame_period_s : float
    n_throws, n_failed : int
        Throws, and throws with no final crossing.
    run_s_per_throw : float
        Wall time of its causal run on one throw (all updates and predicted crossings) [s]:
        where the time of a comparison goes.
    """

    name: str
    per_frame_rms_mm: FloatArray
    final_rmse_mm: float
    max_error_from_6_mm: float
    bound_rms_mm: float
    efficiency: float
    nees_mean: float
    nees_interval: tuple[float, float]
    cost_per_update_ms: float
    frame_period_s: float
    n_throws: int
    n_failed: int
    run_s_per_throw: float = float("nan")

    @property
    def cost_fraction_of_frame(self) -> float:
        """The cost of one update as a fraction of the frame period (below 1: it keeps up with the camera)."""
        return self.cost_per_update_ms * 1e-3 / self.frame_period_s

    def as_dict(self) -> dict[str, Any]:
        """The row as JSON values (NaN per-frame entries as null): the keys ``estim compare --json`` writes."""
        return {
            "per_frame_rms_mm": [None if not np.isfinite(v) else float(v) for v in self.per_frame_rms_mm],
            "final_rmse_mm": self.final_rmse_mm, "max_error_from_sample6_mm": self.max_error_from_6_mm,
            "bound_rms_mm": self.bound_rms_mm, "efficiency": self.efficiency,
            "nees_mean": self.nees_mean, "nees_95_interval": list(self.nees_interval),
            "cost_per_update_ms": self.cost_per_update_ms, "cost_fraction_of_frame": self.cost_fraction_of_frame,
            "n_throws": self.n_throws, "n_failed": self.n_failed, "run_s_per_throw": self.run_s_per_throw,
        }


@dataclass(frozen=True)
class ThrowPredictions:
    """Every estimator's predictions on one throw (kept for the first throw, to record it)."""

    truth: Crossing
    predictions: Mapping[str, tuple[Prediction | None, ...]]


@dataclass(frozen=True)
class Comparison:
    """The estimators of one comparison, with what it ran on (labels only)."""

    scenario: str
    seed: int
    mode: str
    n_throws: int
    results: tuple[EstimatorResult, ...]
    first_throw: ThrowPredictions | None = field(default=None, repr=False, compare=False)

    def result(self, name: str) -> EstimatorResult:
        """The row of estimator `name`."""
        for r in self.results:
            if r.name == name:
                return r
        raise KeyError(f"no estimator {name!r} in this comparison ({', '.join(r.name for r in self.results)})")

    def table(self) -> str:
        """The comparison as a text table, one estimator per line."""
        head = (f"estim compare {self.scenario}: {self.n_throws} throw(s), seed {self.seed}, {self.mode} detections\n"
                f"{'estimator':<17}{'final RMSE':>11}{'max err >=6':>12}{'bound':>9}{'eff.':>7}"
                f"{'NEES':>7}  {'95% int.':<13}{'ms/update':>10}{'x frame':>9}")
        lines = [head, "-" * len(head.splitlines()[-1])]
        for r in self.results:
            lines.append(f"{r.name:<17}{r.final_rmse_mm:>9.3f}mm{r.max_error_from_6_mm:>10.3f}mm"
                         f"{r.bound_rms_mm:>7.3f}mm{r.efficiency:>7.2f}{r.nees_mean:>7.2f}  "
                         f"[{r.nees_interval[0]:.2f}, {r.nees_interval[1]:.2f}]{'':<2}{r.cost_per_update_ms:>9.3f}"
                         f"{r.cost_fraction_of_frame:>9.4f}" + (f"  ({r.n_failed} failed)" if r.n_failed else ""))
        lines.append("errors are in the catch plane; 'max err >=6' is the worst error after samples 6..N of the "
                     "throws; eff. = RMSE / Cramér-Rao bound")
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        """The comparison as JSON values: its labels and one `EstimatorResult.as_dict` per estimator."""
        return {"scenario": self.scenario, "seed": self.seed, "mode": self.mode, "n_throws": self.n_throws,
                "estimators": {r.name: r.as_dict() for r in self.results}}


def write_json(comparison: Comparison, path: Path, overwrite: bool = False) -> None:
    """`comparison.as_dict()` as JSON, written atomically; an existing file only with `overwrite`."""
    if not isinstance(comparison, Comparison):
        raise InvalidInputError(f"comparison must be an estim.evaluation.Comparison, got {type(comparison).__name__}")
    write_json_atomic(path, comparison.as_dict(), overwrite=overwrite, what="comparison")
