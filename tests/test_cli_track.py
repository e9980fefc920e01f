"""``estim track``: a synthetic flight through a bounce, written as a rig and a detection file, estimated
through `estim_cli.main` (batch and causal, pixels and points), its JSON and recording read back, and
the user errors (one line ``estim: error: ...``, status 2, nothing written)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import estim
from estim.ballistic.models import BallisticModel
from estim.io import save_detections, save_rig
from estim.io.detections import PixelDetections, PointDetections
from estim_cli import main

TABLE_Z_M = 0.76
K = np.array([[900.0, 0.0, 640.0], [0.0, 900.0, 360.0], [0.0, 0.0, 1.0]])
CAMS = (estim.Camera.look_at(K, (2.0, 0.0, 2.0), (0.0, 0.0, 0.8), (1280, 720), name="a"),
        estim.Camera.look_at(K, (-2.0, 0.5, 2.2), (0.0, 0.3, 0.8), (1280, 720), name="b"))
X0 = np.array([0.05, -1.2, 1.0, 0.2, 4.0, 1.0])       # [p_world [m], v_world [m/s]]: bounces at t = 0.337 s
T_S = np.arange(0.0, 0.5, 1.0 / 100.0)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """The rig, pixel and point detection files of one flight, and its true states and bounce."""
    folder = tmp_path_factory.mktemp("track")
    model = BallisticModel(table=estim.Table.level(TABLE_Z_M))
    states = np.array([model.propagate_state(X0, t) for t in T_S])
    bounce = model.bounce_events(X0, T_S[-1])[0]
    rng = np.random.default_rng(0)
    rig = estim.Rig(list(CAMS))
    uv = np.stack([c.project(states[:, :3]) for c in CAMS], axis=1) + 0.5 * rng.standard_normal((T_S.size, 2, 2))
    uv[3, 1] = np.nan                                                      # a frame camera b missed
    save_rig(rig, folder / "rig.toml")
    save_detections(PixelDetections.from_track(rig, estim.PixelTrack(T_S, uv)), folder / "pixels.csv")
    points = states[:, :3] + 0.003 * rng.standard_normal((T_S.size, 3))
    save_detections(PointDetections({"": estim.PointTrack(T_S, points)}), folder / "points.csv")
    return folder, states, bounce


def _run(capsys, argv):
    status = main([str(a) for a in argv])
    out = capsys.readouterr()
    return status, out.out, out.err


def _position_errors_m(out, states):
    t_true = {round(t, 6): s for t, s in zip(T_S, states)}
    return np.array([np.linalg.norm(np.array(s["p_world"]) - t_true[round(s["t_s"], 6)][:3]) for s in out["states"]])


def test_batch_through_the_bounce_with_json_and_recording(flight, tmp_path, capsys):
    folder, states, bounce = flight
    status, printed, err = _run(capsys, ["track", "--rig", folder / "rig.toml", "--detections", folder / "pixels.csv",
                                         "--table", f"z={TABLE_Z_M}", "--plane", "y=1.0", "--json", tmp_path / "t.json",
                                         "--rrd", tmp_path / "t.rrd"])
    assert status == 0, err
    assert "gtsam_bounce (batch" in printed and "bounce t = 0.33" in printed
    out = json.loads((tmp_path / "t.json").read_text())
    assert {"states", "bounces", "crossing", "time_offsets_s", "time_offsets_sd_s", "estimator", "flags", "info",
            "rig", "n_frames"} <= set(out)
    assert out["estimator"] == "gtsam_bounce" and out["rig"] == ["a", "b"] and out["n_frames"] == T_S.size
    assert out["time_offsets_s"] == {"a": 0.0, "b": 0.0} and out["time_offsets_sd_s"] == {"a": 0.0, "b": 0.0}
    assert len(out["states"]) == T_S.size
    s = out["states"][0]
    assert set(s) == {"t_s", "p_world", "v_world", "cov"} and np.array(s["cov"]).shape == (6, 6)
    assert _position_errors_m(out, states).max() < 0.01
    seen = [b for b in out["bounces"] if not b["predicted"]]
    assert len(seen) == 1 and abs(seen[0]["t_s"] - bounce.t_rel_s) < 3e-3
    assert np.linalg.norm(np.array(seen[0]["p_world"]) - bounce.z_before[:3]) < 0.01
    assert np.array(seen[0]["cov_p"]).shape == (3, 3)
    c = out["crossing"]
    assert set(c) >= {"t_s", "p_world", "cov_p"} and c["p_world"][1] == pytest.approx(1.0, abs=1e-6)

    from estim.recording import entity_data_rows

    rows = entity_data_rows(tmp_path / "t.rrd")
    assert rows["/world/a/image/detection"] >= T_S.size - 1 and rows["/world/b/image/detections"] == 1
    assert rows["/world/estimate/path"] == 1 and rows["/world/estimate/bounces"] == 1
    assert rows["/world/estimate/ball"] == T_S.size and rows["/world/table"] == 1


def test_causal_estimator_reports_the_filtered_states(flight, tmp_path, capsys):
    folder, states, _ = flight
    status, printed, err = _run(capsys, ["track", "--rig", folder / "rig.toml", "--detections", folder / "pixels.csv",
                                         "--estimator", "ekf_bounce", "--table", f"z={TABLE_Z_M}", "--quiet",
                                         "--json", tmp_path / "c.json"])
    assert status == 0, err
    assert printed.strip() == f"wrote {tmp_path / 'c.json'}"
    out = json.loads((tmp_path / "c.json").read_text())
    assert out["estimator"] == "ekf_bounce" and out["causal"] is True
    assert 40 <= len(out["states"]) < T_S.size                 # none before the filter initialises
    assert _position_errors_m(out, states)[10:].max() < 0.01


def test_point_detections_need_no_rig(flight, tmp_path, capsys):
    folder, states, _ = flight
    status, _, err = _run(capsys, ["track", "--detections", folder / "points.csv", "--sigma-m", "0.003",
                                   "--table", f"z={TABLE_Z_M}", "--json", tmp_path / "p.json"])
    assert status == 0, err
    out = json.loads((tmp_path / "p.json").read_text())
    assert out["estimator"] == "gtsam_bounce" and out["rig"] == [] and out["time_offsets_s"] == {}
    assert _position_errors_m(out, states).max() < 0.01


def test_two_throws_in_one_file_and_max_gap(tmp_path, capsys):
    """Two throws 75 s apart in one point file: the batch refuses them, naming the gap and
    --max-gap-s; a causal estimator starts afresh and reports the second throw."""
    model = BallisticModel()
    x0 = np.array([0.0, -1.0, 1.0, 0.5, 3.0, 2.0])
    p = np.array([model.propagate_state(x0, t)[:3] for t in T_S[:30]])
    t = np.r_[T_S[:30], T_S[:30] + 75.0]
    rng = np.random.default_rng(3)
    save_detections(PointDetections({"": estim.PointTrack(t, np.concatenate([p, p]) + 0.003 * rng.standard_normal((60, 3)))}),
                    tmp_path / "two.csv")
    base = ["track", "--detections", tmp_path / "two.csv", "--sigma-m", "0.003"]
    status, _, err = _run(capsys, [*base, "--estimator", "gtsam"])
    assert status == 2 and "gap of 74.71 s" in err and "--max-gap-s" in err, err
    status, _, err = _run(capsys, [*base, "--estimator", "kf", "--json", tmp_path / "kf.json"])
    assert status == 0, err
    last = json.loads((tmp_path / "kf.json").read_text())["states"][-1]
    assert last["t_s"] == pytest.approx(75.0 + T_S[29]) and np.linalg.norm(np.array(last["p_world"]) - p[-1]) < 0.01
    status, _, err = _run(capsys, [*base, "--estimator", "gtsam", "--max-gap-s", "-1"])
    assert status == 2 and "--max-gap-s" in err, err


def test_cameras_off_by_a_fraction_of_a_frame_share_frames(flight, tmp_path, capsys):
    """Camera b's stamps 2 ms late (a fifth of a frame): the same frames, the stamps of camera a."""
    folder, _, _ = flight
    det = estim.io.load_detections(folder / "pixels.csv")
    a, b = det.cameras
    late = PixelDetections((a, type(b)(b.name, b.t_s + 0.002, b.uv_px)))
    save_detections(late, tmp_path / "late.csv")
    status, _, err = _run(capsys, ["track", "--rig", folder / "rig.toml", "--detections", tmp_path / "late.csv",
                                   "--estimator", "lsq", "--json", tmp_path / "l.json", "--quiet"])
    assert status == 0, err
    out = json.loads((tmp_path / "l.json").read_text())
    assert out["n_frames"] == T_S.size and out["estimator"] == "lsq"


