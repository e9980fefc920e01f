"""`estim.flights` on any recorded flights: the bundled data written as a points file gives the
bundled numbers, and the data as another lab would record it (another frame, table height,
rate, uneven stamps) gives the same figures; bad shots are skipped and counted, bad files are
refused naming the file. Real data throughout (a slice of the table-tennis shots), seeded."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from estim.errors import DatasetError, InsufficientDataError, InvalidInputError
from estim.flights.batch_lm import batch_lm
from estim.flights.benchmark import (
    assign_folds,
    given_table,
    learn_priors,
    predict_all,
    prepare,
    run_benchmark,
    with_folds,
)
from estim.flights.events import CROSSING_Z_M, find_table, measured_events
from estim.flights.labs import as_other_lab, reframe, resample, yaw_matrix
from estim.flights.predictor import predict_crossing, window
from estim.flights.priors_file import SavedPriors, load_priors, save_priors
from estim.flights.whole_flight import fit_whole_flights, fit_whole_flights_or_skip
from estim.io.flights import RecordedFlights, load_recorded_flights, load_table_tennis, save_flights_points
from estim.tracks import PointTrack

PER_FOLD = 8
LAB = {"yaw_rad": np.deg2rad(115.0), "offset_m": (1.7, -3.2, 0.76), "clock_offset_s": -1300.0}


@pytest.fixture(scope="module")
def tt():
    return load_table_tennis()


@pytest.fixture(scope="module")
def shots(tt):
    """The first 8 evaluated shots of every fold that have a bounce (40 shots, the source's folds)."""
    out, seen = [], dict.fromkeys(range(5), 0)
    for s in tt.evaluated:
        if seen[s.cv_fold] < PER_FOLD and s.shot_id not in ("shot_0129", "shot_0143"):
            out.append(s)
            seen[s.cv_fold] += 1
    return out


def _two_folds(shots):
    """The shots with folds 0-4 folded onto 0, 1 (20 training shots per fold)."""
    return tuple(dataclasses.replace(s, cv_fold=s.cv_fold % 2) for s in shots)


def test_seeded_folds_are_the_sources_folds(tt):
    """5 folds, seed 0, on the 166 evaluated shots in file order: exactly the source's cv_fold."""
    folds = assign_folds(len(tt.evaluated), 5, 0)
    assert folds.tolist() == [s.cv_fold for s in tt.evaluated]
    assert np.bincount(assign_folds(7, 3, 5)).tolist() == [3, 2, 2]
    with pytest.raises(InsufficientDataError, match="folds"):
        assign_folds(3, 5)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_the_bundled_data_as_a_points_file_reads_back_exactly(tt, tmp_path, suffix):
    path = save_flights_points(tt, tmp_path / f"tt{suffix}")
    data = load_recorded_flights(path)
    assert [s.shot_id for s in data.shots] == [s.shot_id for s in tt.evaluated]
    for a, b in zip(tt.evaluated, data.shots, strict=True):
        assert np.array_equal(a.track.t_s, b.track.t_s) and np.array_equal(a.track.p_world, b.track.p_world)
    assert with_folds(data).shots[5].cv_fold == tt.evaluated[5].cv_fold
    with pytest.raises(DatasetError, match="exists"):
        save_flights_points(tt, path)


def test_evaluate_on_the_points_file_is_the_bundled_benchmark(shots):
    """The same shots as RecordedFlights (crossing z = 0.25 given) and as the bundled data: the same predictions."""
    tt_prep = prepare(load_table_tennis(), _two_folds(shots))
    rec = RecordedFlights(_two_folds(shots))
    rec_prep = prepare(rec, z_cross_m=CROSSING_Z_M)
    a = run_benchmark(tt_prep, n_frames=20, backend="lm")
    b = run_benchmark(rec_prep, n_frames=20, backend="lm")
    assert a.summary["n_scored"] == b.summary["n_scored"] > 30
    for x, y in zip(a.shots, b.shots, strict=True):
        assert x.status == y.status and x.cv_fold == y.cv_fold
        np.testing.assert_array_equal(x.prediction.p_world, y.prediction.p_world)
        np.testing.assert_array_equal(x.prediction.cov_p, y.prediction.cov_p)
    assert a.summary["error_mm"] == b.summary["error_mm"] and a.summary["coverage_95"] == b.summary["coverage_95"]
    assert b.summary["published"] == {} and a.summary["published"]


def test_another_frame_gives_the_same_predictions(shots):
    """Turned a quarter about z, moved (the table at z = 0.76 m) and on another clock: the same bounces,
    the same errors, the predicted crossings moved with the frame."""
    lab = {"yaw_rad": np.pi / 2, "offset_m": (1.7, -3.2, 0.76), "clock_offset_s": -1300.0}
    base = prepare(RecordedFlights(_two_folds(shots)), z_cross_m=0.25)
    moved = prepare(RecordedFlights(tuple(as_other_lab(_two_folds(shots), None, **lab))), z_cross_m=1.01)
    assert moved.table.point_m[2] == pytest.approx(base.table.point_m[2] + 0.76, abs=1e-9)
    assert [e.bounce_index for e in moved.events] == [e.bounce_index for e in base.events]
    a = run_benchmark(base, window_s=0.15, backend="lm")
    b = run_benchmark(moved, window_s=0.15, backend="lm")
    rot = yaw_matrix(np.pi / 2)
    for x, y in zip(a.shots, b.shots, strict=True):
        assert x.status == y.status
        if x.prediction.status == "ok":
            np.testing.assert_allclose(y.prediction.p_world, rot @ x.prediction.p_world + lab["offset_m"], atol=1e-5)
            assert y.prediction.t_s == pytest.approx(x.prediction.t_s - 1300.0, abs=1e-6)
    np.testing.assert_allclose(b.summary["error_mm"]["median"], a.summary["error_mm"]["median"], atol=1e-3)
    assert b.summary["coverage_95"] == a.summary["coverage_95"]


def test_any_yaw_finds_the_noise_axes(shots):
    """A yaw that is no quarter turn: the noise is learned along its own horizontal axes, so the
    learned noise levels are those of the data's frame (its axes 3 deg from the principal ones)."""
    base = prepare(RecordedFlights(_two_folds(shots)), z_cross_m=0.25)
    moved = prepare(RecordedFlights(tuple(as_other_lab(_two_folds(shots), None, **LAB))), z_cross_m=1.01)
    p0 = learn_priors(base, window_s=0.15)
    p1 = learn_priors(moved, window_s=0.15)
    assert p0.noise_yaw_rad == 0.0
    turn = np.rad2deg(p1.noise_yaw_rad) - 115.0
    assert abs((turn + 45.0) % 90.0 - 45.0) < 8.0                          # the principal axes, a quarter turn apart
    np.testing.assert_allclose(np.sort(p1.sigma_m[:10, :2], axis=1), np.sort(p0.sigma_m[:10, :2], axis=1), rtol=0.15)
    a = run_benchmark(base, window_s=0.15, backend="lm")
    b = run_benchmark(moved, window_s=0.15, backend="lm")
    assert b.summary["error_mm"]["median"] == pytest.approx(a.summary["error_mm"]["median"], rel=0.1)


def test_a_lower_uneven_rate_runs_and_scores(shots):
    """About 60 Hz by keeping measured frames only, gaps drawn at random, 5 % dropped, in the lab's frame:
    the table is found at its height, every shot is scored or counted."""
    lab = as_other_lab(_two_folds(shots), np.random.default_rng(7), rate_hz=60.0, **LAB)
    dt = np.concatenate([np.diff(s.track.t_s) for s in lab])
    assert 50.0 < 1.0 / dt.mean() < 65.0 and dt.std() > 0.003                  # uneven
    orig = {s.shot_id: s.track for s in shots}
    for s in lab[:5]:                                                           # real frames at their real times
        back = (s.track.p_world - LAB["offset_m"]) @ yaw_matrix(LAB["yaw_rad"])
        t = s.track.t_s - LAB["clock_offset_s"]
        idx = np.searchsorted(orig[s.shot_id].t_s, t)
        np.testing.assert_allclose(orig[s.shot_id].t_s[idx], t, atol=1e-9)
        np.testing.assert_allclose(orig[s.shot_id].p_world[idx], back, atol=1e-12)
    prep = prepare(RecordedFlights(tuple(lab)), z_cross_m=1.01)
    assert prep.table.point_m[2] == pytest.approx(0.79, abs=0.02)
    res = run_benchmark(prep, window_s=0.15, backend="lm")
    s = res.summary
    assert s["n_scored"] + s["n_no_predicted_crossing"] + sum(s["n_skipped"].values()) \
        + sum(v for k, v in s["statuses"].items() if k.startswith("no_") and k != "no_predicted_crossing") \
        == len(lab)
    assert s["n_scored"] >= 35 and s["error_mm"]["median"] < 150.0


def test_the_table_is_given_or_found(shots):
    lab = RecordedFlights(tuple(as_other_lab(shots, None, **LAB)))
    found = prepare(lab, z_cross_m=1.01)
    given = prepare(lab, table=given_table(0.76), z_cross_m=1.01)
    assert given.table_given and not found.table_given
    assert [e.bounce_index for e in given.events] == [e.bounce_index for e in found.events]
    # default crossing height: 0.25 m above the playing surface
    assert prepare(lab, table=given_table(0.76)).z_cross_m == pytest.approx(1.01)
    priors = learn_priors(given, n_frames=20)
    assert priors.table.point_m[2] == 0.76 and priors.table.normal.tolist() == [0.0, 0.0, 1.0]


def test_a_frame_whose_z_is_not_up_is_refused(shots):
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(0.5), -np.sin(0.5)], [0.0, np.sin(0.5), np.cos(0.5)]])
    tilted = [dataclasses.replace(s, track=PointTrack(s.track.t_s, s.track.p_world @ tilt.T)) for s in shots]
    with pytest.raises(InvalidInputError, match="tilted .* z as up"):
        find_table([s.track for s in tilted])
    upside_down = [PointTrack(s.track.t_s, s.track.p_world * [1.0, 1.0, -1.0]) for s in shots]
    with pytest.raises((InsufficientDataError, InvalidInputError), match="z"):
        find_table(upside_down)


