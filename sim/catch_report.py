"""What `estim catch` reports of a run of catches: the JSON report and the Monte-Carlo summary line.

The report holds, per estimator, each throw's `CatchResult.as_dict` without its wall
time (a measurement, not a result: the JSON is the same for any ``--workers``) and the
catch rate, the fraction of throws caught (also for one throw).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sim.catch import CatchResult

__all__ = ["OUTCOMES", "catch_report", "monte_carlo_summary"]

OUTCOMES = ("caught", "missed", "unreachable", "lost")


def catch_report(scenario_name: str, seed: int, mode: str,
                 runs: Mapping[str, Sequence[CatchResult]]) -> dict[str, Any]:
    """The JSON report of `runs` (estimator name -> its results in throw order, `run_catches`).

    Returns
    -------
    dict
        ``{"scenario", "seed", "mode", "throws": {name: [throw dict, ...]}, "catch_rate": {name: float}}``;
        a throw dict is `CatchResult.as_dict` less ``wall_time_s``.
    """
    report: dict[str, Any] = {"scenario": scenario_name, "seed": seed, "mode": mode, "throws": {}, "catch_rate": {}}
    for name, results in runs.items():
        report["throws"][name] = [{k: v for k, v in r.as_dict().items() if k != "wall_time_s"} for r in results]
        report["catch_rate"][name] = float(np.mean([r.caught for r in results]))
    return report


def monte_carlo_summary(name: str, results: Sequence[CatchResult]) -> str:
    """One line for estimator `name` over several throws: catch rate, outcome counts, the median
    first frame whose predicted crossing is inside the capture radius, and wall time per flight time."""
    caught = [r.caught for r in results]
    firsts = [r.first_frame_within_radius for r in results if r.first_frame_within_radius is not None]
    ratio = np.mean([r.wall_time_s / r.flight_time_s for r in results])
    outcomes = {o: sum(r.outcome == o for r in results) for o in OUTCOMES}
    return (f"{name:10s} catch rate {100 * np.mean(caught):5.1f} % ({outcomes}); median first frame with "
            f"the prediction inside the capture radius {np.median(firsts) if firsts else float('nan'):.0f}; "
            f"wall time {ratio:.2f} x flight")
