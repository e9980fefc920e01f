"""`estim.evaluation`: the comparison on plain tracks + truth, checked against its definition."""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim.ballistic import registry
from estim.ballistic.crossing import crossing_of_state
from estim.errors import InvalidInputError
from estim.evaluation import Contender, Setup, TrueThrow, compare_estimators, run_causally
from estim.evaluation.metrics import in_plane

T = np.arange(20) * 0.03
X0 = np.array([0.0, 0.0, 1.0, -6.30126038, -1.57531509, 3.75])  # the thesis throw (eq. 4.7-4.9)
PLANE = estim.Plane.x_equals(-3.0)


def _throws(rig, n, seed, sigma_px=0.5, drag_k_per_m=0.0):
    rng = np.random.default_rng(seed)
    model = estim.BallisticModel(9.82, drag_k_per_m)
    out = []
    for _ in range(n):
        x0 = X0 + np.concatenate([rng.normal(scale=0.02, size=3), rng.normal(scale=0.1, size=3)])
        p = np.array([model.propagate(x0, t)[:3] for t in T])
        out.append(TrueThrow(estim.StereoTrack(T, rig.project(p) + rng.normal(scale=sigma_px, size=(20, 2, 2))), x0))
    return out


@pytest.fixture(scope="module")
def setup(rig):
    return Setup(rig, PLANE, sigma_px=0.5, g=9.82, frame_period_s=0.03)


def test_per_frame_errors_are_the_estimators_on_the_frames_so_far(rig, setup):
    """The harness's numbers, recomputed by hand from `estimate_ballistic` on the first k frames."""
    throws = _throws(rig, 2, seed=4)
    result = compare_estimators(throws, setup, ["thesis", "gtsam"])
    truths = [crossing_of_state(setup.true_model, 0.0, th.state_true, np.zeros((6, 6)), PLANE) for th in throws]
    for name in ("thesis", "gtsam"):
        norms = np.full((2, 20), np.nan)
        for i, th in enumerate(throws):
            for k in range(20):
                try:
                    est = estim.estimate_ballistic(rig, th.track.head(k + 1), name, sigma_px=0.5, g=9.82)
                except estim.InsufficientDataError:
                    continue
                norms[i, k] = np.linalg.norm(in_plane(PLANE, est.crossing(PLANE).p_world - truths[i].p_world))
        assert np.isnan(norms[:, :5]).all() if name == "thesis" else np.isfinite(norms[:, 3:]).all()
        r = result.result(name)
        np.testing.assert_allclose(r.per_frame_rms_mm, 1e3 * np.sqrt(np.mean(norms**2, axis=0)), rtol=1e-9)
        assert r.final_rmse_mm == pytest.approx(1e3 * np.sqrt(np.mean(norms[:, -1] ** 2)), rel=1e-9)
        assert r.max_error_from_6_mm == pytest.approx(1e3 * norms[:, 5:].max(), rel=1e-9)
        assert r.n_throws == 2 and r.n_failed == 0 and r.cost_per_update_ms > 0


def test_small_comparison_is_efficient_and_consistent(rig, setup):
    result = compare_estimators(_throws(rig, 4, seed=7), setup, ["gtsam", "ukf", "isam2"], scenario="thesis throw")
    for r in result.results:
        assert 0.3 < r.efficiency < 2.0, r
        assert 0 < r.nees_mean < 8 and r.nees_interval[0] < 2 < r.nees_interval[1]
        assert r.per_frame_rms_mm[-1] < r.per_frame_rms_mm[5]  # errors shrink as frames come in
    first = result.first_throw
    assert set(first.predictions) == {"gtsam", "ukf", "isam2"}
    assert all(len(p) == 20 for p in first.predictions.values())
    assert "thesis throw" in result.table() and set(result.as_dict()["estimators"]) == {"gtsam", "ukf", "isam2"}