def test_a_shot_that_starts_at_the_table_is_skipped_and_counted(shots):
    """A real shot cut to begin two frames before its bounce, and one whose first frames are a fall to
    the table: no whole-flight fit (counted), not predicted (counted), never a numpy error."""
    early = shots[0]
    ib = measured_events(early.track).bounce_index
    cut = PointTrack(early.track.t_s[ib - 2:], early.track.p_world[ib - 2:])
    fits, why = fit_whole_flights_or_skip([cut, shots[1].track])
    assert fits[0] is None and why == ["short_before_bounce", ""] and fits[1] is not None
    with pytest.raises(InsufficientDataError, match="before its first bounce"):
        fit_whole_flights([cut])
    with pytest.raises(InsufficientDataError, match="at least one track"):
        fit_whole_flights([])
    assert fit_whole_flights_or_skip([]) == ([], [])
    bad = list(_two_folds(shots))
    bad[0] = dataclasses.replace(bad[0], track=cut)
    prep = prepare(RecordedFlights(tuple(bad)), z_cross_m=0.25)
    assert prep.skipped[bad[0].shot_id] == "short_before_bounce"
    res = run_benchmark(prep, n_frames=20, backend="lm")
    assert res.shots[0].status == "bounce_in_window" and res.shots[0].prediction is None
    assert res.summary["n_skipped"]["bounce_in_window"] == 1
    assert res.summary["whole_flight_fits"]["skipped"] == {"short_before_bounce": 1}


