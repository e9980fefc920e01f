"""``estim flights evaluate / learn / predict`` on a points file: outputs, refusals, the conventions of
the other long commands (--json, --rrd, --force, --quiet, --seed). A slice of the real table-tennis
shots, written in the points format; --folds 2 and the vectorised LM backend keep it fast."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estim.flights.labs import as_other_lab
from estim.io.flights import load_table_tennis, save_flights_points
from estim.recording.readback import entity_data_rows
from estim_cli import main

SHOTS = 40
LAB = {"yaw_rad": np.deg2rad(115.0), "offset_m": (1.7, -3.2, 0.76)}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The first 40 evaluated shots with a bounce, as they are (CSV) and in another lab's frame at about
    60 Hz with uneven stamps (Parquet)."""
    tt = load_table_tennis()
    shots = [s for s in tt.evaluated if s.shot_id not in ("shot_0129", "shot_0143")][:SHOTS]
    root = tmp_path_factory.mktemp("flights")
    plain = save_flights_points(shots, root / "tt.csv")
    lab = save_flights_points(as_other_lab(shots, np.random.default_rng(0), rate_hz=60.0, **LAB), root / "lab.parquet")
    return plain, lab


def _run(args, capsys):
    status = main([str(a) for a in args])
    out = capsys.readouterr()
    return status, out.out, out.err


def test_evaluate_writes_the_table_tennis_schema_and_a_recording(files, tmp_path, capsys):
    _, lab = files
    out, rrd = tmp_path / "ev.json", tmp_path / "ev.rrd"
    status, text, err = _run(["flights", "evaluate", lab, "--z-cross-m", "1.01", "--window-s", "0.15", "--folds", "2",
                              "--backend", "lm", "--json", out, "--rrd", rrd, "--quiet"], capsys)
    assert status == 0, err
    assert "lab.parquet: 2-fold CV, first 0.15 s" in text and "found from the bounces" in text
    assert "folds" not in err                                                  # --quiet: no progress bar
    doc = json.loads(out.read_text())
    assert set(doc) == {"shots", "summary"} and len(doc["shots"]) == SHOTS
    s = doc["summary"]
    assert s["error_mm"]["median"] < 150.0 and 0.8 <= s["coverage_95"] <= 1.0
    assert s["z_cross_m"] == 1.01 and s["window_s"] == 0.15 and s["n_folds"] == 2 and s["fold_seed"] == 0
    assert abs(s["table"]["point_m"][2] - 0.79) < 0.02 and s["table"]["tilt_deg"] < 5.0
    for shot in doc["shots"]:
        assert {"shot_id", "cv_fold", "status", "pred_crossing_mm", "pred_crossing_t_s", "cov_crossing_mm2"} <= set(shot)
        assert shot["cv_fold"] in (0, 1)
        if shot["pred_crossing_mm"] is not None:
            assert shot["pred_crossing_mm"][2] == pytest.approx(1010.0, abs=1e-6)
            assert np.array(shot["cov_crossing_mm2"]).shape == (3, 3)
    rows = entity_data_rows(rrd)
    assert rows["/world/table"] == 1 and rows["/world/measured"] == SHOTS


def test_seed_splits_the_folds_and_progress_shows_without_quiet(files, tmp_path, capsys):
    plain, _ = files
    outs = []
    for seed in (0, 1):
        out = tmp_path / f"s{seed}.json"
        status, _, err = _run(["flights", "evaluate", plain, "--folds", "2", "--seed", seed, "--backend", "lm",
                               "--json", out], capsys)
        assert status == 0 and "folds" in err                                  # the progress bar
        outs.append(json.loads(out.read_text()))
    assert [s["cv_fold"] for s in outs[0]["shots"]] != [s["cv_fold"] for s in outs[1]["shots"]]
    assert outs[0]["summary"]["z_cross_m"] == pytest.approx(outs[0]["summary"]["table"]["point_m"][2] + 0.25)


def test_outputs_are_refused_before_the_run_and_replaced_with_force(files, tmp_path, capsys):
    plain, _ = files
    out = tmp_path / "ev.json"
    out.write_text("{}")
    status, _, err = _run(["flights", "evaluate", plain, "--folds", "2", "--backend", "lm", "--json", out], capsys)
    assert status == 2 and "already exists" in err and out.read_text() == "{}"
    status, _, _ = _run(["flights", "evaluate", plain, "--folds", "2", "--backend", "lm", "--frames", "16", "--json",
                         out, "--force", "--quiet"], capsys)
    assert status == 0 and json.loads(out.read_text())["summary"]["n_frames"] == 16


