"""estim.evaluation.sweep and estim.recording.sweep without the simulator: a point's statistics from
throw summaries, the result's JSON round trip, and its Rerun recording read back."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from estim.errors import InvalidInputError, OutputExistsError
from estim.evaluation.stats import wilson_interval
from estim.evaluation.sweep import OUTCOMES, SweepResult, ThrowSummary, summarise_point
from estim.recording import blueprint_views, entity_data_rows, write_sweep_recording


def _summaries(outcomes: str, errors_m: list[float]) -> list[ThrowSummary]:
    names = {"c": "caught", "m": "missed", "u": "unreachable", "l": "lost"}
    return [ThrowSummary(names[o], e) for o, e in zip(outcomes, errors_m, strict=True)]


def _result() -> SweepResult:
    grids = ((0.5, 1.0, 2.0), (0.0, 0.05))
    throws = [("ccm", [0.01, 0.02, 0.015]), ("ccl", [0.01, 0.03, math.nan]), ("cmm", [0.02, 0.05, 0.04]),
              ("cmu", [0.02, 0.06, 0.05]), ("mml", [0.09, 0.1, math.nan]), ("lll", [math.nan] * 3)]
    points = tuple(summarise_point(j, (grids[0][j // 2], grids[1][j % 2]), _summaries(*throws[j]), seed=7)
                   for j in range(6))
    return SweepResult(scenario="tennis", estimator="isam2", seed=7, mode="analytic", n_throws=3,
                       parameters=("sigma_px", "latency_s"), grids=grids, points=points)


def test_a_point_counts_outcomes_and_takes_the_rmse_of_the_finite_errors():
    p = summarise_point(1, (0.5, 0.05), _summaries("ccl", [0.01, 0.03, math.nan]), seed=7)
    assert dict(p.outcomes) == {"caught": 2, "missed": 0, "unreachable": 0, "lost": 1}
    assert tuple(o for o, _ in p.outcomes) == OUTCOMES and p.n_caught == 2
    assert p.catch_rate == pytest.approx(2 / 3) and p.catch_rate_ci == wilson_interval(2, 3)
    assert p.n_predicted == 2 and p.crossing_rmse_m == pytest.approx(math.sqrt((0.01**2 + 0.03**2) / 2))
    assert p.crossing_rmse_ci_m[0] <= p.crossing_rmse_m <= p.crossing_rmse_ci_m[1]
    # the interval is seeded by (seed, point index): the same point gives the same interval
    assert summarise_point(1, (0.5, 0.05), _summaries("ccl", [0.01, 0.03, math.nan]), seed=7) == p
    none = summarise_point(0, (1.0,), _summaries("ll", [math.nan, math.nan]), seed=0)
    assert none.n_predicted == 0 and math.isnan(none.crossing_rmse_m) and none.catch_rate == 0.0
    with pytest.raises(InvalidInputError, match="at least one throw"):
        summarise_point(0, (1.0,), [], seed=0)


def test_the_result_round_trips_through_json():
    r = _result()
    back = SweepResult.from_dict(json.loads(json.dumps(r.as_dict())))
    assert back.csv_text() == r.csv_text() and "catch rate" in r.table()
    assert len(r.rows()) == 6 and r.rows()[1]["latency_s"] == 0.05


def test_the_recording_holds_every_curve_the_table_and_the_figure(tmp_path):
    r = _result()
    path = write_sweep_recording(tmp_path / "sweep.rrd", r, png=_png())
    rows = entity_data_rows(path)
    for line in (r"latency_s\=0", r"latency_s\=0.05"):  # Rerun escapes "=" in a stored entity path
        assert rows[f"/sweep/catch_rate_pct/{line}"] == 3  # one per value of the first parameter
        assert rows[f"/sweep/catch_rate_pct/{line}/ci95"] == 3
    # points without a prediction have no RMSE row
    assert rows[r"/sweep/crossing_rmse_mm/latency_s\=0"] == 3
    assert rows[r"/sweep/crossing_rmse_mm/latency_s\=0.05"] == 2
    assert rows["/sweep/table"] == 1 and "/sweep/figure" in rows  # (an image blob is not counted as data)
    views = {v.name: v for v in blueprint_views(path)}
    assert views["catch rate [%] vs sigma_px_index"].origin.strip("/") == "sweep/catch_rate_pct"
    assert views["crossing RMSE [mm] vs sigma_px_index"].origin.strip("/") == "sweep/crossing_rmse_mm"
    assert views["figure (95 % intervals)"].origin.strip("/") == "sweep/figure"
    assert views["table"].origin.strip("/") == "sweep/table"
    with pytest.raises(OutputExistsError):
        write_sweep_recording(path, r)
    one = SweepResult("tennis", "isam2", 7, "analytic", 3, ("sigma_px",), (r.grids[0],), r.points[::2])
    rows = entity_data_rows(write_sweep_recording(tmp_path / "one.rrd", one))
    assert rows["/sweep/catch_rate_pct/all"] == 3 and "/sweep/figure" not in rows


def _png() -> bytes:
    import io

    import matplotlib.image

    buf = io.BytesIO()
    matplotlib.image.imsave(buf, np.zeros((4, 6, 3)), format="png")
    return buf.getvalue()