def test_the_window_in_seconds(shots):
    tr = shots[0].track
    t, _ = window(tr, window_s=0.15)
    assert t[-1] - t[0] <= 0.15 + 1e-9 and tr.t_s[t.shape[0]] - t[0] > 0.15
    assert np.array_equal(window(tr)[0], window(tr, 20)[0])
    with pytest.raises(InvalidInputError, match="not both"):
        window(tr, 20, window_s=0.1)
    with pytest.raises(InsufficientDataError, match="need >= 4"):
        window(tr, window_s=0.02)
    with pytest.raises(InvalidInputError, match="window_s"):
        window(tr, window_s=-1.0)


def test_batch_lm_survives_a_singular_member():
    """One member whose normal equations are singular (a zero Jacobian) stops; the others solve."""
    def fun(x):
        r = np.stack([x[:, 0] - 1.0, 2.0 * (x[:, 1] - 3.0)], 1)
        jac = np.tile(np.diag([1.0, 2.0]), (x.shape[0], 1, 1))
        jac[1] = np.nan
        return r, jac
    out = batch_lm(fun, np.zeros((3, 2)))
    np.testing.assert_allclose(out.x[[0, 2]], [[1.0, 3.0], [1.0, 3.0]], atol=1e-8)
    np.testing.assert_array_equal(out.x[1], [0.0, 0.0])