def test_known_drag_is_given_not_estimated(rig):
    """Rows can give an estimator the true constant: the known-drag filter's bound is the
    bound of the drag model with k known, the drag-estimating one's is larger."""
    k = 0.01
    setup = Setup(rig, PLANE, sigma_px=0.5, g=9.82, drag_k_per_m=k, frame_period_s=0.03)
    rows = [Contender("ekf_known_drag", registry.parse("ekf"), drag=k), Contender.of("ukf_drag"),
            Contender.of("ekf")]
    result = compare_estimators(_throws(rig, 2, seed=1, drag_k_per_m=k), setup, rows)
    known, estimated, blind = (result.result(n) for n in ("ekf_known_drag", "ukf_drag", "ekf"))
    assert estimated.bound_rms_mm > known.bound_rms_mm
    assert known.final_rmse_mm < blind.final_rmse_mm  # drag-blind is biased on a drag flight


def test_bad_inputs_are_clear_errors(rig, setup):
    throws = _throws(rig, 1, seed=0)
    with pytest.raises(InvalidInputError, match="distinct names"):
        compare_estimators(throws, setup, ["gtsam", "gtsam"])
    with pytest.raises(InvalidInputError, match="empty"):
        compare_estimators([], setup, ["gtsam"])
    with pytest.raises(InvalidInputError, match="TrueThrow"):
        compare_estimators([throws[0].track], setup, ["gtsam"])
    with pytest.raises(InvalidInputError, match="estimator must be one of"):
        compare_estimators(throws, setup, ["crystal_ball"])
    with pytest.raises(InvalidInputError, match="sigma_px"):
        Setup(rig, PLANE, sigma_px=0.0, g=9.82)
    with pytest.raises(InvalidInputError, match="state_true"):
        TrueThrow(throws[0].track, np.zeros(5))


def test_an_argument_bug_stops_the_comparison(rig, setup):
    """A wrong constant is not a 'failed' throw: the error surfaces."""
    bad = Contender("gtsam_bad", registry.parse("gtsam"), drag=-1.0)
    with pytest.raises(InvalidInputError, match="drag"):
        compare_estimators(_throws(rig, 1, seed=0), setup, [bad])


def test_run_causally_times_every_update_and_reuses_unchanged_estimates(rig):
    th = _throws(rig, 1, seed=2)[0]
    uv = th.track.uv_px.copy()
    uv[10] = np.nan
    run = run_causally(registry.parse("gtsam").make_tracker(rig, sigma_px=0.5), T, uv, PLANE)
    assert run.update_s.shape == (20,) and (run.update_s > 0).all()
    assert run.predictions[0] is None and run.predictions[10] is run.predictions[9]
    assert run.predictions[11].estimate is not run.predictions[10].estimate


def test_throws_evaluated_apart_summarise_to_the_same_comparison(rig, setup):
    """`evaluate_throw` depends only on its throw: evaluated in any order (or on other workers),
    the summary is the comparison's."""
    from estim.evaluation import evaluate_throw, summarise

    throws = _throws(rig, 3, seed=9)
    names = ["lsq", "kf", "isam2"]
    whole = compare_estimators(throws, setup, names)
    apart = [evaluate_throw(th, setup, names) for th in reversed(throws)][::-1]
    assert summarise(apart, setup, names).as_dict()["estimators"].keys() == whole.as_dict()["estimators"].keys()
    for a, b in zip(summarise(apart, setup, names).results, whole.results):
        np.testing.assert_allclose(a.per_frame_rms_mm, b.per_frame_rms_mm, rtol=1e-12)
        assert (a.final_rmse_mm, a.bound_rms_mm, a.nees_mean) == pytest.approx(
            (b.final_rmse_mm, b.bound_rms_mm, b.nees_mean), rel=1e-12)


