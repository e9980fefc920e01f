"""Uneven frame times in the table-tennis world (`sim.table_tennis.uneven_stamps`): the frames
are the world's own at their times, the order is kept, and the comparison runs on them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estim.errors import InvalidInputError
from sim.generate import iter_throws
from sim.scenario import load_scenario
from sim.table_tennis.compare import compare_table_tennis
from sim.table_tennis.uneven_stamps import (MAX_JITTER, at_frames, dense_scenario, iter_uneven_throws, substeps_of,
                                            uneven_frames)

SIDE = "table_tennis_1cam_25hz_side"


@pytest.mark.parametrize("jitter", [0.0, 0.25, MAX_JITTER])
def test_the_frames_keep_their_order_and_stay_within_the_jitter(jitter):
    m, n = 40, 28
    idx = uneven_frames(n, m, jitter, np.random.default_rng(3))
    assert np.all(np.diff(idx) > 0)                        # in time order, none twice
    nominal = np.arange(n) * m
    assert len(idx) == n and np.all(np.abs(idx - nominal) <= jitter * m + 0.5)
    if jitter == 0.0:
        np.testing.assert_array_equal(idx, nominal)


def test_the_dense_flight_is_the_scenarios_own_at_every_frame():
    """At no jitter the frames are the scenario's frames: the same physics steps, the same truth."""
    s = load_scenario(SIDE)
    own = next(iter_throws(s, 4, 1, "analytic"))
    dense = next(iter_throws(dense_scenario(s), 4, 1, "analytic"))
    m = substeps_of(s)
    assert m == 40 and dense_scenario(s).n_frames == 27 * 40 + 1
    np.testing.assert_allclose(dense.t_s[::m], own.t_s, atol=1e-12)
    np.testing.assert_allclose(dense.p_world_true[::m], own.p_world_true, atol=1e-9)
    assert dense.t_bounce_s == pytest.approx(own.t_bounce_s, abs=1e-12)
    np.testing.assert_allclose(dense.p_plane_world, own.p_plane_world, atol=1e-9)


def test_uneven_throws_are_the_same_flights_at_other_times():
    s = load_scenario(SIDE)
    own = list(iter_throws(s, 2, 2, "analytic"))
    uneven = list(iter_uneven_throws(s, 2, 2, 0.3))
    for a, b in zip(own, uneven):
        np.testing.assert_allclose(b.p0_world, a.p0_world)
        np.testing.assert_allclose(b.spin_radps, a.spin_radps)
        assert b.t_bounce_s == pytest.approx(a.t_bounce_s, abs=1e-12)
        gaps = np.diff(b.t_s)
        assert gaps.min() >= 0.04 * (1 - 2 * 0.3) - 1e-9 and gaps.max() <= 0.04 * (1 + 2 * 0.3) + 1e-9
        assert gaps.std() > 3e-3                            # uneven: not the 40 ms clock
        assert b.uv_px.shape == (len(b.t_s), 1, 2) and b.p_world_true.shape == (len(b.t_s), 3)
    alone = next(iter_uneven_throws(s, 2, 2, 0.3, throw_indices=[1]))    # a subset: the same throw, the same stamps
    np.testing.assert_array_equal(alone.t_s, uneven[1].t_s)
    np.testing.assert_array_equal(alone.uv_px, uneven[1].uv_px)


