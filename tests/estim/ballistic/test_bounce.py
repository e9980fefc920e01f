"""The bounce: the table, the two bounce models, the event in the flight physics, and every
backend tracking through it (two cameras and one)."""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim.ballistic.models import BallisticModel, ParamLayout
from estim.ballistic.motion import events
from estim.ballistic.motion.bounce import LinearBounce, PhysicalBounce
from estim.errors import InsufficientDataError, InvalidInputError

TABLE = estim.Table.level(0.76)
KM = 1.2 * np.pi * 0.02**2 * 0.02 / (2 * 0.0027)          # rho A r / (2 m) of a 40 mm, 2.7 g ball
LAYOUT = ParamLayout(True, True)
K_INTRINSICS = np.array([[900.0, 0.0, 640.0], [0.0, 900.0, 360.0], [0.0, 0.0, 1.0]])
CAMS = (estim.Camera.look_at(K_INTRINSICS, (2.0, 0.0, 2.0), (0.0, 0.0, 0.8), (1280, 720), name="a"),
        estim.Camera.look_at(K_INTRINSICS, (-2.0, 0.5, 2.2), (0.0, 0.3, 0.8), (1280, 720), name="b"))
PRIOR = estim.ballistic.ParamPrior(0.12, 0.05, (0.0, 0.0, 0.0), 600.0)
X0 = np.array([0.05, -1.5, 1.0, 0.2, 5.0, 1.0, 0.12, -300.0, 20.0, 30.0])    # [p, v, k, omega]: topspin
T = np.arange(0.0, 0.75, 1.0 / 150.0)


def _numeric_jacobian(f, x, eps=1e-6):
    return np.stack([(f(x + e) - f(x - e)) / (2 * eps) for e in np.eye(x.size) * eps], axis=1)


@pytest.fixture(scope="module")
def truth():
    model = BallisticModel(drag_k_per_m=0.12, magnus_k=KM, table=TABLE)
    states = np.array([model.propagate_state(X0, t, LAYOUT) for t in T])
    return model, states, model.bounce_events(X0, T[-1], LAYOUT)


def _pixels(states, cams, sigma, seed):
    rng = np.random.default_rng(seed)
    uv = np.stack([c.project(states[:, :3]) for c in cams], axis=1)
    return uv + sigma * rng.standard_normal(uv.shape)


# ---------------------------------------------------------------------- the table
def test_table_level_frame_and_contact_plane():
    t = estim.Table.level(0.76, center_xy=(0.5, -0.2))
    assert np.allclose(t.normal, [0, 0, 1]) and np.allclose(t.point_m, [0.5, -0.2, 0.76])
    assert t.gap(np.array([0.5, -0.2, 0.78])) == pytest.approx(0.0)          # the centre a radius above
    assert t.on_table(np.array([0.5 + 0.76, -0.2 + 1.36, 0.78]))             # within (width, length) / 2
    assert not t.on_table(np.array([0.5 + 0.78, -0.2, 0.78]))                # past the side line
    assert not t.on_table(np.array([0.5, -0.2 + 1.38, 0.78]))                # past the end line
    assert t.corners_world().shape == (4, 3)


@pytest.mark.parametrize("normal", [(0.0, 0.0, 0.0), (np.nan, 0.0, 1.0), (np.inf, 0.0, 1.0), (0, 1), "up", (True, False, True)])
def test_table_refuses_a_bad_normal(normal):
    with pytest.raises(InvalidInputError, match="normal"):
        estim.Table(np.zeros(3), normal)


@pytest.mark.parametrize("size", [(0.0, 1.0), (-1.0, 1.0), (np.nan, 1.0), (1.0,), "big"])
def test_table_refuses_a_bad_size(size):
    with pytest.raises(InvalidInputError, match="size_m"):
        estim.Table.level(0.0, size_m=size)


def test_table_fit_recovers_a_tilted_plane():
    rng = np.random.default_rng(0)
    n = np.array([0.05, -0.02, 1.0]) / np.linalg.norm([0.05, -0.02, 1.0])
    u = np.cross(n, [1, 0, 0])
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    pts = np.array([0.1, 0.2, 0.7]) + rng.uniform(-1, 1, (50, 1)) * u + rng.uniform(-1, 1, (50, 1)) * w
    t = estim.Table.fit(pts, size_m=None)
    assert np.allclose(t.normal, n, atol=1e-9) and not t.bounded
    c = estim.Table.fit(pts + 0.02 * n, size_m=None, ball_centres=True)
    assert np.allclose(c.point_m, t.point_m, atol=1e-9)
    with pytest.raises(InsufficientDataError, match="collinear"):
        estim.Table.fit(np.outer(np.arange(5.0), [1.0, 2.0, 0.0]))
    with pytest.raises(InsufficientDataError):
        estim.Table.fit(pts[:2])


