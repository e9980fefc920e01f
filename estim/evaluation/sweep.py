"""The statistics of a design sweep: per grid point, the catch rate and the crossing RMSE with their intervals.

A sweep (`sim.sweep.run_sweep`) runs the same seeded throws at every point of a one-
or two-parameter grid and keeps a `ThrowSummary` of each: its outcome (one of
`OUTCOMES`) and the error of its final predicted crossing [m]. `summarise_point` turns
a point's throws into a `SweepPoint`: the catch rate with its 95 % Wilson score
interval, and the RMSE of the final crossing errors with a 95 % percentile-bootstrap
interval over the throws (`estim.evaluation.stats`). A `SweepResult` holds the grid's
points and writes them as CSV rows, JSON (read back by `SweepResult.from_dict`) and a
text table. Nothing here simulates.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from estim.errors import InvalidInputError
from estim.evaluation.metrics import rmse
from estim.evaluation.stats import bootstrap_rmse_interval, wilson_interval

OUTCOMES = ("caught", "missed", "unreachable", "lost")


@dataclass(frozen=True)
class ThrowSummary:
    """What a sweep keeps of one throw (computed on the worker, so little travels back)."""

    outcome: str
    final_error_m: float  # the throw's final predicted crossing vs the true one [m]; NaN if none


@dataclass(frozen=True)
class SweepPoint:
    """One grid point: its parameter values and the statistics of its throws."""

    values: tuple[float, ...]
    n_throws: int
    outcomes: tuple[tuple[str, int], ...]    # (outcome, count) in `OUTCOMES` order
    catch_rate: float
    catch_rate_ci: tuple[float, float]       # 95 % Wilson
    n_predicted: int                         # throws with a final prediction (the RMSE's sample)
    crossing_rmse_m: float                   # NaN when n_predicted == 0
    crossing_rmse_ci_m: tuple[float, float]  # 95 % percentile bootstrap

    @property
    def n_caught(self) -> int:
        """Throws caught at this point."""
        return dict(self.outcomes)["caught"]


@dataclass(frozen=True)
class SweepResult:
    """A finished sweep; `points` in grid order (the last parameter varies fastest)."""

    scenario: str
    estimator: str
    seed: int
    mode: str
    n_throws: int
    parameters: tuple[str, ...]
    grids: tuple[tuple[float, ...], ...]
    points: tuple[SweepPoint, ...]

    def rows(self) -> list[dict[str, Any]]:
        """One dict per point: the CSV's rows (rates as fractions, RMSE in m)."""
        out = []
        for p in self.points:
            row: dict[str, Any] = dict(zip(self.parameters, p.values))
            row.update(n_throws=p.n_throws, caught=p.n_caught, catch_rate=p.catch_rate,
                       catch_rate_lo=p.catch_rate_ci[0], catch_rate_hi=p.catch_rate_ci[1],
                       n_predicted=p.n_predicted, crossing_rmse_m=p.crossing_rmse_m,
                       crossing_rmse_lo_m=p.crossing_rmse_ci_m[0], crossing_rmse_hi_m=p.crossing_rmse_ci_m[1])
            row.update({o: n for o, n in p.outcomes if o != "caught"})
            out.append(row)
        return out

    def csv_text(self) -> str:
        """`rows` as CSV text (floats written with `repr`, so they read back exactly)."""
        buf = io.StringIO()
        rows = self.rows()
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: repr(v) if isinstance(v, float) else v for k, v in row.items()})
        return buf.getvalue()

    def as_dict(self) -> dict[str, Any]:
        """The sweep as plain JSON values (``estim sweep --json``; `from_dict` reads it back)."""
        return {"scenario": self.scenario, "estimator": self.estimator, "seed": self.seed, "mode": self.mode,
                "n_throws": self.n_throws, "parameters": list(self.parameters),
                "grids": [list(g) for g in self.grids], "points": self.rows()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SweepResult:
        """The result `as_dict` wrote (e.g. ``estim sweep --json``), to re-plot it without re-running."""
        try:
            parameters = tuple(data["parameters"])
            points = []
            for row in data["points"]:
                outcomes = tuple((o, int(row["caught"] if o == "caught" else row[o])) for o in OUTCOMES)
                points.append(SweepPoint(
                    values=tuple(float(row[p]) for p in parameters), n_throws=int(row["n_throws"]), outcomes=outcomes,
                    catch_rate=float(row["catch_rate"]),
                    catch_rate_ci=(float(row["catch_rate_lo"]), float(row["catch_rate_hi"])),
                    n_predicted=int(row["n_predicted"]), crossing_rmse_m=float(row["crossing_rmse_m"]),
                    crossing_rmse_ci_m=(float(row["crossing_rmse_lo_m"]), float(row["crossing_rmse_hi_m"]))))
            return cls(scenario=str(data["scenario"]), estimator=str(data["estimator"]), seed=int(data["seed"]),
                       mode=str(data["mode"]), n_throws=int(data["n_throws"]), parameters=parameters,
                       grids=tuple(tuple(float(v) for v in g) for g in data["grids"]), points=tuple(points))
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidInputError(f"not a sweep's JSON: {type(exc).__name__}: {exc}") from None

    def table(self) -> str:
        """A text table: per point its values, the catch rate [%] and the crossing RMSE [mm], each with its interval."""
        head = " ".join(f"{p:>19s}" for p in self.parameters)
        lines = [(f"sweep of {self.scenario} with {self.estimator}, {self.n_throws} throws per point "
                  f"(seed {self.seed}, {self.mode})"),
                 f"{head} {'catch rate [95 % CI]':>26s} {'crossing RMSE [95 % CI]':>30s}"]
        for p in self.points:
            vals = " ".join(f"{v:19.4g}" for v in p.values)
            rate = f"{100 * p.catch_rate:5.1f} % [{100 * p.catch_rate_ci[0]:5.1f}, {100 * p.catch_rate_ci[1]:5.1f}]"
            rmse = (f"{1e3 * p.crossing_rmse_m:7.2f} mm [{1e3 * p.crossing_rmse_ci_m[0]:6.2f}, "
                    f"{1e3 * p.crossing_rmse_ci_m[1]:6.2f}]" if p.n_predicted else "-")
            lines.append(f"{vals} {rate:>26s} {rmse:>30s}")
        return "\n".join(lines)


def summarise_point(point_index: int, values: tuple[float, ...], summaries: Sequence[ThrowSummary],
                    seed: int) -> SweepPoint:
    """The statistics of one grid point from its throws (in throw order).

    The RMSE's bootstrap resamples come from a generator seeded by ``(seed, point_index)``,
    so every point's interval is reproducible on its own, wherever its throws ran.
    """
    if not summaries:
        raise InvalidInputError("a sweep point needs at least one throw")
    n = len(summaries)
    counts = tuple((o, sum(s.outcome == o for s in summaries)) for o in OUTCOMES)
    caught = dict(counts)["caught"]
    errors = np.array([s.final_error_m for s in summaries if math.isfinite(s.final_error_m)])
    if errors.size:
        crossing_rmse = rmse(errors)
        rng = np.random.default_rng(np.random.SeedSequence([seed, point_index]))
        ci = bootstrap_rmse_interval(errors, rng)
    else:
        crossing_rmse, ci = math.nan, (math.nan, math.nan)
    return SweepPoint(values=values, n_throws=n, outcomes=counts, catch_rate=caught / n,
                      catch_rate_ci=wilson_interval(caught, n), n_predicted=int(errors.size),
                      crossing_rmse_m=crossing_rmse, crossing_rmse_ci_m=ci)
