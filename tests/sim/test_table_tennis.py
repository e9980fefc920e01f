"""Table tennis in the simulator: the scenarios, the table and net, strokes that bounce once on
the far half, the bounce against estim.PhysicalBounce, the cameras, rendered detections."""

from __future__ import annotations

import copy
import math
import warnings

import numpy as np
import pytest

import estim
from estim.ballistic.motion.bounce import PhysicalBounce
from sim.analytic import track_from_images, visible_projection
from sim.generate import iter_throws, make_dataset, throw_rngs
from sim.scenario import load_scenario, parse_scenario
from sim.table_tennis import TableSpec, TableTennisWorld, table_tennis_ball
from sim.table_tennis.bounce_check import compare_bounces
from sim.table_tennis.truth import TableTennisThrow

NAMES = ("table_tennis", "table_tennis_1cam", "table_tennis_3cam", "table_tennis_1cam_25hz",
         "table_tennis_1cam_25hz_side", "table_tennis_1cam_25hz_corner")
HALF_LENGTH, HALF_WIDTH = 1.37, 0.7625


@pytest.fixture(scope="module")
def flights():
    """Three seeded analytic strokes of table_tennis (about 0.5 s)."""
    return list(iter_throws(load_scenario("table_tennis"), 5, 3, "analytic"))


# ---------------------------------------------------------------------- scenarios
@pytest.mark.parametrize("name, n_cams, rate_hz, sigma", [
    ("table_tennis", 2, 150.0, 0.5), ("table_tennis_1cam", 1, 120.0, 1.0), ("table_tennis_3cam", 3, 180.0, 0.5),
    ("table_tennis_1cam_25hz", 1, 25.0, 2.0), ("table_tennis_1cam_25hz_side", 1, 25.0, 2.0),
    ("table_tennis_1cam_25hz_corner", 1, 25.0, 2.0)])
def test_the_table_tennis_scenarios_load_with_their_table(name, n_cams, rate_hz, sigma):
    s = load_scenario(name)
    assert len(s.cameras) == n_cams and s.rate_hz == pytest.approx(rate_hz) and s.noise.sigma_px == sigma
    table = s.table
    assert isinstance(table, estim.Table) and table.size_m == (2.74, 1.525) and table.ball_radius_m == 0.02
    np.testing.assert_allclose(table.point_m, [0.0, 0.0, 0.76])
    np.testing.assert_allclose(table.axes, np.eye(3), atol=1e-12)  # table frame = world lifted by 0.76 m
    assert table.bounce == PhysicalBounce(0.89, 0.25)
    assert s.table_spec.net_height_m == 0.1525
    np.testing.assert_allclose(s.catch_plane.normal, [0.0, 1.0, 0.0])
    assert s.catch_plane.point[1] == pytest.approx(1.67)
    assert s.ball.diameter_m == 0.04 and s.ball.mass_kg == 0.0027
    assert 0.11 <= s.ball.drag_k_per_m <= 0.14
    r = s.ball.radius_m  # k_M = rho A r / (2 m), the derivation of tennis_topspin.toml
    assert s.ball.magnus_k == pytest.approx(s.ball.air_density_kgpm3 * s.ball.area_m2 * r / (2 * s.ball.mass_kg),
                                            rel=1e-3)
    if "25hz" in name:
        assert s.n_frames == 28


def test_old_scenarios_have_no_table_and_draw_what_they_drew():
    s = load_scenario("tennis_topspin")
    assert s.table is None and s.table_spec is None
    a, b = throw_rngs(3, 1)[0].release, throw_rngs(3, 1)[0].release
    p0, v0, spin = s.throw.sample_release(a)
    p0b, v0b = s.throw.sample(b)
    np.testing.assert_array_equal(p0, p0b)
    np.testing.assert_array_equal(v0, v0b)
    np.testing.assert_array_equal(spin, s.throw.sample_spin(b))