# ---------------------------------------------------------------------- the bounce models
@pytest.mark.parametrize("v, w", [((1.0, 4.0, -3.0), (0.0, 0.0, 0.0)),          # sliding
                                  ((1.0, 4.0, -3.0), (-300.0, 50.0, 30.0)),      # topspin: slip 2.3 m/s, sliding
                                  ((0.2, 0.5, -4.0), (10.0, 0.0, 5.0))])          # slow: rolling
def test_physical_bounce_jacobian_is_its_derivative(v, w):
    b = PhysicalBounce()
    v, w = np.array(v), np.array(w)
    J = b.local_jacobian(v, w, 0.02)
    Jn = _numeric_jacobian(lambda x: np.concatenate(b.local(x[:3], x[3:], 0.02)), np.concatenate([v, w]), 1e-7)
    assert np.allclose(J, Jn, atol=1e-5)


def test_physical_bounce_reverses_the_normal_velocity_and_matches_measured_tangential_factors():
    b = PhysicalBounce()
    v1, w1 = b.local(np.array([0.0, 5.0, -3.0]), np.zeros(3), 0.02)
    assert v1[2] == pytest.approx(0.89 * 3.0)
    assert 0.68 <= v1[1] / 5.0 <= 0.72          # MPI's tangential factor at its typical incidence (docs/sources.md)
    assert w1[0] < 0.0                           # friction at the foot spins the ball forward (topspin about -x)
    v2, _ = b.local(np.array([0.0, 0.5, -4.0]), np.zeros(3), 0.02)
    assert v2[1] == pytest.approx(0.6 * 0.5)     # rolling: 2/5 of the slip removed (hollow sphere)


@pytest.mark.parametrize("kw", [{"restitution": 1.2}, {"restitution": -0.1}, {"friction": -1.0},
                                {"restitution": "high"}, {"friction": np.nan}])
def test_physical_bounce_refuses_bad_constants(kw):
    with pytest.raises(InvalidInputError):
        PhysicalBounce(**kw)


def test_linear_bounce_jacobian_and_physical_form():
    b = LinearBounce.physical(0.9, 0.3)
    v, w = np.array([1.0, 4.0, -3.0]), np.array([-200.0, 50.0, 30.0])
    Jn = _numeric_jacobian(lambda x: np.concatenate(b.local(x[:3], x[3:])), np.concatenate([v, w]))
    assert np.allclose(b.local_jacobian(v, w), Jn, atol=1e-5)
    v1, _ = b.local(np.array([0.0, 5.0, -3.0]), np.zeros(3))
    assert np.allclose(v1, [0.0, 3.5, 2.7])


def test_inverse_undoes_a_sliding_bounce():
    b = PhysicalBounce()
    v, w = np.array([0.5, 4.0, -3.0]), np.array([0.0, 0.0, 10.0])    # slip 4 m/s: the friction cannot stop it
    v1, w1 = b.local(v, w, 0.02)
    v0, w0 = b.inverse_local(v1, w1, 0.02)
    assert np.allclose(v0, v, atol=1e-8) and np.allclose(w0, w, atol=1e-6)


# ---------------------------------------------------------------------- the event in the flight
def test_propagation_through_a_bounce_and_its_jacobian(truth):
    model, _, found = truth
    assert len(found) == 2                                   # two bounces in 0.75 s
    for e in found:
        assert TABLE.gap(e.z_before[:3]) == pytest.approx(0.0, abs=1e-9) and e.z_before[5] < 0 < e.z_after[5]
    _, J = model.propagate_state_jacobian(X0, 0.4, LAYOUT)
    Jn = _numeric_jacobian(lambda x: model.propagate_state(x, 0.4, LAYOUT), X0)
    assert np.abs(J - Jn).max() < 1e-5 * max(1.0, np.abs(Jn).max())
    spinless = np.concatenate([X0[:7], np.zeros(3)])          # its bounce slides: it runs backwards too
    assert model.bounce_events(spinless, 0.4, LAYOUT)
    back = model.propagate_state(model.propagate_state(spinless, 0.4, LAYOUT), -0.4, LAYOUT)
    assert np.allclose(back, spinless, atol=1e-7)


