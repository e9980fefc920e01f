"""`sim.catch_report`: the catch JSON (no wall times, a catch rate per estimator) and the summary line."""

from __future__ import annotations

import json

import pytest

from sim.catch_report import OUTCOMES, catch_report, monte_carlo_summary
from sim.catch_runs import run_catches
from sim.scenario import load_scenario


@pytest.fixture(scope="module")
def runs():
    return run_catches(load_scenario("lund2002"), ["isam2", "kf"], 2, seed=1, mode="analytic", progress=False)


def test_report_holds_every_throw_without_wall_times_and_the_catch_rates(runs):
    report = json.loads(json.dumps(catch_report("lund2002", 1, "analytic", runs)))  # JSON-ready
    assert {k: report[k] for k in ("scenario", "seed", "mode")} == {"scenario": "lund2002", "seed": 1,
                                                                     "mode": "analytic"}
    assert set(report["throws"]) == set(report["catch_rate"]) == {"isam2", "kf"}
    for name, results in runs.items():
        throws = report["throws"][name]
        assert [t["throw"] for t in throws] == [0, 1]
        assert all("wall_time_s" not in t and isinstance(t["caught"], bool) for t in throws)
        assert report["catch_rate"][name] == sum(r.caught for r in results) / len(results)


def test_summary_counts_every_outcome(runs):
    line = monte_carlo_summary("isam2", runs["isam2"])
    assert line.startswith("isam2      catch rate ")
    counts = {o: sum(r.outcome == o for r in runs["isam2"]) for o in OUTCOMES}
    assert str(counts) in line and sum(counts.values()) == 2