def test_learn_then_predict(files, tmp_path, capsys):
    plain, lab = files
    priors = tmp_path / "lab.priors.json"
    status, text, err = _run(["flights", "learn", lab, "--out", priors, "--window-s", "0.15", "--z-cross-m", "1.01"],
                             capsys)
    assert status == 0, err
    assert f"wrote {priors}" in text and json.loads(priors.read_text())["version"] == 1
    status, _, err = _run(["flights", "learn", lab, "--out", priors], capsys)
    assert status == 2 and "already exists" in err
    out = tmp_path / "pred.json"
    status, text, err = _run(["flights", "predict", "--priors", priors, lab, "--backend", "lm", "--json", out], capsys)
    assert status == 0, err
    assert "predicted with given priors, first 0.15 s" in text
    doc = json.loads(out.read_text())
    assert len(doc["shots"]) == SHOTS and doc["summary"]["n_scored"] > 30
    assert all(s["cv_fold"] is None for s in doc["shots"])
    # damaged and foreign priors files: one line naming the file
    cut = tmp_path / "cut.json"
    cut.write_text(priors.read_text()[:300])
    status, _, err = _run(["flights", "predict", "--priors", cut, lab], capsys)
    assert status == 2 and f"{cut}: not valid JSON" in err
    status, _, err = _run(["flights", "predict", "--priors", plain, lab], capsys)
    assert status == 2 and str(plain) in err


@pytest.mark.parametrize("args, match", [
    (["--table", "x=1"], "--table must be auto or z=Z"),
    (["--table", "z=abc"], "--table z= must be a number"),
    (["--window-s", "0"], "--window-s"),
    (["--window-s", "5"], "at most 2 s"),
    (["--frames", "3"], "--frames"),
    (["--folds", "1"], "--folds"),
    (["--frames", "20", "--window-s", "0.1"], "not allowed with argument"),
])
def test_bad_arguments_are_refused(files, capsys, args, match):
    plain, _ = files
    try:
        status = main(["flights", "evaluate", str(plain), *args])
    except SystemExit as exc:  # argparse's own errors
        status = exc.code
    assert status == 2 and match in capsys.readouterr().err


def test_a_damaged_points_file_is_refused_naming_the_line(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("shot_id,t_s,x_m,y_m,z_m\na,0.0,0,0,0.3\na,0.0,0,0.1,0.3\n")
    status, _, err = _run(["flights", "evaluate", bad], capsys)
    assert status == 2 and f"{bad}, line 3: t_s = 0.0 repeats" in err
    status, _, err = _run(["flights", "evaluate", tmp_path / "missing.csv"], capsys)
    assert status == 2 and "no such file" in err


def test_a_file_with_too_few_bounces_is_refused(files, tmp_path, capsys):
    """z down (a frame whose z is not up): no table is found, one line says so."""
    from estim.io.flights import load_recorded_flights

    plain, _ = files
    data = load_recorded_flights(plain)
    flipped = tmp_path / "flipped.csv"
    from estim.io.detection_writer import save_detections
    from estim.io.detections import PointDetections
    from estim.tracks import PointTrack

    save_detections(PointDetections({s.shot_id: PointTrack(s.track.t_s, s.track.p_world * [1, 1, -1])
                                     for s in data.shots}), flipped)
    status, _, err = _run(["flights", "evaluate", flipped, "--folds", "2", "--backend", "lm"], capsys)
    assert status == 2 and "z up" in err


@pytest.mark.slow
def test_evaluate_on_the_bundled_data_written_as_points_is_table_tennis(tmp_path, capsys):
    """The 166 evaluated shots as a points file, 5 folds, seed 0, z = 0.25 m: the table-tennis numbers, shot by shot."""
    pts = save_flights_points(load_table_tennis(), tmp_path / "tt.csv")
    a, b = tmp_path / "tt.json", tmp_path / "ev.json"
    assert main(["flights", "table-tennis", "--backend", "lm", "--json", str(a), "--quiet"]) == 0
    assert main(["flights", "evaluate", str(pts), "--z-cross-m", "0.25", "--backend", "lm", "--json", str(b),
                 "--quiet"]) == 0
    capsys.readouterr()
    ta, tb = json.loads(a.read_text()), json.loads(b.read_text())
    keys = ("shot_id", "cv_fold", "status", "pred_crossing_mm", "pred_crossing_t_s", "cov_crossing_mm2", "error_mm")
    assert [[s[k] for k in keys] for s in ta["shots"]] == [[s[k] for k in keys] for s in tb["shots"]]
    assert ta["summary"]["error_mm"] == tb["summary"]["error_mm"]
    assert ta["summary"]["coverage_95"] == tb["summary"]["coverage_95"]
    assert 61.0 < ta["summary"]["error_mm"]["median"] < 62.0                 # 61.5 mm, 94.9 %