def test_batched_and_single_propagation_agree_through_bounces(truth):
    model, states, _ = truth
    xs = np.repeat(X0[None], len(T), axis=0)
    batch, Phi = model.propagate_state_jacobian_batch(xs, T, LAYOUT)
    assert np.allclose(batch, states, atol=1e-8)
    assert np.allclose(Phi[40], model.propagate_state_jacobian(X0, T[40], LAYOUT)[1], atol=1e-6)


def test_the_flight_without_its_jacobian_is_the_same_map_bit_for_bit(truth):
    """The start's fit through the bounce scores its trial steps without the Jacobian and takes
    them with it (`init_bounce._levenberg`): both must be one map, to the last bit, forwards
    through both bounces and backwards through them from after the second, at uneven times, with a
    learned bounce as with the physical one."""
    model, _, _ = truth
    t = np.array([0.0, 0.013, 0.05, -0.031, 0.2, 0.21, 0.333, -0.12, 0.52, 0.7])
    learned = model.with_table(estim.Table.level(0.76, bounce=LinearBounce.physical(0.9, 0.4)))
    for m in (model, learned):
        assert len(m.bounce_events(X0, 0.7, LAYOUT)) == 2
        after = m.propagate_state(X0, 0.7, LAYOUT)
        assert len(m.bounce_events(after, -0.7, LAYOUT)) == 2                  # back through both
        for x, times in ((X0, t), (after, t - 0.7)):
            with_jacobian, Phi = m.trajectory(x, times, LAYOUT)
            assert Phi is not None
            np.testing.assert_array_equal(m.trajectory(x, times, LAYOUT, jacobian=False)[0], with_jacobian)


def test_a_ball_past_the_edge_falls_through_and_a_high_ball_never_bounces():
    model = BallisticModel(table=TABLE)
    x_edge = np.array([0.0, 1.2, 1.0, 0.0, 3.0, 0.0])        # lands beyond the end line
    assert model.bounce_events(x_edge, 1.0) == []
    assert model.propagate_state(x_edge, 1.0)[2] < TABLE.point_m[2]
    x_up = np.array([0.0, 0.0, 3.0, 0.0, 0.0, 5.0])          # up and back down within 0.2 s: above the table
    assert model.bounce_events(x_up, 0.2) == []


def test_the_contact_time_lies_on_the_discrete_map():
    model = BallisticModel(table=TABLE)
    x = np.array([0.0, 0.0, 1.0, 0.0, 1.0, 0.0])
    e = model.bounce_events(x, 0.5)[0]
    free = BallisticModel()
    assert TABLE.gap(free.propagate_state(x, e.t_rel_s)[:3]) == pytest.approx(0.0, abs=1e-7)


# ---------------------------------------------------------------------- estimators through the bounce
@pytest.mark.parametrize("method", ["ekf", "ukf", "gtsam"])
def test_two_cameras_batch_through_two_bounces(truth, method):
    _, states, found = truth
    uv = _pixels(states, CAMS, 0.5, 1)
    est = estim.estimate_ballistic(estim.Rig(list(CAMS)), estim.PixelTrack(T, uv), method, sigma_px=0.5,
                                   drag="estimate", spin="estimate", magnus_k=KM, bounce=TABLE, prior=PRIOR)
    assert est.method == f"{method}_drag_spin_bounce"
    err = np.array([np.linalg.norm(est.state_at(t)[0][:3] - s[:3]) for t, s in zip(T, states)])
    assert err.max() < 0.01                                   # both sides of both bounces (anchors)
    assert len(est.bounces) >= 2
    for b, e in zip(est.bounces, found):
        assert abs(b.t_s - e.t_rel_s) < 2e-3 and np.linalg.norm(b.p_world - e.z_before[:3]) < 0.01
        assert np.isfinite(b.cov_p).all() and b.var_t_s2 > 0
    assert estim.estimate_ballistic(estim.Rig(list(CAMS)), estim.PixelTrack(T, uv), est.method, sigma_px=0.5,
                                    magnus_k=KM, bounce=TABLE, prior=PRIOR).method == est.method