def test_priors_file_round_trip_and_refusals(shots, tmp_path):
    prep = prepare(RecordedFlights(_two_folds(shots)), z_cross_m=0.25)
    priors = learn_priors(prep, window_s=0.15)
    path = save_priors(SavedPriors(priors, None, 0.15, 0.25, False, "slice"), tmp_path / "p.json")
    back = load_priors(path)
    assert back.window_s == 0.15 and back.n_frames is None and back.z_cross_m == 0.25 and back.source == "slice"
    np.testing.assert_array_equal(back.priors.sigma_m, priors.sigma_m)
    np.testing.assert_array_equal(back.priors.bounce.a_v, priors.bounce.a_v)
    tr = shots[3].track
    a = predict_crossing(tr, priors, window_s=0.15, backend="lm")
    b = predict_crossing(tr, back.priors, window_s=0.15, backend="lm")
    np.testing.assert_allclose(b.p_world, a.p_world, atol=1e-9)
    np.testing.assert_allclose(b.cov_p, a.cov_p, rtol=1e-6, atol=1e-15)
    res = predict_all(prepare(RecordedFlights(_two_folds(shots)), table=back.priors.table, z_cross_m=0.25),
                      back.priors, window_s=0.15, backend="lm")
    assert res.summary["n_scored"] > 30
    with pytest.raises(DatasetError, match="exists"):
        save_priors(back, path)
    doc = json.loads(path.read_text())

    def refused(mutate, match):
        d = json.loads(json.dumps(doc))
        mutate(d)
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps(d))
        with pytest.raises(DatasetError, match=match) as err:
            load_priors(bad)
        assert str(bad) in str(err.value)

    refused(lambda d: d.update(version=2), "version = 2; this estim reads priors files of version 1")
    refused(lambda d: d.update(format="estim.rig"), "format")
    refused(lambda d: d.pop("theta_cov"), "theta_cov is missing")
    refused(lambda d: d.update(extra=1), "unknown keys")
    refused(lambda d: d.update(theta_cov=[[1.0, 0.0], [0.0, 1.0]]), "theta_cov must be a 4 x 4")
    refused(lambda d: d["theta_cov"][0].__setitem__(0, -5.0), "theta_cov is not positive definite")
    refused(lambda d: d["bounce"].update(a_v="x"), "bounce.a_v")
    refused(lambda d: d.update(window={"n_frames": 2}), "window.n_frames")
    refused(lambda d: d["config"].update(spin="yes"), "config.spin must be true or false")
    (tmp_path / "cut.json").write_text(path.read_text()[:500])
    with pytest.raises(DatasetError, match="cut.json: not valid JSON"):
        load_priors(tmp_path / "cut.json")
    (tmp_path / "nan.json").write_text(path.read_text().replace('"cov_scale": ', '"cov_scale": NaN, "x": '))
    with pytest.raises(DatasetError, match="nan.json"):
        load_priors(tmp_path / "nan.json")
    with pytest.raises(DatasetError, match="no such file"):
        load_priors(tmp_path / "none.json")


def test_damaged_points_files_name_the_file_and_row(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("shot_id,t_s,x_m,y_m,z_m\na,0.0,0,0,0.3\na,0.008,0,x,0.3\n")
    with pytest.raises(DatasetError, match="bad.csv, line 3: y_m = 'x' is not a number"):
        load_recorded_flights(bad)
    bad.write_text("t_s,camera,u_px,v_px\n0.0,c,1,2\n")
    with pytest.raises(DatasetError, match="pixel detection file"):
        load_recorded_flights(bad)
    bad.write_text("shot_id,t_s,x_m,y_m,z_m\na,0,0,0,0.3\na,8,0,0.1,0.3\na,16,0,0.2,0.3\n")
    with pytest.raises(DatasetError, match="milliseconds"):
        load_recorded_flights(bad)
    (tmp_path / "damaged.parquet").write_bytes(b"PAR1 not really")
    with pytest.raises(DatasetError, match="damaged.parquet"):
        load_recorded_flights(tmp_path / "damaged.parquet")


def test_resample_keeps_real_frames_only(shots):
    tr = shots[0].track
    out = resample(tr, np.random.default_rng(0), rate_hz=60.0)
    assert set(out.t_s.tolist()) <= set(tr.t_s.tolist())
    assert reframe(tr, 0.0, (0.0, 0.0, 0.5)).p_world[0, 2] == pytest.approx(tr.p_world[0, 2] + 0.5)


@pytest.mark.slow
def test_other_labs_get_the_bundled_figures(tt):
    """Every evaluated shot, first 0.15 s: in another frame at 125 Hz the median is within 10 % of the
    bundled figure; at ~57 Hz with uneven stamps within 15 % (over 12 subsamples it lies 6 to 15 %
    above, because "within 0.15 s" ends 5 ms earlier on average: docs/flights.md); the 95 % region
    covers 90-98 % of the crossings on each."""
    def run(shots, z):  # the shots keep the source's folds
        prep = prepare(RecordedFlights(tuple(shots)), z_cross_m=z)
        return run_benchmark(prep, window_s=0.15, backend="lm").summary

    base = run(tt.evaluated, 0.25)
    frame = run(as_other_lab(tt.evaluated, None, **LAB), 1.01)
    slow = run(as_other_lab(tt.evaluated, np.random.default_rng(0), rate_hz=60.0, **LAB), 1.01)
    ref = base["error_mm"]["median"]
    assert 70.0 < ref < 75.0
    assert abs(frame["error_mm"]["median"] / ref - 1.0) < 0.10
    assert abs(slow["error_mm"]["median"] / ref - 1.0) < 0.15
    for s in (base, frame, slow):
        assert 0.90 <= s["coverage_95"] <= 0.98 and s["n_scored"] >= 150

