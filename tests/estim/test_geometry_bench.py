"""`estim bench geometry` on a small case: every row is there, our methods agree with
OpenCV's on the same inputs (accuracy only; the timings are the bench's to report)."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("cv2")

from estim.bench.geometry import run_geometry_bench  # noqa: E402


@pytest.fixture(scope="module")
def report():
    return run_geometry_bench(quick=True)


def _row(report, name):
    (row,) = [r for r in report.rows if r.name == name]
    return row


def test_every_row_is_measured(report):
    names = {r.name for r in report.rows}
    for want in ("project with distortion: estim", "project with distortion: cv2.projectPoints",
                 "undistort: estim (Newton)", "undistort: cv2.undistortPoints (default)",
                 "triangulate 'linear': estim", "triangulate 'optimal': estim", "triangulate 'dlt': estim",
                 "triangulate linear: cv2.triangulatePoints",
                 "triangulate optimal: cv2.correctMatches + triangulatePoints",
                 "triangulate 'optimal', 3 cameras: estim"):
        assert want in names
    assert all(r.value > 0 for r in report.rows)
    json.dumps(report.as_dict())


def test_accuracy_matches_opencv(report):
    linear = _row(report, "triangulate 'linear': estim RMSE").value
    cv_linear = _row(report, "triangulate linear: cv2.triangulatePoints RMSE").value
    assert linear == pytest.approx(cv_linear, rel=2e-3)             # the same estimator
    assert _row(report, "triangulate 'optimal': estim RMSE").value <= 1.001 * linear
    assert _row(report, "triangulate 'dlt': estim RMSE").value > 1.5 * linear   # the thesis's eq. 7.4
    # projections agree with cv2.projectPoints, undistortion reaches 1e-12 px
    assert float(_row(report, "project with distortion: cv2.projectPoints").note.split()[-2]) <= 1e-9
    err = float(_row(report, "undistort: estim (Newton)").note.split()[-2])
    assert err <= 1e-12