@pytest.mark.parametrize("method", ["ukf", "isam2", "fixed_lag"])
def test_online_through_the_bounce(truth, method):
    _, states, _ = truth
    uv = _pixels(states, CAMS, 0.5, 2)
    tracker = estim.OnlineTracker(estim.Rig(list(CAMS)), method, sigma_px=0.5, drag="estimate", spin="estimate",
                                  magnus_k=KM, bounce=TABLE, prior=PRIOR)
    errs = []
    for t, z, s in zip(T, uv, states):
        est = tracker.update(t, z)
        if est is not None:
            errs.append(np.linalg.norm(est.p_world - s[:3]))
    assert len(errs) > 100 and max(errs[20:]) < 0.01
    assert len(est.anchors) == 2                               # the state before each bounce it saw
    assert np.linalg.norm(est.state_at(0.1)[0][:3] - states[15, :3]) < 0.01


def test_one_camera_batch_is_near_its_bound(truth):
    _, states, _ = truth
    rig = estim.Rig([CAMS[0]])
    bound = estim.crlb_track(rig, T, X0[:6], 1.0, drag_k_per_m=0.12, estimate_drag=True, spin_radps=X0[7:],
                             magnus_k=KM, estimate_spin=True, table=TABLE, prior=PRIOR)
    uv = _pixels(states, [CAMS[0]], 1.0, 3)
    est = estim.estimate_ballistic(rig, estim.PixelTrack(T, uv), "gtsam", sigma_px=1.0, drag="estimate",
                                   spin="estimate", magnus_k=KM, bounce=TABLE, prior=PRIOR)
    err = np.array([est.state_at(t)[0][:3] - s[:3] for t, s in zip(T, states)])
    rmse = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
    assert rmse < 2.0 * bound.rmse_m                           # one camera: gravity and the table fix the depth


def test_a_track_that_starts_after_the_bounce(truth):
    _, states, found = truth
    late = T > found[0].t_rel_s + 0.01
    uv = _pixels(states[late], CAMS, 0.5, 4)
    est = estim.estimate_ballistic(estim.Rig(list(CAMS)), estim.PixelTrack(T[late], uv), "gtsam", sigma_px=0.5,
                                   drag="estimate", spin="estimate", magnus_k=KM, bounce=TABLE, prior=PRIOR)
    assert np.linalg.norm(est.p_world - states[-1, :3]) < 0.01
    assert all(b.t_s > T[late][0] for b in est.bounces)      # the bounce before the track is not claimed


def test_a_camera_that_sees_the_ball_only_after_the_bounce(truth):
    _, states, found = truth
    uv = _pixels(states, CAMS, 0.5, 5)
    uv[T < found[0].t_rel_s, 1] = np.nan
    est = estim.estimate_ballistic(estim.Rig(list(CAMS)), estim.PixelTrack(T, uv), "gtsam", sigma_px=0.5,
                                   drag="estimate", spin="estimate", magnus_k=KM, bounce=TABLE, prior=PRIOR)
    assert np.linalg.norm(est.state_at(0.1)[0][:3] - states[15, :3]) < 0.02


def test_the_crossing_after_the_bounce(truth):
    model, states, found = truth
    plane = estim.Plane(np.array([0.0, 0.5, 0.0]), np.array([0.0, 1.0, 0.0]))
    uv = _pixels(states, CAMS, 0.5, 6)
    cut = T < found[0].t_rel_s + 0.05
    est = estim.estimate_ballistic(estim.Rig(list(CAMS)), estim.PixelTrack(T[cut], uv[cut]), "gtsam", sigma_px=0.5,
                                   drag="estimate", spin="estimate", magnus_k=KM, bounce=TABLE, prior=PRIOR)
    c = est.crossing(plane)
    true_c = estim.ballistic.crossing.crossing_of_state(model, 0.0, X0, np.zeros((10, 10)), plane)
    assert c.t_s > found[0].t_rel_s and np.linalg.norm(c.p_world - true_c.p_world) < 0.01


def test_bad_bounce_arguments(truth):
    _, states, _ = truth
    rig = estim.Rig(list(CAMS))
    track = estim.PixelTrack(T, _pixels(states, CAMS, 0.5, 7))
    with pytest.raises(InvalidInputError, match="estim.Table"):
        estim.estimate_ballistic(rig, track, "gtsam", sigma_px=0.5, bounce=0.76)
    with pytest.raises(InvalidInputError, match="bounce=estim.Table"):
        estim.estimate_ballistic(rig, track, "gtsam_bounce", sigma_px=0.5)
    with pytest.raises(InvalidInputError, match="linear"):
        estim.estimate_ballistic(rig, track, "kf", sigma_px=0.5, bounce=TABLE)
    with pytest.raises(InvalidInputError, match="table"):
        BallisticModel(table="table")
    with pytest.raises(InvalidInputError, match="table"):
        estim.crlb_track(rig, T, X0[:6], 0.5, table=1.0)