@pytest.mark.parametrize("extra, message", [
    (["--estimator", "nope"], "estimator must be one of"),
    (["--estimator", "gtsam_bounce"], "--estimator gtsam_bounce tracks through a bounce: give the table, --table"),
    (["--time-offsets", "estimate", "--estimator", "lsq"], "--time-offsets estimate needs the estimator gtsam"),
    (["--time-offset-sd-s", "0.01"], "--time-offset-sd-s is the prior of estimated offsets"),
    (["--time-offsets", "estimate", "--time-offset-sd-s", "-1"], "--time-offset-sd-s must be > 0"),
    (["--table", "y=0.76"], "--table must be z=VALUE"),
    (["--table", "z=high"], "--table z= must be a number"),
    (["--plane", "w=1"], "--plane must be x=VALUE or y=VALUE or z=VALUE"),
    (["--sigma-px", "-1"], "--sigma-px must be > 0"),
    (["--sigma-m", "0.01"], "--sigma-m and --shot are for 3-D point detections"),
    (["--estimator", "kf", "--table", "z=0.76"], "kf"),
])
def test_bad_arguments_are_one_line_errors(flight, tmp_path, capsys, extra, message):
    folder, _, _ = flight
    status, _, err = _run(capsys, ["track", "--rig", folder / "rig.toml", "--detections", folder / "pixels.csv",
                                   "--json", tmp_path / "x.json", *extra])
    assert status == 2 and err.startswith("estim: error: ") and message in err and err.count("\n") == 1, err
    assert not (tmp_path / "x.json").exists()