def test_catch_plane_keys():
    data = copy.deepcopy(load_scenario("table_tennis").raw)
    data["catch"] = {"plane_point_m": [0.0, 1.67, 0.0], "plane_normal": [0.0, 2.0, 0.0]}
    s = parse_scenario(data, "x.toml")
    np.testing.assert_allclose(s.catch_plane.normal, [0.0, 1.0, 0.0])
    data["catch"] = {"plane_x_m": 1.0, "plane_y_m": 1.67}
    with pytest.raises(estim.ScenarioError, match=r"catch.plane_x_m and plane_y_m are both given"):
        parse_scenario(data, "x.toml")
    data = copy.deepcopy(load_scenario("table_tennis").raw)
    data["throw"]["elevation_deg"] = 10.0
    with pytest.raises(estim.ScenarioError, match=r"throw.elevation_deg is not used with a \[table\]"):
        parse_scenario(data, "x.toml")
    data = copy.deepcopy(load_scenario("table_tennis").raw)
    data["throw"]["aim_m"] = [0.0, -0.5]
    with pytest.raises(estim.ScenarioError, match=r"throw.aim_m must be a point of the far half"):
        parse_scenario(data, "x.toml")
    # one camera is for table scenarios only (the old message stays for the rest)
    one = copy.deepcopy(load_scenario("lund2002").raw)
    one["cameras"] = one["cameras"][:1]
    with pytest.raises(estim.ScenarioError, match=r"cameras must be 2 to 16 \[\[cameras\]\] tables, got 1"):
        parse_scenario(one, "x.toml")


# ---------------------------------------------------------------------- the world
def test_table_top_and_net_are_collision_bodies():
    with TableTennisWorld(table_tennis_ball(), TableSpec()) as world:
        c = world.client
        top = c.getCollisionShapeData(world.table_id, -1)[0]
        net = c.getCollisionShapeData(world.net_id, -1)[0]
        assert top[2] == 3 and net[2] == 3  # GEOM_BOX, full extents
        np.testing.assert_allclose(np.array(top[3]), [1.525, 2.74, 0.03])
        np.testing.assert_allclose(np.array(net[3])[[0, 2]], [1.525 + 2 * 0.1525, 0.1525])
        hit = c.rayTest([0.3, -0.5, 0.85], [0.3, 0.5, 0.85])[0]   # across the net, under its top
        assert hit[0] == world.net_id and abs(hit[3][1]) < 0.003
        hit = c.rayTest([0.3, 0.5, 2.0], [0.3, 0.5, 0.0])[0]      # down onto the playing surface
        assert hit[0] == world.table_id and hit[3][2] == pytest.approx(0.76, abs=1e-6)
        # a ball flying low into the net is stopped by it (Bullet's contact)
        f = world.throw([0.0, -0.6, 0.84], [0.0, 6.0, 0.0], 0.01, 30, render=False)
        assert f.hit_net and np.nanmax(f.p_world[:, 1]) < 0.05


