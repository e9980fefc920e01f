"""The benchmark on a slice of the data: the JSON schema, the summary, the recording, the CLI guards."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estim.evaluation.stats import paired_bootstrap
from estim.flights.benchmark import format_report, run_benchmark, to_json
from estim.recording.flights import write_flights_recording
from estim.recording.readback import entity_data_rows
from estim_cli import main

FOLDS = (0, 1)


@pytest.fixture(scope="module")
def result(tt_prep):
    return run_benchmark(tt_prep, n_frames=20, backend="lm", folds=FOLDS)


def test_json_schema(result, tt_prep):
    doc = json.loads(json.dumps(to_json(result)))
    assert set(doc) == {"shots", "summary"}
    test_ids = {s.shot_id for s in tt_prep.shots if s.cv_fold in FOLDS}
    assert {s["shot_id"] for s in doc["shots"]} == test_ids
    for s in doc["shots"]:
        assert {"shot_id", "cv_fold", "status", "pred_crossing_mm", "pred_crossing_t_s", "cov_crossing_mm2"} <= set(s)
        assert s["cv_fold"] in FOLDS
        assert s["status"] in ("ok", "no_z_e_crossing_after_bounce", "no_bounce", "no_predicted_crossing")
        if s["pred_crossing_mm"] is None:
            assert s["cov_crossing_mm2"] is None and s["pred_crossing_t_s"] is None
            continue
        x, y, z = s["pred_crossing_mm"]
        assert z == pytest.approx(250.0, abs=1e-6) and abs(x) < 1500 and abs(y) < 2500  # table frame, mm
        cov = np.array(s["cov_crossing_mm2"])
        assert cov.shape == (3, 3) and np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov[:2, :2]) > 0)
        t_meas = tt_prep.events[[r.shot_id for r in tt_prep.shots].index(s["shot_id"])].crossing_t_s
        if np.isfinite(t_meas):
            assert abs(s["pred_crossing_t_s"] - t_meas) < 0.1  # the data's clock, seconds
    summ = doc["summary"]
    for key in ("error_mm", "t_error_ms", "bounce_error_mm", "coverage_95", "latency_ms", "published",
                "error_definition", "error_at_measured_t_mm"):
        assert key in summ
    assert set(summ["published"]) == {"Physics-only", "Hybrid-GP", "End-to-End GP"}
    assert summ["published"]["Hybrid-GP"]["paired"]["n_paired_shots"] == summ["n_scored"]


def test_summary_scores_what_it_says(result):
    errs = [r.error_mm for r in result.shots if np.isfinite(r.error_mm)]
    assert result.summary["error_mm"]["median"] == pytest.approx(np.median(errs))
    assert result.summary["error_mm"]["median"] < 200.0
    assert "Hybrid-GP" in format_report(result)


def test_paired_bootstrap():
    rng = np.random.default_rng(0)
    a = rng.normal(10.0, 1.0, 200)
    med, lo, hi = paired_bootstrap(a, np.zeros(200), rng)
    assert lo < med < hi and lo > 9.0 and hi < 11.0
    med, lo, hi = paired_bootstrap(a, a, rng)
    assert med == lo == hi == 0.0


def test_recording_reads_back(result, tt_data, tmp_path):
    ids = [r.shot_id for r in result.shots[:3]]
    path = write_flights_recording(tmp_path / "tt.rrd", tt_data, result, shot_ids=ids)
    rows = entity_data_rows(path)
    assert rows["/world/measured"] == 3 and rows["/world/window"] == 3
    assert rows["/world/predicted/path"] == 3 and rows["/world/predicted/tube"] == 3
    assert rows["/world/table"] == 1
    with pytest.raises(Exception, match="exists"):
        write_flights_recording(path, tt_data, result, shot_ids=ids)


def test_cli_refuses_to_overwrite_before_running(tmp_path, capsys):
    out = tmp_path / "tt.json"
    out.write_text("{}")
    assert main(["flights", "table-tennis", "--json", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err and out.read_text() == "{}"
    assert main(["flights", "table-tennis", "--frames", "2"]) == 2
    assert "--frames" in capsys.readouterr().err