def test_missing_files_and_existing_outputs(flight, tmp_path, capsys):
    folder, _, _ = flight
    status, _, err = _run(capsys, ["track", "--rig", folder / "rig.toml", "--detections", tmp_path / "none.csv"])
    assert status == 2 and "none.csv" in err
    status, _, err = _run(capsys, ["track", "--detections", folder / "pixels.csv"])
    assert status == 2 and "give the cameras' calibration, --rig FILE" in err
    (tmp_path / "old.json").write_text("precious")
    status, _, err = _run(capsys, ["track", "--rig", folder / "rig.toml", "--detections", folder / "pixels.csv",
                                   "--json", tmp_path / "old.json"])
    assert status == 2 and "already exists; add --force" in err
    assert (tmp_path / "old.json").read_text() == "precious"


OFFSET_B_S = 0.012      # camera b's clock: its stamps + 12 ms are the reference clock's
LAG_B_S = 0.004         # camera b exposes 4 ms after camera a


@pytest.fixture(scope="module")
def unsynced(tmp_path_factory):
    """The flight through the bounce seen by cameras without a shared clock: camera b exposes
    `LAG_B_S` after a, and stamps on a clock `OFFSET_B_S` behind."""
    folder = tmp_path_factory.mktemp("unsynced")
    model = BallisticModel(table=estim.Table.level(TABLE_Z_M))
    rng = np.random.default_rng(3)
    cams = []
    for c, (cam, lag) in enumerate(zip(CAMS, (0.0, LAG_B_S))):
        t_true = T_S + lag
        p = np.array([model.propagate_state(X0, t)[:3] for t in t_true])
        uv = cam.project(p) + 0.5 * rng.standard_normal((t_true.size, 2))
        stamps = t_true - (OFFSET_B_S if c == 1 else 0.0)
        cams.append(estim.io.detections.CameraDetections(cam.name, stamps, uv))
    save_rig(estim.Rig(list(CAMS)), folder / "rig.toml")
    save_detections(PixelDetections(tuple(cams)), folder / "unsynced.csv")
    return folder, model