def test_seeded_strokes_bounce_once_on_the_far_half_and_reach_the_hitting_plane(flights):
    s = load_scenario("table_tennis")
    for th in flights:
        assert isinstance(th, TableTennisThrow) and len(th.bounces) == 1 and not th.hit_net
        b = th.bounces[0]
        assert 0.0 < b.p_world[1] <= HALF_LENGTH and abs(b.p_world[0]) <= HALF_WIDTH
        assert b.p_world[2] == pytest.approx(0.78, abs=1e-9)                # centre on the contact plane
        assert b.v_in[2] < 0.0 < b.v_out[2]
        np.testing.assert_array_equal(b.w_in, th.spin_radps)               # spin constant in flight
        np.testing.assert_allclose(b.w_out, b.w_in + 1.5 / 0.02 * np.cross([0, 0, -1.0], b.v_out - b.v_in),
                                   atol=1e-9)                               # eq. (3): the friction impulse's torque
        assert math.isfinite(th.t_plane_s) and th.t_plane_s > b.t_s
        assert th.p_plane_world[1] == pytest.approx(1.67) and th.p_plane_world[2] > 0.78
        assert th.t_plane_s <= th.t_s[-1]
        assert np.isfinite(th.p_world_true).all()                          # the floor bounces the ball too
        t_floor = th.floor_bounces[0].t_s if th.floor_bounces else np.inf
        assert t_floor > th.t_plane_s
        before, after = th.t_s < b.t_s, (th.t_s > b.t_s) & (th.t_s < t_floor)
        np.testing.assert_array_equal(th.spin_world_true[before], np.broadcast_to(b.w_in, (before.sum(), 3)))
        np.testing.assert_allclose(th.spin_world_true[after], np.broadcast_to(b.w_out, (after.sum(), 3)))
        k = int(np.flatnonzero(before)[-1])                                 # the frames around the bounce
        assert th.v_world_true[k, 2] < 0.0 < th.v_world_true[k + 1, 2]
        assert (s.table.gap(th.p_world_true[: k + 2]) > -1e-9).all()         # never inside the table
    assert np.std([th.spin_radps for th in flights], axis=0).min() > 0.0    # spin drawn per axis


def test_the_world_flies_the_aiming_model_and_bounces_where_it_aimed(flights):
    s = load_scenario("table_tennis")
    rng = throw_rngs(5, 3)[0].release
    p0, v0, spin = s.throw.sample_release(rng)
    np.testing.assert_array_equal(p0, flights[0].p0_world)
    out = s.throw.outcome(p0, v0, spin)
    b = flights[0].bounces[0]
    assert out.ok and abs(out.t_bounce_s - b.t_s) < 1e-4
    assert np.linalg.norm(out.p_bounce_world - b.p_world) < 1e-3
    assert abs(out.t_plane_s - flights[0].t_plane_s) < 2e-4


def test_the_world_bounce_is_physical_bounce_and_bullets_own_contact_is_not():
    for c in compare_bounces():   # none, top, back, side and mixed spins, measured at the physics rate
        assert c.dv_rel < 1e-4 and c.dw_radps < 0.05, c
    native = compare_bounces(native=True)
    assert max(c.dv_rel for c in native) > 0.03          # why the world applies the model (world.py)


def test_the_ball_stays_in_every_image_to_the_hitting_plane():
    for name in NAMES:
        s = load_scenario(name)
        seen = []
        for th in iter_throws(s, 11, 6, "analytic"):
            upto = th.t_s <= th.t_plane_s
            for cam in s.cameras:
                seen.append(np.isfinite(visible_projection(cam, th.p_world_true[upto])[:, 0]).mean())
        assert min(seen) >= 0.95, (name, min(seen))


def test_a_dataset_keeps_the_bounce_truth(tmp_path):
    ds = make_dataset(load_scenario("table_tennis"), seed=5, n_throws=2, mode="analytic")
    truth = ds.metadata["table_tennis"]
    assert truth["table"]["restitution"] == 0.89 and len(truth["throws"]) == 2
    assert truth["throws"][0]["bounces"][0]["t_s"] == ds.throws[0].t_bounce_s
    back = estim.io.load_dataset(estim.io.save_dataset(ds, tmp_path / "tt.npz"))
    assert back.metadata["table_tennis"]["throws"][1]["t_plane_s"] == pytest.approx(ds.throws[1].t_plane_s)


# ---------------------------------------------------------------------- rendering
def _rendered_track(s, th, frames: np.ndarray) -> estim.PixelTrack:
    """The ball of flight `th` placed at `frames` in the pybullet world of scenario `s`, rendered by
    its cameras and detected as the scenario detects it."""
    with TableTennisWorld(s.ball, s.table_spec, s.rig, lighting=s.render.lighting) as world:
        images = []
        for k in frames:
            world.place_ball(th.p_world_true[k])
            images.append(world.render_frame())
    return track_from_images(np.stack(images), th.t_s[frames], s.ball.rgb, mode=s.render.detection)