def test_names_round_trip_with_bounce():
    for name in ("ukf_drag_spin_bounce", "gtsam_bounce", "isam2_drag_bounce"):
        spec = estim.ballistic.registry.parse(name)
        assert spec.bounce and spec.name == name
    with pytest.raises(InvalidInputError):
        estim.ballistic.registry.parse("kf_bounce")


def test_crlb_track_shrinks_with_more_cameras(truth):
    kw = {"drag_k_per_m": 0.12, "estimate_drag": True, "spin_radps": X0[7:], "magnus_k": KM, "estimate_spin": True,
          "table": TABLE, "prior": PRIOR}
    one = estim.crlb_track(estim.Rig([CAMS[0]]), T, X0[:6], 1.0, **kw)
    two = estim.crlb_track(estim.Rig(list(CAMS)), T, X0[:6], 1.0, **kw)
    assert two.rmse_m < one.rmse_m and one.cov_p.shape == (len(T), 3, 3)
    assert np.allclose(one.p_world[10], truth[1][10, :3])
    with pytest.raises(InvalidInputError):
        estim.crlb_track(estim.Rig(list(CAMS)), T[::-1], X0[:6], 1.0, **kw)


def test_event_step_reports_no_event_in_free_flight():
    z = np.array([0.0, 0.0, 2.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    _, J, e = events.step(z, 0.01, TABLE, jacobian=True)
    assert e is None and J.shape == (10, 10)


@pytest.mark.slow
def test_the_restitution_is_estimated_with_its_prior(truth):
    _, states, found = truth
    cut = T < found[0].t_rel_s + 0.1
    uv = _pixels(states[cut], CAMS, 0.5, 8)
    table = estim.Table.level(0.76, bounce=PhysicalBounce("estimate", restitution_mean=0.85, restitution_std=0.05))
    est = estim.estimate_ballistic(estim.Rig(list(CAMS)), estim.PixelTrack(T[cut], uv), "gtsam", sigma_px=0.5,
                                   drag="estimate", spin="estimate", magnus_k=KM, bounce=table, prior=PRIOR)
    e, s = est.info["restitution"], est.info["restitution_std"]
    assert abs(e - 0.89) < 4 * s + 2e-3 and 0 < s < 0.05        # pulled from the prior's 0.85 to the truth
    assert est.model.table.bounce.restitution == pytest.approx(e)
    with pytest.raises(InvalidInputError, match="batch smoother"):
        estim.OnlineTracker(estim.Rig(list(CAMS)), "ukf", sigma_px=0.5, bounce=table)
    with pytest.raises(InvalidInputError, match="gtsam"):
        estim.estimate_ballistic(estim.Rig(list(CAMS)), estim.PixelTrack(T[cut], uv), "ukf", sigma_px=0.5,
                                 bounce=table)
    with pytest.raises(InvalidInputError, match="restitution"):
        PhysicalBounce("fit")


def test_a_dense_batch_starts_from_every_third_frame_and_ends_where_the_full_start_ends(monkeypatch):
    """One camera at 250 Hz (the flight of `estim bench bounce`): the start through the bounce is
    fitted to every third frame (one RK4 step each), the graph to all 150; started from the fit
    to every frame, it ends at the same solution."""
    from estim.ballistic import init_bounce
    from estim.bench import bounce as bench

    from estim.ballistic.sensors.base import Frame

    frames = [Frame(0.004 * i, np.zeros(2)) for i in range(150)]
    assert init_bounce.thinned(frames, 0.015) == frames[::3] + [frames[149]]       # 12 ms apart, and the last
    assert init_bounce.thinned(frames[:148], 0.015)[-1] is frames[147]
    assert init_bounce.thinned(frames, 0.006) == frames                           # 120 Hz and slower: all
    rig = estim.Rig(bench.CAMERAS[:1])
    track = bench._track(bench.CAMERAS[:1], 250.0, 150, 1.0)
    fast = estim.estimate_ballistic(rig, track, "gtsam", **bench._options(1.0))
    monkeypatch.setattr(init_bounce, "thinned", lambda frames, max_step_s: frames)
    full = estim.estimate_ballistic(rig, track, "gtsam", **bench._options(1.0))
    assert not fast.flags and not full.flags
    np.testing.assert_allclose(fast.mean[:6], full.mean[:6], atol=1e-5)
    np.testing.assert_allclose(fast.cov[:6, :6], full.cov[:6, :6], rtol=1e-3, atol=1e-12)