@pytest.mark.parametrize("estimator", ["gtsam_bounce", "isam2_bounce"])
def test_clock_offset_is_estimated_through_the_bounce(unsynced, tmp_path, capsys, estimator):
    folder, model = unsynced
    status, _, err = _run(capsys, ["track", "--rig", folder / "rig.toml", "--detections",
                                         folder / "unsynced.csv", "--table", f"z={TABLE_Z_M}", "--estimator",
                                         estimator, "--time-offsets", "estimate", "--json", tmp_path / "o.json",
                                         "--rrd", tmp_path / "o.rrd"])
    assert status == 0, err
    out = json.loads((tmp_path / "o.json").read_text())
    d, sd = out["time_offsets_s"], out["time_offsets_sd_s"]
    assert d["a"] == 0.0 and sd["a"] == 0.0
    assert 0.0 < sd["b"] < 0.001 and abs(d["b"] - OFFSET_B_S) < 4.0 * sd["b"], (d, sd)
    # the states are on the reference clock: each within 4 sigma of the truth there
    for s in out["states"][-20:]:
        truth = model.propagate_state(X0, s["t_s"])[:3]
        e = np.array(s["p_world"]) - truth
        assert e @ np.linalg.solve(np.array(s["cov"])[:3, :3], e) < 25.0, (s["t_s"], e)
    assert (tmp_path / "o.rrd").stat().st_size > 0


def test_ignoring_the_clock_offset_is_worse(unsynced, tmp_path, capsys):
    """The same detections with the stamps as they are (one clock): camera b's rays miss camera a's by
    8 ms of flight (3 cm, 12 px), so no frames agree on a trajectory: a clear error, not a wrong track."""
    folder, _ = unsynced
    status, _, err = _run(capsys, ["track", "--rig", folder / "rig.toml", "--detections", folder / "unsynced.csv",
                                   "--table", f"z={TABLE_Z_M}", "--json", tmp_path / "z.json", "--quiet"])
    assert status == 2 and "that agree on a trajectory" in err, err


def test_robust_removes_gross_outliers(flight, tmp_path, capsys):
    """Four detections 40-80 px off: without a kernel the batch flags them and is pulled off;
    --robust huber removes them (the causal filters gate each frame and refuse the option)."""
    folder, states, _ = flight
    rig = estim.Rig(list(CAMS))
    uv = np.stack([c.project(states[:, :3]) for c in CAMS], axis=1) + 0.5 * np.random.default_rng(1).standard_normal(
        (T_S.size, 2, 2))
    for k, off in ((5, 60.0), (17, -45.0), (29, 80.0), (41, 40.0)):
        uv[k, k % 2] += off
    save_detections(PixelDetections.from_track(rig, estim.PixelTrack(T_S, uv)), tmp_path / "outliers.csv")
    base = ["track", "--rig", folder / "rig.toml", "--detections", tmp_path / "outliers.csv", "--table",
            f"z={TABLE_Z_M}", "--quiet"]
    status, _, err = _run(capsys, [*base, "--json", tmp_path / "plain.json"])
    assert status == 0, err
    plain = json.loads((tmp_path / "plain.json").read_text())
    assert "outliers" in plain["flags"]
    status, _, err = _run(capsys, [*base, "--robust", "huber", "--json", tmp_path / "robust.json"])
    assert status == 0, err
    robust = json.loads((tmp_path / "robust.json").read_text())
    assert "outliers" not in robust["flags"] and robust["info"]["outliers_rejected"] >= 4
    assert _position_errors_m(robust, states).max() < 0.01 < _position_errors_m(plain, states).max()
    status, _, err = _run(capsys, [*base, "--robust", "huber", "--estimator", "ukf_bounce"])
    assert status == 2 and "robust" in err and err.count("\n") == 1, err