def test_rendered_detections_are_the_projections(flights):
    s = load_scenario("table_tennis")
    th = flights[0]
    frames = np.linspace(0, int(th.t_plane_s * s.rate_hz), 6).astype(int)
    track = _rendered_track(s, th, frames)
    proj = np.stack([visible_projection(cam, th.p_world_true[frames]) for cam in s.cameras], axis=1)
    err = np.linalg.norm(track.uv_px - proj, axis=-1)
    assert np.isfinite(err).all() and err.max() < 1.5, err


def test_the_broadcast_camera_finds_the_ball_in_its_rendered_flight():
    s = load_scenario("table_tennis_1cam_25hz").with_noise(sigma_px=0.0)
    th = make_dataset(s, seed=2, n_throws=1, mode="render").throws[0]
    upto = th.t_s <= th.t_plane_s
    proj = visible_projection(s.cameras[0], th.p_world_true)
    err = np.linalg.norm(th.uv_px[:, 0] - proj, axis=-1)[upto]
    assert np.isfinite(err).mean() >= 0.95 and np.nanmax(err) < 2.0, err


RENDERED_FRAMES = 10      # per scenario, spread over the flight to the hitting plane


@pytest.mark.parametrize("name", NAMES)
def test_every_table_tennis_scenario_renders_and_detects(name):
    """Every camera of every scenario finds the ball in pybullet's images over the whole flight
    (frames spread from the release to the hitting plane, each camera's lighting and detection;
    rendering every frame of each scenario took about 4 minutes, and the dataset's render path is
    held by the broadcast camera's test above)."""
    s = load_scenario(name)
    th = next(iter_throws(s, 1, 1, "analytic"))
    last = int(np.flatnonzero(th.t_s <= th.t_plane_s)[-1])
    frames = np.unique(np.linspace(0, last, RENDERED_FRAMES).astype(int))
    track = _rendered_track(s, th, frames)
    for i, cam in enumerate(s.cameras):
        err = np.linalg.norm(track.uv_px[:, i] - visible_projection(cam, th.p_world_true[frames]), axis=-1)
        assert np.isfinite(err).sum() >= len(frames) - 1 and np.nanmax(err) < 2.0, (name, cam.name, err)


@pytest.mark.parametrize("name, index", [("table_tennis_1cam_25hz_corner", 36), ("table_tennis_1cam_25hz", 46)])
def test_a_25hz_batch_cut_two_frames_after_its_bounce_finds_the_bounce_from_its_first_start(name, index):
    """One camera at 25 Hz, the frames up to 100 ms after the bounce: two or three after it. These
    flights once started from a free flight (the crossing 25 m and 1 m off, flagged only), then
    needed the restart from a bounce two frames from the end. Since the start's gate counts the
    priors' rows in its degrees of freedom and keeps the best-fitting bounce candidate
    (`init_bounce._passes`, `_search`), the first start finds the bounce: converged, no restart,
    the crossing where the world's is. (The restart itself is held by the wrong-basin test below.)"""
    from sim.table_tennis.compare import estimator_options

    s = load_scenario(name)
    th = next(iter_throws(s, 0, index + 1, "analytic", throw_indices=[index]))
    t, z = np.asarray(th.t_s), np.asarray(th.track.uv_px)
    cut = t <= th.t_bounce_s + 0.1
    assert (t[cut] > th.t_bounce_s).sum() in (2, 3)
    est = estim.estimate_ballistic(s.rig, estim.PixelTrack(t[cut], z[cut]), "gtsam_drag_spin_bounce",
                                   **estimator_options(s))
    assert "not_converged" not in est.flags and est.info["reinitialised"] == 0
    assert any(abs(b.t_s - th.t_bounce_s) < 0.02 for b in est.bounces)
    c = est.crossing(s.catch_plane)
    assert np.linalg.norm(c.p_world - th.p_plane_world) < 0.15


