"""`estim compare`: the table, the JSON and the recording of a small seeded comparison."""

from __future__ import annotations

import json

import numpy as np
import pytest
import rerun as rr

from estim_cli import main
from sim.compare import compare, default_estimators
from sim.scenario import load_scenario

# `estim compare lund2002`, sigma 0.5 px, analytic, 3 throws, seed 2, with the harness as it was in
# sim/compare.py before it moved into estim.evaluation (commit c3eed35): final RMSE, worst error
# from sample 6, bound [mm].
BEFORE_THE_MOVE = {
    "thesis": (2.539318565579542, 40.16075826349483, 1.7736330907009834),
    "gtsam": (1.2355994918288318, 8.555731211921383, 1.7736330907009834),
    "ukf": (1.2359766083547215, 8.55927908378421, 1.7736330907009834),
}


def _rows(path):
    rows: dict[str, int] = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        rows[str(chunk.entity_path)] = rows.get(str(chunk.entity_path), 0) + chunk.num_rows
    return rows


def test_drag_scenarios_add_drag_aware_estimators():
    """Tennis adds the estimators that estimate drag, and the smoother given the true constant."""
    names = [s.name for s in default_estimators(load_scenario("tennis"))]
    assert {"ukf_drag", "gtsam_drag", "gtsam_known_drag"} <= set(names)
    assert "ukf_drag" not in [s.name for s in default_estimators(load_scenario("lund2002"))]


def test_small_comparison_reports_every_estimator(tmp_path):
    s = load_scenario("lund2002").with_noise(sigma_px=0.5, mode="analytic")
    result = compare(s, n_throws=3, seed=2, estimators=["thesis", "gtsam", "ukf"], progress=False,
                     rrd=tmp_path / "c.rrd")
    r = {x.name: x for x in result.results}
    assert set(r) == {"thesis", "gtsam", "ukf"}
    for name, (final, max6, bound) in BEFORE_THE_MOVE.items():  # the estimators may improve a little
        assert r[name].final_rmse_mm == pytest.approx(final, rel=0.03)
        assert r[name].max_error_from_6_mm == pytest.approx(max6, rel=0.03)
        assert r[name].bound_rms_mm == pytest.approx(bound, rel=1e-6)
    # the thesis needs 6 samples; the others predict from the 2nd or 3rd frame on
    assert np.isnan(r["thesis"].per_frame_rms_mm[:5]).all() and np.isfinite(r["thesis"].per_frame_rms_mm[5:]).all()
    assert np.isfinite(r["gtsam"].per_frame_rms_mm[3:]).all()
    for x in r.values():
        assert 0 < x.final_rmse_mm < 20 and 0 < x.bound_rms_mm < 10 and x.cost_per_update_ms > 0
    # errors shrink as frames come in
    assert r["gtsam"].per_frame_rms_mm[-1] < r["gtsam"].per_frame_rms_mm[5]
    assert "gtsam" in result.table()
    rows = _rows(tmp_path / "c.rrd")
    for name in ("thesis", "gtsam", "ukf"):  # one row per frame + the entity's static style
        assert rows[f"/world/estimates/{name}/crossing"] == 20 + 1
        assert rows[f"/plots/crossing_error_mm/{name}"] == 20 + 1
    assert rows["/world/estimates/gtsam/ball/cov"] == 20 + 1


def test_cli_writes_json_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "c.json"
    args = ["compare", "tennis", "--throws", "1", "--seed", "3", "--quiet", "--json", str(out)]
    assert main(args) == 0
    data = json.loads(out.read_text())
    assert data["scenario"] == "tennis" and data["n_throws"] == 1
    assert {"gtsam", "ukf_drag", "thesis"} <= set(data["estimators"])
    assert len(data["estimators"]["gtsam"]["per_frame_rms_mm"]) == 20
    assert main(args) == 2 and "already exists" in capsys.readouterr().err


def test_cli_runs_the_estimators_it_is_given(tmp_path):
    out = tmp_path / "c.json"
    assert main(["compare", "tennis", "--throws", "1", "--quiet", "--estimators", "thesis,ukf_drag,gtsam_known_drag",
                 "--json", str(out)]) == 0
    assert list(json.loads(out.read_text())["estimators"]) == ["thesis", "ukf_drag", "gtsam_known_drag"]


@pytest.mark.parametrize("bad", [["--throws", "0"], ["--sigma-px", "-1"], ["--estimators", "crystal_ball"],
                                 ["--estimators", ""]])
def test_cli_bad_arguments(bad, capsys):
    assert main(["compare", "lund2002", "--quiet", *bad]) == 2
    assert "error" in capsys.readouterr().err