def test_spin_flights_compare_the_spin_aware_and_the_spin_blind(rig):
    """Topspin on the thesis throw: the UKF told the spin against the spin-blind one, each with the
    bound of its own model on the true (spinning) trajectory; the spin-blind one is biased."""
    omega, k_m = (0.0, 150.0, 0.0), 1.5e-3  # ~24 rev/s about y
    setup = Setup(rig, PLANE, sigma_px=0.5, g=9.82, spin_radps=omega, magnus_k=k_m, frame_period_s=0.03)
    model = setup.true_model
    rng = np.random.default_rng(12)
    throws = []
    for _ in range(2):
        p = np.array([model.propagate_state(X0, t)[:3] for t in T])
        throws.append(TrueThrow(estim.StereoTrack(T, rig.project(p) + rng.normal(scale=0.5, size=(20, 2, 2))), X0))
    rows = [Contender("ukf_known_spin", registry.parse("ukf"), spin=omega), Contender.of("ukf")]
    result = compare_estimators(throws, setup, rows)
    aware, blind = result.result("ukf_known_spin"), result.result("ukf")
    assert aware.n_failed == 0 and aware.efficiency < 2.0
    assert blind.final_rmse_mm > 3 * aware.final_rmse_mm
    with pytest.raises(InvalidInputError, match="magnus_k"):
        Setup(rig, PLANE, sigma_px=0.5, g=9.82, spin_radps=omega)


def test_the_json_says_where_the_time_goes(rig, setup):
    result = compare_estimators(_throws(rig, 1, seed=3), setup, ["kf", "gtsam"])
    rows = result.as_dict()["estimators"]
    assert all(r["run_s_per_throw"] > 0 for r in rows.values())
    # a batch method re-run on the frames so far costs more than its one final solve
    assert rows["gtsam"]["run_s_per_throw"] > 5e-3 * rows["gtsam"]["cost_per_update_ms"]


def _point_throws(n, seed, sigma_m):
    rng = np.random.default_rng(seed)
    model = estim.BallisticModel(9.82)
    out = []
    for _ in range(n):
        x0 = X0 + np.concatenate([rng.normal(scale=0.02, size=3), rng.normal(scale=0.1, size=3)])
        p = np.array([model.propagate(x0, t)[:3] for t in T]) + rng.normal(scale=sigma_m, size=(20, 3))
        out.append(TrueThrow(estim.PointTrack(T, p), x0))
    return out


def test_three_d_points_compare_like_pixels():
    """3-D point detections (sigma 3 mm) through the same harness: the linear-Gaussian limit, where
    the RTS smoother, batch GTSAM and ISAM2 give the same crossing, near the bound."""
    setup = Setup(estim.PointModel(sigma_m=0.003), PLANE, sigma_px=None, g=9.82, frame_period_s=0.03)
    result = compare_estimators(_point_throws(8, seed=5, sigma_m=0.003), setup, ["kf", "gtsam", "isam2"])
    kf, gtsam, isam2 = (result.result(n) for n in ("kf", "gtsam", "isam2"))
    assert gtsam.final_rmse_mm == pytest.approx(kf.final_rmse_mm, rel=1e-4)
    assert isam2.final_rmse_mm == pytest.approx(kf.final_rmse_mm, rel=1e-4)
    assert 0.5 < kf.efficiency < 1.6 and kf.n_failed == 0
    assert np.isfinite(kf.per_frame_rms_mm[2:]).all()


def test_three_cameras_compare_like_two(rig):
    """A third camera (a wide one beside the throw) through the same harness: a smaller bound than
    the stereo rig's."""
    K = np.array([[200.0, 0.0, 160.0], [0.0, 200.0, 120.0], [0.0, 0.0, 1.0]])
    side = estim.Camera.look_at(K, (-1.5, -6.0, 2.0), (-1.7, -0.4, 1.2), (320, 240), name="side")
    rig3 = estim.Rig([rig.cam_a, rig.cam_b, side])
    rng = np.random.default_rng(21)
    throws = []
    for _ in range(3):
        p = np.array([estim.BallisticModel(9.82).propagate(X0, t)[:3] for t in T])
        throws.append(TrueThrow(estim.PixelTrack(T, rig3.project(p) + rng.normal(scale=0.5, size=(20, 3, 2))), X0))
    three = compare_estimators(throws, Setup(rig3, PLANE, sigma_px=0.5, g=9.82), ["ukf", "isam2"])
    two = compare_estimators(_throws(rig, 1, seed=0), Setup(rig, PLANE, sigma_px=0.5, g=9.82), ["ukf"])
    assert three.result("ukf").bound_rms_mm < two.result("ukf").bound_rms_mm
    assert all(r.n_failed == 0 and r.efficiency < 2.0 for r in three.results)