def test_a_start_that_grazes_the_table_is_checked_against_the_start_from_the_bounce():
    """Behind the end, cut 100 ms after its bounce (two frames after it): no candidate with three
    frames on each side; the one fit found, carried back, grazes the table before the second frame
    (a phantom bounce at the start and the real one 24 ms early: the crossing 0.19 m off, NEES 15).
    Such a start is solved again from the start that allows a bounce two frames from the end, and
    the better fit kept: the crossing within 0.1 m, its NEES a few."""
    from sim.table_tennis.compare import estimator_options

    s = load_scenario("table_tennis_1cam_25hz")
    th = next(iter_throws(s, 0, 37, "analytic", throw_indices=[36]))
    t, z = np.asarray(th.t_s), np.asarray(th.track.uv_px)
    cut = t <= th.t_bounce_s + 0.1
    est = estim.estimate_ballistic(s.rig, estim.PixelTrack(t[cut], z[cut]), "gtsam_drag_spin_bounce",
                                   **estimator_options(s))
    assert est.info["reinitialised"] == 1 and not est.flags
    assert [abs(b.t_s - th.t_bounce_s) < 0.02 for b in est.bounces] == [True]
    c = est.crossing(s.catch_plane)
    err = c.p_world - th.p_plane_world
    assert np.linalg.norm(err) < 0.1 and err @ np.linalg.pinv(c.cov_p) @ err < 6.0


def test_a_25hz_batch_that_settles_in_a_wrong_basin_is_solved_again_from_the_bounce():
    """The broadcast camera losing 15 % of its frames: one flight cut 100 ms after its bounce (two
    frames seen after it) converged to a fit 10^7 beyond its degrees of freedom, flagged
    inconsistent, with a crossing 0.89 m off and a 3 cm sigma (NEES ~950). Solved again from the
    start through the bounce: consistent, the crossing within a few centimetres."""
    from sim.table_tennis.compare import estimator_options

    raw = copy.deepcopy(load_scenario("table_tennis_1cam_25hz").raw)
    raw["noise"]["dropout_probability"] = 0.15
    s = parse_scenario(raw, "dropout.toml")
    th = next(iter_throws(s, 0, 30, "analytic", throw_indices=[10]))
    t, z = np.asarray(th.t_s), np.asarray(th.track.uv_px)
    cut = t <= th.t_bounce_s + 0.1
    est = estim.estimate_ballistic(s.rig, estim.PixelTrack(t[cut], z[cut]), "gtsam_drag_spin_bounce",
                                   **estimator_options(s))
    assert "inconsistent" not in est.flags and "not_converged" not in est.flags and est.info["reinitialised"] == 1
    c = est.crossing(s.catch_plane)
    err = c.p_world - th.p_plane_world
    assert np.linalg.norm(err) < 0.1
    assert err @ np.linalg.pinv(c.cov_p) @ err < 20.0


def _side_view_with_outliers():
    raw = copy.deepcopy(load_scenario("table_tennis_1cam_25hz_side").raw)
    raw["noise"]["outlier_probability"] = 0.03
    return parse_scenario(raw, "outliers.toml")


def test_a_batch_whose_solution_has_no_covariance_is_a_clear_error(monkeypatch):
    """The side broadcast camera with 3 % gross outliers, a Cauchy kernel, and the start through the
    bounce as it was before it left suspect frames out (a false detection just after the bounce
    among its frames) and before its gate counted the priors' rows (its dof the observations less
    all 10 estimated parameters): the solve of one flight ends where gtsam cannot compute the
    covariance (IndeterminateLinearSystemException, a raw RuntimeError from gtsam). Now a
    ConvergenceError that says so."""
    from estim.ballistic import init_bounce
    from sim.table_tennis.compare import estimator_options

    monkeypatch.setattr(init_bounce, "suspect_frames", lambda t_s, uv_px, sigma_px: np.zeros(len(t_s), bool))
    monkeypatch.setattr(init_bounce, "STATE_DOF", 10)
    s = _side_view_with_outliers()
    th = next(iter_throws(s, 0, 12, "analytic", throw_indices=[3]))
    t, z = np.asarray(th.t_s), np.asarray(th.track.uv_px)
    full = t <= th.t_plane_s
    with np.errstate(all="ignore"), pytest.raises(estim.ConvergenceError, match="covariance cannot be computed"):
        estim.estimate_ballistic(s.rig, estim.PixelTrack(t[full], z[full]), "gtsam_drag_spin_bounce",
                                 robust="cauchy", **estimator_options(s))


