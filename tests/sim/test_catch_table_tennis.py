"""The catch loop on the table-tennis scenario: the arm behind the hitting plane meets the
ball after its bounce; the recording; the refusal of an estimator without a bounce."""

from __future__ import annotations

import math

import numpy as np
import pytest
import rerun as rr

from estim.errors import InvalidInputError
from sim.catch import best_estimator, catch_estimators, run_catch
from sim.catch_recording import record_catch
from sim.catch_runs import run_catches
from sim.robot.kinematics import inverse_kinematics
from sim.robot.table_tennis import table_tennis_ready_pose, table_tennis_T_world_base
from sim.scenario import load_scenario

ESTIMATORS = ("isam2_drag_spin_bounce", "ukf_drag_spin_bounce")


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("table_tennis")


@pytest.fixture(scope="module")
def recorded(scenario):
    return run_catch(scenario, "ukf_drag_spin_bounce", seed=0, throw_index=0, mode="analytic", record_paths=True)


def test_defaults_on_a_table(scenario):
    assert best_estimator(scenario) == "ukf_drag_spin_bounce"
    assert set(ESTIMATORS) <= set(catch_estimators(scenario))
    assert all(n.endswith("_bounce") for n in catch_estimators(scenario))


def test_the_stand_reaches_the_hitting_plane_over_the_table_width():
    T = table_tennis_T_world_base(1.67)
    table_tennis_ready_pose(1.67)  # reachable, or it raises
    for x in (-0.7, 0.0, 0.7):
        for z in (0.8, 1.1, 1.5):
            ik = inverse_kinematics([x, 1.67, z], [0.0, -1.0, 0.0], T_world_base=T)
            assert ik.reachable, (x, z, ik.reason)


def test_a_stroke_is_caught_after_the_bounce(scenario, recorded):
    r = recorded
    assert r.caught and r.outcome == "caught", r.flags
    assert r.closest_approach_m <= r.capture_radius_m == pytest.approx(0.04)
    assert not any("table" in f for f in r.flags)  # the arm never touched the table
    assert r.max_joint_limit_excess <= 1e-6
    # the loop ends at the true crossing (after the bounce) plus a little, before the last camera frame
    assert math.isfinite(r.t_true_crossing_s) and r.frames[-1].t_s < scenario.n_frames * scenario.frame_period_s
    assert r.true_crossing[1] == pytest.approx(1.67)
    # the predicted path reaches the predicted crossing through a bounce on the table
    f = next(f for f in r.frames if f.bounce_world is not None and f.t_s < 0.2)
    assert f.bounce_world[2] == pytest.approx(0.78, abs=0.005)
    assert f.path_world[-1] == pytest.approx(f.predicted_crossing, abs=1e-6)


@pytest.mark.slow
def test_isam2_catches_the_same_stroke(scenario):
    r = run_catch(scenario, "isam2_drag_spin_bounce", seed=0, throw_index=1, mode="analytic")
    assert r.caught, (r.outcome, r.closest_approach_m, r.flags)


def test_recording_reads_back(scenario, recorded, tmp_path):
    path = record_catch(tmp_path / "catch.rrd", scenario, recorded)
    rows: dict[str, int] = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        rows[str(chunk.entity_path)] = rows.get(str(chunk.entity_path), 0) + chunk.num_rows
    name = "ukf_drag_spin_bounce"
    n = len(recorded.frames)
    with_path = sum(f.path_world is not None for f in recorded.frames)
    with_bounce = sum(f.bounce_world is not None for f in recorded.frames)
    assert rows["/world/table/top"] == 1 and rows["/world/table/net"] == 1
    assert rows[f"/world/robot/{name}/links"] == n + 1
    assert rows[f"/world/predicted/{name}/path"] == with_path > 0.8 * n
    assert rows[f"/world/predicted/{name}/tube"] == with_path
    # a bounce and its ellipse where the estimate has one, a clear where it has not
    assert rows[f"/world/predicted/{name}/bounce_3sigma"] == with_path and with_bounce > 0
    assert rows["/world/ball/true"] >= 1


def test_an_estimator_without_a_bounce_is_refused(scenario):
    with pytest.raises(InvalidInputError, match="bounce"):
        run_catch(scenario, "ukf_drag_spin", mode="analytic")
    with pytest.raises(InvalidInputError, match="bounce"):
        run_catches(scenario, ["isam2"], 1, progress=False)


def test_render_once_replays_the_same_detections(scenario):
    uv = np.full((200, 2, 2), np.nan)  # nothing seen: the loop runs, the estimator never starts
    r = run_catch(scenario, "ukf_drag_spin_bounce", mode="render", detections_px=uv)
    assert r.outcome == "lost" and not np.isfinite(r.frames[3].uv_px).any()
    with pytest.raises(InvalidInputError, match="render"):
        run_catch(scenario, "ukf_drag_spin_bounce", mode="analytic", detections_px=uv)
