"""The closed loop: the thesis throw is caught, limits hold, and every failure has a clear outcome."""

from __future__ import annotations

import json

import numpy as np
import pytest
import rerun as rr

import estim
from sim.catch import run_catch
from sim.catch_recording import record_catch
from estim_cli import main
from sim.scenario import load_scenario, release_velocity


@pytest.fixture(scope="module")
def lund_result():
    return run_catch(load_scenario("lund2002"), keep_images=True)


def test_lund2002_throw_is_caught_with_rendered_frames(lund_result):
    r = lund_result
    assert r.caught and r.outcome == "caught", r.outcome
    assert r.closest_approach_m < 0.01
    assert r.estimator == "isam2"
    assert r.first_frame_within_radius is not None and r.first_frame_within_radius <= 6
    # the cameras saw every frame and the estimator predicted from frame 1 or 2 on
    assert all(np.isfinite(f.uv_px).all() for f in r.frames[:20])
    assert np.isfinite(r.frames[3].predicted_crossing).all()


def test_joint_limits_are_never_exceeded(lund_result):
    # pybullet's velocity clamp overshoots by ~1e-5 rad/s; anything real would be far larger
    assert lund_result.max_joint_limit_excess < 1e-3


def test_thesis_baseline_is_reported_on_the_same_frames(lund_result):
    th = [f.thesis_error_m for f in lund_result.frames[:20]]
    assert np.isnan(th[:5]).all() and np.isfinite(th[5:16]).all()


def test_unreachable_throw_is_reported():
    s = load_scenario("lund2002")
    # thrown far to the side: it crosses x = -3 m about 2.5 m to the robot's right
    v0 = release_velocity(8.0, np.deg2rad(30.0), np.deg2rad(50.0))
    r = run_catch(s, "isam2", mode="analytic", release=(np.array([0.0, 0.0, 1.0]), v0))
    assert r.outcome == "unreachable" and not r.caught
    assert any("ik" in f for f in r.flags)
    assert not r.frames[-1].reachable


def test_cameras_losing_the_ball_half_way_end_clearly():
    s = load_scenario("lund2002")
    r = run_catch(s, "isam2", mode="analytic", blind_after_frame=8)
    assert r.outcome in ("caught", "missed") and any("blind" in f for f in r.flags)
    assert not np.isfinite(r.frames[10].uv_px).any()
    lost = run_catch(s, "isam2", mode="analytic", blind_after_frame=1)
    assert lost.outcome == "lost" and not lost.caught


def test_recording_reads_back(lund_result, tmp_path):
    path = record_catch(tmp_path / "catch.rrd", load_scenario("lund2002"), lund_result)
    rows: dict[str, int] = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        rows[str(chunk.entity_path)] = rows.get(str(chunk.entity_path), 0) + chunk.num_rows
    n = len(lund_result.frames)
    # one row per frame, plus the static style of each entity
    assert rows["/world/robot/isam2/links"] == n + 1 and rows["/world/robot/isam2/capture_point"] == n + 1
    assert rows["/world/estimates/isam2/crossing"] == n + 1
    assert rows["/world/cam2/image"] >= 20 and rows["/world/cam3/image/detection"] == 20
    assert rows["/world/ball/true"] == 20 + 1


def test_cli_monte_carlo_json(tmp_path):
    out = tmp_path / "c.json"
    assert main(["catch", "--scenario", "tennis", "--throws", "3", "--estimator", "ukf_drag,thesis",
                 "--json", str(out), "--quiet"]) == 0
    data = json.loads(out.read_text())
    assert set(data["catch_rate"]) == {"ukf_drag", "thesis"}
    assert all(isinstance(t["caught"], bool) for t in data["throws"]["ukf_drag"])
    assert data["mode"] == "analytic"


def test_cli_bad_estimator(capsys):
    assert main(["catch", "--estimator", "crystal_ball"]) == 2
    assert "--estimator must be" in capsys.readouterr().err


def test_catch_builds_its_estimators_from_the_registry():
    from estim.ballistic import registry
    from sim.catch import best_estimator, catch_estimators

    assert catch_estimators() == registry.names()
    assert best_estimator(load_scenario("tennis")) == "ukf_drag"
    assert best_estimator(load_scenario("lund2002")) == "isam2"
    with pytest.raises(estim.InvalidInputError, match="estimator must be one of"):
        run_catch(load_scenario("lund2002"), "crystal_ball", mode="analytic")


def test_a_batch_method_catches_when_re_run_on_the_frames_so_far():
    r = run_catch(load_scenario("lund2002"), "lsq", mode="analytic")
    assert r.estimator == "lsq" and r.caught, r.outcome
    th = [f.thesis_error_m for f in r.frames[:20]]
    assert np.isnan(th[:5]).all() and np.isfinite(th[5:16]).all()
