"""The filterpy Kalman filters: exactness, NEES/NIS consistency, gating, dropouts, drag, causality, errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

import estim
from estim.ballistic.backends import filter_backend
from estim.ballistic.crossing import crossing_of_state
from estim.ballistic.gating import OutlierPolicy
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.priors import ParamPrior
from estim.ballistic.sensors import PixelModel
from estim.ballistic.sensors.base import Frame
from estim.errors import InvalidInputError
from sim.scenario import load_scenario
from tests.conftest import thesis_throw

G = 9.82
T_S = np.arange(20) * 0.03


def _backend(method: str) -> tuple[str, ParamLayout]:
    return (method[:-5], ParamLayout(drag=True)) if method.endswith("_drag") else (method, ParamLayout())


def estimate_filter(rig, track, method, *, sigma_px=0.5, smooth=True, model=None, process_noise_q=0.0,
                    gate_probability=0.9999):
    """The backend over a whole track, with the old test-facing arguments."""
    backend, layout = _backend(method)
    return filter_backend.estimate_filter(PixelModel(rig, sigma_px), track, backend, model=model or BallisticModel(G),
                                          layout=layout, process_noise_q=process_noise_q,
                                          policy=OutlierPolicy(gate_probability=gate_probability), smooth=smooth)


def FilterTracker(rig, method, *, sigma_px=0.5, drag_prior=None):  # noqa: N802 - stands for the class
    backend, layout = _backend(method)
    prior = None if drag_prior is None else ParamPrior(*drag_prior)
    return filter_backend.filter_tracker(PixelModel(rig, sigma_px), backend, model=BallisticModel(G), layout=layout,
                                         prior=prior)
PLANE = estim.Plane.x_equals(-3.0)
SPEED, THETA, PHI = 7.5, np.deg2rad(30.0), np.arctan(4.0)
V0 = SPEED * np.array([-np.cos(THETA) * np.sin(PHI), -np.cos(THETA) * np.cos(PHI), np.sin(THETA)])
X0 = np.r_[0.0, 0.0, 1.0, V0]


def thesis_state(t_s: np.ndarray) -> np.ndarray:
    """[p, v] (N, 6) of the nominal throw (eq. 4.7-4.9, Lund 2002)."""
    t_s = np.atleast_1d(t_s)
    v = np.tile(V0, (t_s.size, 1))
    v[:, 2] -= G * t_s
    return np.column_stack([thesis_throw(t_s, G), v])


def true_crossing() -> np.ndarray:
    t_p = 3.0 / (SPEED * np.cos(THETA) * np.sin(PHI))   # eq. 8.15: x0 - v cos(theta) sin(phi) t_p = -3
    return thesis_throw(np.array([t_p]), G)[0]


@pytest.fixture(scope="module")
def lund_rig() -> estim.StereoRig:
    return load_scenario("lund2002").rig


@pytest.fixture(scope="module")
def uv_true(lund_rig) -> np.ndarray:
    return lund_rig.project(thesis_throw(T_S, G))


def nees(est, truth: np.ndarray) -> float:
    d = est.mean - truth
    return float(d @ np.linalg.solve(est.cov, d))


def mean_interval(dof: int, n: int) -> tuple[float, float]:
    """95 % interval of the mean of n chi-square(dof) draws."""
    lo, hi = chi2.ppf([0.025, 0.975], dof * n) / n
    return lo, hi


# ---------------------------------------------------------------------- exactness
@pytest.mark.parametrize(("method", "smooth", "sigma_px"), [
    ("kf", True, 0.5), ("kf", False, 0.5), ("ekf", False, 0.5),
    # The UKF's predicted measurement carries the second-order term
    # E[h(x)] - h(E[x]) ~ curvature x P: with sigma_px = 0.5 that moves the
    # noise-free answer by ~3e-6 m (its Bayesian mean, not an error of the
    # filter). A smaller declared noise shrinks P and that term (to ~3e-8 m).
    ("ukf", False, 0.05),
])
def test_noise_free_lund2002_throw_is_recovered(lund_rig, uv_true, method, smooth, sigma_px):
    est = estimate_filter(lund_rig, estim.StereoTrack(T_S, uv_true), method, sigma_px=sigma_px, smooth=smooth)
    assert est.method == method
    assert est.t_s == pytest.approx(0.0 if smooth else T_S[-1])
    assert est.t_first_s == 0.0
    assert est.n_frames == 20 and est.flags == ()
    assert est.info["n_rejected"] == 0 and est.info["n_updates"] == 17
    truth = thesis_state(np.array([est.t_s]))[0]
    np.testing.assert_allclose(est.mean[:3], truth[:3], atol=1e-6)
    np.testing.assert_allclose(est.mean[3:], truth[3:], atol=1e-6)
    c = est.crossing(PLANE)
    np.testing.assert_allclose(c.p_world, true_crossing(), atol=1e-6)


def test_ukf_default_noise_differs_only_by_the_unscented_second_order_term(lund_rig, uv_true):
    est = estimate_filter(lund_rig, estim.StereoTrack(T_S, uv_true), "ukf")
    c = est.crossing(PLANE)
    assert np.abs(c.p_world - true_crossing()).max() < 1e-5
    assert nees(est, thesis_state(np.array([est.t_s]))[0]) < 1e-3


def test_noise_free_distorted_rig(distorted_rig):
    uv = distorted_rig.project(thesis_throw(T_S, G))
    track = estim.StereoTrack(T_S, uv)
    for method in ("kf", "ekf"):
        est = estimate_filter(distorted_rig, track, method, smooth=False)
        np.testing.assert_allclose(est.mean, thesis_state(np.array([T_S[-1]]))[0], atol=1e-6)
    tracker = FilterTracker(distorted_rig, "kf")   # the per-frame path without the pinhole shortcut
    for t, pair in zip(T_S, uv):
        tracker.update(t, pair)
    np.testing.assert_allclose(tracker.estimate.mean, thesis_state(np.array([T_S[-1]]))[0], atol=1e-6)


def test_drag_ukf_on_a_drag_free_throw_stays_within_its_covariance(lund_rig, uv_true):
    est = estimate_filter(lund_rig, estim.StereoTrack(T_S, uv_true), "ukf_drag")
    assert est.drag_k_per_m is not None and est.cov_full.shape == (7, 7)
    err = np.append(est.mean - thesis_state(np.array([est.t_s]))[0], est.drag_k_per_m - 0.0)
    assert err @ np.linalg.solve(est.cov_full, err) < chi2.ppf(0.99, 7)
    assert np.linalg.norm(est.crossing(PLANE).p_world - true_crossing()) < 1e-3


def test_frame_point_matches_estim_triangulate(lund_rig):
    """PixelModel.point (the filters' per-frame triangulation) = estim.triangulate("optimal") + its covariance."""
    rng = np.random.default_rng(5)
    p = thesis_throw(T_S, G)
    uv = lund_rig.project(p) + rng.normal(0.0, 0.5, (20, 2, 2))
    ref = estim.triangulate(lund_rig, uv, method="optimal")
    ref_cov = estim.triangulation_covariance(lund_rig, ref, 0.5)
    model = PixelModel(lund_rig, 0.5)
    for i in range(20):
        f = model.point(Frame(float(T_S[i]), uv[i]))
        # Gauss-Newton stops after a step below GN_STEP_TOL_M (1 mm), leaving <~ 3e-7 m of the
        # optimum: ~1e-4 of the point's own sigma (~1 mm here).
        np.testing.assert_allclose(f.p_world, ref[i], atol=1e-6)
        # R comes from J at the last Gauss-Newton iterate, ~0.1 mm from the optimum (one
        # step when it is below GN_STEP_TOL_M): the same covariance to ~1e-4.
        np.testing.assert_allclose(f.R, ref_cov[i], rtol=1e-3, atol=1e-3 * np.abs(ref_cov[i]).max())
        r = (uv[i] - lund_rig.project(f.p_world)).ravel()
        assert f.dof == 1 and f.chi2 == pytest.approx(r @ r / 0.25, rel=1e-6, abs=1e-9)


def test_smoothed_kf_without_process_noise_is_the_final_state_carried_back(lund_rig, uv_true):
    rng = np.random.default_rng(8)
    track = estim.StereoTrack(T_S, uv_true + rng.normal(0.0, 0.5, uv_true.shape))
    smooth = estimate_filter(lund_rig, track, "kf")
    filt = estimate_filter(lund_rig, track, "kf", smooth=False)
    mean, cov = filt.state_at(smooth.t_s)
    np.testing.assert_allclose(smooth.mean, mean, atol=1e-9)
    np.testing.assert_allclose(smooth.cov, cov, rtol=1e-6, atol=1e-14)
    assert smooth.info["smoothed"] and not filt.info["smoothed"]
    # with process noise the smoother is a real smoother: tighter than carrying back
    smooth_q = estimate_filter(lund_rig, track, "kf", process_noise_q=1.0)
    filt_q = estimate_filter(lund_rig, track, "kf", smooth=False, process_noise_q=1.0)
    _, cov_back = filt_q.state_at(smooth_q.t_s)
    assert np.trace(smooth_q.cov) < np.trace(cov_back)
    assert np.trace(filt_q.cov) > np.trace(filt.cov)


def test_closed_form_smoother_without_process_noise_is_filterpys_rts(lund_rig, uv_true):
    """q = 0 takes the closed form of `KfBackend.smoothed_first`; a vanishing q runs filterpy's RTS."""
    rng = np.random.default_rng(9)
    uv = uv_true + rng.normal(0.0, 0.5, uv_true.shape)
    uv[7, 1] = np.nan                                             # a frame seen by one camera: a predict only
    track = estim.StereoTrack(T_S, uv)
    closed = estimate_filter(lund_rig, track, "kf")
    rts = estimate_filter(lund_rig, track, "kf", process_noise_q=1e-15)
    assert closed.t_s == rts.t_s and closed.n_frames == rts.n_frames
    np.testing.assert_allclose(closed.mean, rts.mean, atol=1e-9)
    np.testing.assert_allclose(closed.cov, rts.cov, rtol=1e-6, atol=1e-14)


# ---------------------------------------------------------------------- consistency
def _monte_carlo(rig, uv_true, n_runs, rng, methods, *, outliers=0.0, dropouts=0.0):
    truth_last = thesis_state(T_S)
    out = {m: {"nees": [], "nis": [], "err": [], "rejected": []} for m in methods}
    n_bad_frames = 0
    for _ in range(n_runs):
        uv = uv_true + rng.normal(0.0, 0.5, uv_true.shape)
        if outliers:
            bad = rng.random((20, 2)) < outliers
            uv[bad] = np.column_stack([rng.uniform(0, 320, bad.sum()), rng.uniform(0, 240, bad.sum())])
            n_bad_frames += int(bad.any(axis=1).sum())
        if dropouts:
            uv[rng.random((20, 2)) < dropouts] = np.nan
        track = estim.StereoTrack(T_S, uv)
        for method, smooth in methods:
            est = estimate_filter(rig, track, method, smooth=smooth)
            i = int(round(est.t_s / 0.03))
            rec = out[(method, smooth)]
            rec["nees"].append(nees(est, truth_last[i]))
            rec["err"].append(np.linalg.norm(est.crossing(PLANE).p_world - true_crossing()))
            rec["rejected"].append(est.info["n_rejected"])
            rec["nis"].append((est.info["nis_mean"] * est.info["n_updates"], est.info["n_updates"]))
    return out, n_bad_frames


METHODS = [("kf", True), ("kf", False), ("ekf", False), ("ukf", False)]


def test_nees_and_nis_monte_carlo(lund_rig, uv_true):
    """200 seeded throws at sigma = 0.5 px: mean NEES of the final [p, v] inside the 95 % chi-square interval."""
    n = 200
    out, _ = _monte_carlo(lund_rig, uv_true, n, np.random.default_rng(2002), METHODS)
    lo, hi = mean_interval(6, n)
    for key, rec in out.items():
        assert lo < np.mean(rec["nees"]) < hi, (key, np.mean(rec["nees"]), (lo, hi))
        nis_sum = sum(s for s, _ in rec["nis"])
        n_updates = sum(k for _, k in rec["nis"])
        dof = 3 if key[0] == "kf" else 4
        lo_nis, hi_nis = mean_interval(dof, n_updates)
        assert lo_nis < nis_sum / n_updates < hi_nis, (key, nis_sum / n_updates)
        # crossing RMSE of a few mm (the CRLB comparison is a benchmark's job)
        assert np.sqrt(np.mean(np.square(rec["err"]))) < 3e-3


def test_outliers_are_gated_and_the_error_stays_near_the_clean_error(lund_rig, uv_true):
    n = 100
    clean, _ = _monte_carlo(lund_rig, uv_true, n, np.random.default_rng(7), METHODS[1:])
    dirty, n_bad = _monte_carlo(lund_rig, uv_true, n, np.random.default_rng(7), METHODS[1:], outliers=0.1)
    lo, hi = mean_interval(6, n)
    for key in dirty:
        rejected = np.sum(dirty[key]["rejected"])
        # every frame with an outlier is rejected (a few more may go with a failed init window)
        assert n_bad <= rejected <= 1.1 * n_bad, (key, n_bad, rejected)
        rmse_clean = np.sqrt(np.mean(np.square(clean[key]["err"])))
        rmse_dirty = np.sqrt(np.mean(np.square(dirty[key]["err"])))
        assert rmse_dirty < 1.3 * rmse_clean, (key, rmse_clean, rmse_dirty)
        assert lo < np.mean(dirty[key]["nees"]) < hi


def test_without_gating_an_outlier_ruins_the_estimate(lund_rig, uv_true):
    uv = uv_true.copy()
    uv[10, 0] = (20.0, 20.0)
    track = estim.StereoTrack(T_S, uv)
    gated = estimate_filter(lund_rig, track, "ekf")
    open_gate = estimate_filter(lund_rig, track, "ekf", gate_probability=1.0)
    assert gated.info["n_rejected"] == 1 and open_gate.info["n_rejected"] == 0
    err = [np.linalg.norm(e.crossing(PLANE).p_world - true_crossing()) for e in (gated, open_gate)]
    assert err[0] < 1e-6 < 1e-3 < err[1]


def test_dropouts_keep_the_estimate_consistent(lund_rig, uv_true):
    n = 150
    out, _ = _monte_carlo(lund_rig, uv_true, n, np.random.default_rng(30), METHODS[1:], dropouts=0.3)
    lo, hi = mean_interval(6, n)
    for key, rec in out.items():
        assert lo < np.mean(rec["nees"]) < hi, (key, np.mean(rec["nees"]))
        assert np.sqrt(np.mean(np.square(rec["err"]))) < 5e-3


def test_one_camera_frames_update_the_pixel_filters(lund_rig, uv_true):
    uv = uv_true.copy()
    uv[5:, 1] = np.nan                                  # camera b lost after frame 4
    track = estim.StereoTrack(T_S, uv)
    kf = estimate_filter(lund_rig, track, "kf", smooth=False)
    ekf = estimate_filter(lund_rig, track, "ekf")
    ukf = estimate_filter(lund_rig, track, "ukf", sigma_px=0.05)
    assert kf.n_frames == 5 and kf.flags == ("few_frames",)
    assert ekf.n_frames == 20 and ukf.n_frames == 20
    truth = thesis_state(np.array([T_S[-1]]))[0]
    np.testing.assert_allclose(ekf.mean, truth, atol=1e-6)
    np.testing.assert_allclose(ukf.mean, truth, atol=1e-5)
    assert np.trace(ekf.cov) < np.trace(kf.cov)


# ---------------------------------------------------------------------- drag
def test_drag_aware_ukf_beats_the_drag_blind_one(lund_rig):
    """Tennis-ball drag k = 0.0204 1/m; both filters see the frames up to 0.30 s and predict x = -3 m."""
    model = BallisticModel(G, 0.0204)
    states = np.array([model.propagate(X0, t) for t in T_S])
    target = crossing_of_state(model, 0.0, X0, np.zeros((6, 6)), PLANE).p_world
    uv = lund_rig.project(states[:, :3])
    n_frames = 11
    free = estimate_filter(lund_rig, estim.StereoTrack(T_S, uv).head(n_frames), "ukf")
    drag = estimate_filter(lund_rig, estim.StereoTrack(T_S, uv).head(n_frames), "ukf_drag")
    err_free = np.linalg.norm(free.crossing(PLANE).p_world - target)
    err_drag = np.linalg.norm(drag.crossing(PLANE).p_world - target)
    assert err_free > 0.01                               # the drag-blind model is off by centimetres
    assert err_drag < 1e-3 and err_drag < err_free / 100
    assert drag.drag_k_per_m == pytest.approx(0.0204, abs=1e-3)
    assert drag.effective_model.drag_k_per_m == pytest.approx(drag.drag_k_per_m)
    # and with noise, over seeded throws
    rng = np.random.default_rng(11)
    e_free, e_drag = [], []
    for _ in range(10):
        track = estim.StereoTrack(T_S, uv + rng.normal(0.0, 0.5, uv.shape)).head(n_frames)
        e_free.append(np.linalg.norm(estimate_filter(lund_rig, track, "ukf").crossing(PLANE).p_world - target))
        e_drag.append(np.linalg.norm(estimate_filter(lund_rig, track, "ukf_drag").crossing(PLANE).p_world - target))
    assert np.sqrt(np.mean(np.square(e_drag))) < 0.5 * np.sqrt(np.mean(np.square(e_free)))


def test_known_drag_in_the_model_is_used_by_ekf_and_ukf(lund_rig):
    model = BallisticModel(G, 0.0204)
    states = np.array([model.propagate(X0, t) for t in T_S])
    track = estim.StereoTrack(T_S, lund_rig.project(states[:, :3]))
    for method, sigma in (("ekf", 0.5), ("ukf", 0.05)):
        est = estimate_filter(lund_rig, track, method, model=model, sigma_px=sigma)
        np.testing.assert_allclose(est.mean, states[-1], atol=1e-5)


# ---------------------------------------------------------------------- tracker
def _noisy_track_with_everything(uv_true):
    rng = np.random.default_rng(3)
    uv = uv_true + rng.normal(0.0, 0.5, uv_true.shape)
    uv[1, 0] = (300.0, 10.0)                             # outlier inside the init window
    uv[7] = np.nan                                       # full dropout
    uv[9, 1] = np.nan                                    # one camera
    uv[13, 1] = (5.0, 200.0)                             # outlier after init
    return uv


@pytest.mark.parametrize("method", ["kf", "ekf", "ukf"])
def test_tracker_is_causal_and_matches_the_batch_filter(lund_rig, uv_true, method):
    uv = _noisy_track_with_everything(uv_true)
    tracker = FilterTracker(lund_rig, method)
    online = [tracker.update(t, pair) for t, pair in zip(T_S, uv)]
    assert online[0] is None and online[1] is None and online[2] is None   # frame 1 rejected: init needs 3 good
    assert all(e is not None for e in online[3:])
    for k in range(3, 20):
        fresh = FilterTracker(lund_rig, method)
        for t, pair in zip(T_S[:k + 1], uv[:k + 1]):
            est = fresh.update(t, pair)
        assert est.t_s == T_S[k]
        np.testing.assert_array_equal(est.mean, online[k].mean)
        np.testing.assert_array_equal(est.cov, online[k].cov)
    batch = estimate_filter(lund_rig, estim.StereoTrack(T_S, uv), method, smooth=False)
    np.testing.assert_allclose(batch.mean, tracker.estimate.mean, atol=1e-9)
    np.testing.assert_allclose(batch.cov, tracker.estimate.cov, rtol=1e-6, atol=1e-15)
    assert tracker.n_rejected == 2 == batch.info["n_rejected"]
    assert len(tracker.nis) == batch.info["n_updates"] == tracker.estimate.info["n_updates"]
    assert tracker.estimate.t_first_s == T_S[0]
    assert batch.info["nis_mean"] == pytest.approx(np.mean(tracker.nis))


def test_tracker_returns_none_until_initialised_and_flags_few_frames(lund_rig, uv_true):
    tracker = FilterTracker(lund_rig, "ekf")
    assert tracker.estimate is None and not tracker.initialised
    assert tracker.update(0.0, uv_true[0]) is None
    assert tracker.update(0.03, np.full((2, 2), np.nan)) is None
    assert tracker.update(0.06, uv_true[2]) is None
    est = tracker.update(0.09, uv_true[3])
    assert tracker.initialised and est is tracker.estimate
    assert est.t_s == 0.09 and est.t_first_s == 0.0 and est.n_frames == 3 and "few_frames" in est.flags
    assert np.isnan(est.info["nis_mean"]) and tracker.nis == ()
    for k in range(4, 7):
        est = tracker.update(T_S[k], uv_true[k])
    assert est.n_frames == 6 and est.flags == ()
    with pytest.raises(AttributeError):
        est.mean = np.zeros(6)                            # estimates are frozen values
    assert not est.mean.flags.writeable


@pytest.mark.parametrize("method", ["kf", "ukf_drag"])
def test_an_outlier_in_the_init_window_slides_the_window(lund_rig, uv_true, method):
    """A 5 cm jump in 3-D is consistent in both images (it passes the ray check) but not with a parabola."""
    uv = uv_true.copy()
    uv[1] = lund_rig.project(thesis_throw(T_S[1:2], G) + [0.05, 0.0, 0.0])[0]
    tracker = FilterTracker(lund_rig, method)
    out = [tracker.update(t, pair) for t, pair in zip(T_S, uv)]
    # the consensus of frames 0-3 is {0, 2, 3}: the filter starts at frame 3 without frame 1
    assert all(e is None for e in out[:3]) and out[3] is not None
    assert tracker.n_rejected == 1 and out[3].t_first_s == T_S[0] and out[3].n_frames == 3
    est = tracker.estimate
    truth = thesis_state(np.array([T_S[-1]]))[0]
    if method == "kf":
        np.testing.assert_allclose(est.mean, truth, atol=1e-6)
    else:
        assert np.linalg.norm(est.mean[:3] - truth[:3]) < 0.02
    assert est.n_frames == 19 and est.info["outliers_rejected"] == 1


# ---------------------------------------------------------------------- errors
def test_too_few_frames_and_all_nan_give_clear_errors(lund_rig, uv_true):
    uv = uv_true[:5].copy()
    uv[[0, 2, 4], 1] = np.nan
    with pytest.raises(estim.InsufficientDataError, match=r"2 frame\(s\) with a 3-D point.*the ekf needs at least 3"):
        estimate_filter(lund_rig, estim.StereoTrack(T_S[:5], uv), "ekf")
    with pytest.raises(estim.InsufficientDataError, match=r"0 frame\(s\) .*every detection is missing"):
        estimate_filter(lund_rig, estim.StereoTrack(T_S, np.full((20, 2, 2), np.nan)), "kf")
    bad = uv_true[:4].copy()
    bad[1, 0] += 40.0                                    # two frames whose rays disagree: 2 good ones left
    bad[2, 1] -= 40.0
    with pytest.raises(estim.InsufficientDataError, match="needs at least 3 that agree"):
        estimate_filter(lund_rig, estim.StereoTrack(T_S[:4], bad), "ukf")


def test_bad_arguments(lund_rig, uv_true):
    track = estim.StereoTrack(T_S, uv_true)
    with pytest.raises(InvalidInputError, match="backend must be one of"):
        estimate_filter(lund_rig, track, "pf")
    with pytest.raises(InvalidInputError, match="sigma_px"):
        estimate_filter(lund_rig, track, "kf", sigma_px=0.0)
    with pytest.raises(InvalidInputError, match="linear"):
        estimate_filter(lund_rig, track, "kf", model=BallisticModel(G, 0.02))
    with pytest.raises(InvalidInputError, match="gate_probability"):
        estimate_filter(lund_rig, track, "kf", gate_probability=0.0)
    with pytest.raises(InvalidInputError, match="process_noise_q"):
        estimate_filter(lund_rig, track, "kf", process_noise_q=-1.0)
    with pytest.raises(InvalidInputError, match="track"):
        estimate_filter(lund_rig, uv_true, "kf")
    with pytest.raises(InvalidInputError, match="rig"):
        FilterTracker("rig", "kf")
    with pytest.raises(InvalidInputError, match="standard deviations must be > 0"):
        FilterTracker(lund_rig, "ukf_drag", drag_prior=(0.02, 0.0))
    tracker = FilterTracker(lund_rig, "kf")
    with pytest.raises(InvalidInputError, match="uv_px must have shape"):
        tracker.update(0.0, uv_true[0, 0])
    tracker.update(0.0, uv_true[0])
    with pytest.raises(InvalidInputError, match="increase"):
        tracker.update(0.0, uv_true[1])
    with pytest.raises(InvalidInputError, match="one NaN"):
        tracker.update(0.03, np.array([[np.nan, 1.0], [2.0, 3.0]]))


def test_tracker_recovers_when_its_gate_rejects_everything(rig):
    """Biased detections (a ball cut by the image border) once made the ukf confident and wrong, and
    its gate then refused every later frame. Gated per camera, the biased camera is refused and the
    other one kept; the filter stays on the throw."""
    t = np.arange(20) * 0.03
    p = thesis_throw(t)
    uv = rig.project(p)
    uv[4:7, 1, 1] += np.array([3.0, 6.0, 9.0])  # growing bias in camera b
    tracker = FilterTracker(rig, "ukf", sigma_px=0.1)
    ests = [tracker.update(ti, u) for ti, u in zip(t, uv)]
    final = ests[-1]
    assert final.info["outliers_rejected"] >= 1
    c = final.crossing(estim.Plane.x_equals(-3.0))
    truth = estim.ballistic.crossing.crossing_of_state(estim.BallisticModel(), 0.0,
                                                       np.array([0, 0, 1, -6.30126038, -1.57531509, 3.75]),
                                                       np.zeros((6, 6)), estim.Plane.x_equals(-3.0))
    assert np.linalg.norm(c.p_world - truth.p_world) < 1e-3


@pytest.mark.parametrize("method", ["kf", "ukf"])
def test_tracker_restarts_on_a_jump_and_on_a_new_throw(rig, method):
    """A jump the gate refuses three times in a row restarts from those frames; a 2 s gap is a new throw."""
    t = np.arange(20) * 0.03
    p = thesis_throw(t)
    p[10:] += np.array([0.0, 0.3, 0.0])                  # the ball 'teleports' 30 cm: a different trajectory
    tracker = FilterTracker(rig, method, sigma_px=0.5)
    rng = np.random.default_rng(4)
    for ti, u in zip(t, rig.project(p) + rng.normal(0, 0.5, (20, 2, 2))):
        est = tracker.update(ti, u)
    assert est.info["reinitialised"] == 1 and "reinitialised" in est.flags
    assert np.linalg.norm(est.p_world - p[-1]) < 3.0 * np.sqrt(np.trace(est.cov[:3, :3]))
    t2 = t + t[-1] + 2.0                                 # the next throw, 2 s later
    for ti, u in zip(t2, rig.project(thesis_throw(t)) + rng.normal(0, 0.5, (20, 2, 2))):
        est = tracker.update(ti, u)
    assert est.info["reinitialised"] == 2
    assert np.linalg.norm(est.p_world - thesis_throw(t)[-1]) < 3.0 * np.sqrt(np.trace(est.cov[:3, :3]))
    assert est.t_first_s == pytest.approx(t2[0])