@pytest.mark.parametrize("index, frame", [(3, 9), (7, 0), (8, 10)])
@pytest.mark.parametrize("robust", ["huber", "cauchy"])
def test_one_false_detection_no_longer_moves_the_one_camera_flight(index, frame, robust):
    """The side broadcast camera with 3 % gross outliers: one false detection (367-567 px off) just
    after the bounce or at the first frame. Before, the start through the bounce fitted it: the
    flights came out 3-6 m off (one unflagged), or the covariance could not be computed. Now
    the search leaves the suspect frame out: the flight within 20 cm of the world's over its
    frames (the same flights without outliers: 5-14 cm), the frame refused."""
    from estim.ballistic.image_outliers import suspect_frames
    from sim.table_tennis.compare import estimator_options

    s = _side_view_with_outliers()
    th = next(iter_throws(s, 0, 12, "analytic", throw_indices=[index]))
    t, z = np.asarray(th.t_s), np.asarray(th.track.uv_px)
    full = t <= th.t_plane_s
    off = np.linalg.norm(z[full, 0] - visible_projection(s.cameras[0], th.p_world_true[full]), axis=-1)
    assert np.flatnonzero(off > 50.0).tolist() == [frame]            # the one false detection
    assert suspect_frames(t[full], z[full, 0], 2.0)[frame]
    with np.errstate(all="ignore"):
        est = estim.estimate_ballistic(s.rig, estim.PixelTrack(t[full], z[full]), "gtsam_drag_spin_bounce",
                                       robust=robust, **estimator_options(s))
    p = np.array([est.state_at(float(ti))[0][:3] for ti in t[full]])
    assert np.linalg.norm(p - th.p_world_true[full], axis=1).mean() < 0.2
    assert not set(est.flags) & {"inconsistent", "not_converged", "many_outliers"}
    assert est.info["outliers_rejected"] == 1           # the one detection, counted once


def test_the_comparison_passes_the_kernel_to_the_batch_and_the_outliers_to_the_scenario(tmp_path):
    """`estim compare ... --outlier-probability P --robust huber`: the scenario's detections get the
    outliers, the batch estimator the kernel (its flight then holds no flagged detection)."""
    import json

    from estim.ballistic import registry
    from estim_cli import main
    from sim.table_tennis.compare import _run

    s = _side_view_with_outliers()
    th = next(iter_throws(s, 0, 12, "analytic", throw_indices=[8]))
    t, z = np.asarray(th.t_s), np.asarray(th.track.uv_px)
    full = t <= th.t_plane_s
    with np.errstate(all="ignore"):
        plain = _run(registry.parse("gtsam_drag_spin_bounce"), s, t[full], z[full])[0]
        robust = _run(registry.parse("gtsam_drag_spin_bounce", robust="huber"), s, t[full], z[full])[0]
    assert "outliers" in plain.flags and "outliers" not in robust.flags
    out = tmp_path / "c.json"
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)        # (a diverging start on wild data is refused quietly)
        assert main(["compare", "table_tennis_1cam_25hz_side", "--throws", "1", "--analytic", "--outlier-probability",
                     "1", "--robust", "huber", "--estimators", "gtsam_drag_spin_bounce", "--quiet", "--json",
                     str(out)]) == 0
    row = json.loads(out.read_text())["estimators"]["gtsam_drag_spin_bounce"]
    assert row["n_failed"] == 1          # every detection false: the comparison saw them