def _compare_two_flights(tmp_path, flag: str, value: str) -> tuple[dict, dict]:
    """`estim compare` of two side-view flights with `flag value`: the JSON, and its batch's row."""
    from estim_cli import main

    out = tmp_path / "c.json"
    assert main(["compare", SIDE, "--throws", "2", "--analytic", flag, value, "--estimators",
                 "gtsam_drag_spin_bounce", "--quiet", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    return d, d["estimators"]["gtsam_drag_spin_bounce"]


def test_the_comparison_runs_on_uneven_frames(tmp_path):
    d, row = _compare_two_flights(tmp_path, "--stamp-jitter", "0.3")
    assert d["stamp_jitter"] == 0.3
    assert row["n_failed"] == 0 and row["mean_3d_mm"] < 300.0


@pytest.mark.parametrize("kwargs, match", [
    ({"stamp_jitter": 0.5}, "must be <= 0.45"),
    ({"stamp_jitter": -0.1}, "must be >= 0"),
    ({"stamp_jitter": "0.2"}, "stamp jitter"),
    ({"stamp_jitter": float("nan")}, "stamp jitter"),
    ({"stamp_jitter": 0.2, "mode": "render"}, "analytic detections"),
])
def test_bad_jitter_is_refused_before_any_flight(kwargs, match):
    with pytest.raises(InvalidInputError, match=match):
        compare_table_tennis(load_scenario(SIDE), n_throws=1, progress=False, **kwargs)


@pytest.mark.parametrize("n_throws", ["3", -1, 2.5])
def test_a_bad_throw_count_is_refused_clearly(n_throws):
    with pytest.raises(InvalidInputError, match="n_throws"):
        next(iter_uneven_throws(load_scenario(SIDE), 0, n_throws, 0.2))


def test_the_command_refuses_jitter_where_it_has_no_meaning(capsys):
    from estim_cli import main

    assert main(["compare", "tennis", "--throws", "1", "--stamp-jitter", "0.2", "--quiet"]) == 2
    assert "--stamp-jitter is for the table-tennis comparison" in capsys.readouterr().err


def test_a_track_that_starts_close_to_the_table_is_compared_from_there(tmp_path):
    """`from_bounce_s`: each track from that long before its bounce (a camera that picks the ball up
    late, its first frames close to the table); the flights are solved from those frames alone."""
    d, row = _compare_two_flights(tmp_path, "--from-bounce-s", "0.25")
    assert d["from_bounce_s"] == 0.25
    assert row["n_flights"] == 2 and row["n_failed"] == 0 and row["mean_3d_mm"] < 300.0
    one = {"n_throws": 1, "progress": False, "estimators": ["gtsam_drag_spin_bounce"]}
    late = compare_table_tennis(load_scenario(SIDE), from_bounce_s=0.25, **one)
    whole = compare_table_tennis(load_scenario(SIDE), **one)
    # the late track's frames are a subset of the whole one's: less information, a wider bound
    assert late.results[0].crossing_bound_mm > whole.results[0].crossing_bound_mm


@pytest.mark.parametrize("value, match", [(-0.1, "must be >= 0"), ("0.2", "from_bounce_s"),
                                          (float("nan"), "from_bounce_s")])
def test_a_bad_late_start_is_refused_before_any_flight(value, match):
    with pytest.raises(InvalidInputError, match=match):
        compare_table_tennis(load_scenario(SIDE), n_throws=1, progress=False, from_bounce_s=value)


@pytest.mark.slow
def test_a_flight_whose_first_frame_is_close_to_the_table_starts_through_its_bounce():
    """Behind the end, uneven stamps: a flight whose first frame is 12 cm above the table. Every fit
    through the bounce, carried back, grazed the table before the second frame (one camera's depth
    is loose at the far end), and was refused as a fit past an earlier bounce: the batch started
    from a free flight and ended 0.3-1.6 m off, flagged inconsistent. The best such fit is now the
    start: consistent, the crossing within a few centimetres. (About 30 s: no candidate passes
    outright, so every gap is searched, and again in the retry; docs/hardening.md.)"""
    import estim
    from sim.table_tennis.compare import estimator_options

    s = load_scenario("table_tennis_1cam_25hz")
    th = next(iter_uneven_throws(s, 0, 12, 0.25, "analytic", throw_indices=[11]))
    t, z = np.asarray(th.t_s), np.asarray(th.track.uv_px)
    assert th.p_world_true[0, 2] - s.table.point_m[2] < 0.15
    seen = t <= th.t_plane_s
    est = estim.estimate_ballistic(s.rig, estim.PixelTrack(t[seen], z[seen]), "gtsam_drag_spin_bounce",
                                   **estimator_options(s))
    assert "inconsistent" not in est.flags and "not_converged" not in est.flags
    assert any(abs(b.t_s - th.t_bounce_s) < 0.01 for b in est.bounces)
    c = est.crossing(s.catch_plane)
    assert np.linalg.norm(c.p_world - th.p_plane_world) < 0.05


def test_a_short_track_whose_first_candidate_fits_a_free_flight_searches_on_to_its_bounce():
    """From the side, uneven stamps, the track picked up 0.2 s before its bounce: 8 frames at 25 Hz.
    The first candidate's fit left the table, a free flight 3.3 m off at another depth that the
    8 frames fit within the noise (chi-square 16), and it ended the search: the estimate had no
    bounce and was not flagged. A fit that does not bounce within the frames now ends no search;
    the true bounce (chi-square 6) is the start."""
    import estim
    from sim.table_tennis.compare import estimator_options

    s = load_scenario("table_tennis_1cam_25hz_side")
    th = next(iter_uneven_throws(s, 0, 30, 0.25, "analytic", throw_indices=[13]))
    th = at_frames(th, np.flatnonzero(np.asarray(th.t_s) >= th.t_bounce_s - 0.2))
    t, z = np.asarray(th.t_s), np.asarray(th.track.uv_px)
    seen = t <= th.t_plane_s
    assert seen.sum() == 8
    est = estim.estimate_ballistic(s.rig, estim.PixelTrack(t[seen], z[seen]), "gtsam_drag_spin_bounce",
                                   **estimator_options(s))
    assert any(abs(b.t_s - th.t_bounce_s) < 0.02 for b in est.bounces)
    p = np.array([est.state_at(float(ti))[0][:3] for ti in t[seen]])
    assert np.linalg.norm(p - th.p_world_true[seen], axis=1).mean() < 0.1
