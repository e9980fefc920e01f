"""Scenarios with three cameras and with spin: the rig, datasets that round-trip, the Magnus world
against the estimators' model, the built-in lund2002_3cam and tennis_topspin, and `estim compare`."""

from __future__ import annotations

import copy
import math
import tomllib

import numpy as np
import pytest

import estim
from estim.ballistic.crossing import crossing_of_state
from estim.io import load_dataset, save_dataset
from sim.aiming import disc_margin_px
from estim_cli import main
from sim.generate import iter_throws, make_dataset
from sim.robot import inverse_kinematics, lund2002_T_world_base
from sim.scenario import builtin_scenarios, load_scenario, parse_scenario
from sim.world import BallSpec, ThrowWorld

G = 9.82
PERIOD_S = 0.03
TENNIS_K_M = 1.24e-3


def _nominal_positions(scenario) -> np.ndarray:
    p0, v0 = scenario.throw.nominal()
    t = scenario.frame_times_s[:, None]
    return p0 + v0 * t + 0.5 * np.array([0.0, 0.0, -scenario.g]) * t**2


def _topspin_axis(scenario) -> np.ndarray:
    """e_z x d for the nominal horizontal throw direction d: topspin."""
    _, v0 = scenario.throw.nominal()
    d = np.array([v0[0], v0[1], 0.0]) / np.linalg.norm(v0[:2])
    return np.cross([0.0, 0.0, 1.0], d)


# ---------------------------------------------------------------------- three cameras
def test_lund2002_3cam_is_the_thesis_rig_plus_a_camera_that_sees_the_whole_throw():
    s, base = load_scenario("lund2002_3cam"), load_scenario("lund2002")
    assert {"lund2002_3cam", "tennis_topspin"} <= set(builtin_scenarios())
    assert type(s.rig) is estim.Rig and s.rig.n_cameras == 3 and s.noise.sigma_px == 0.5
    assert type(base.rig) is estim.StereoRig
    for cam, ref in zip(s.cameras[:2], base.cameras):
        np.testing.assert_array_equal(cam.K, ref.K)
        np.testing.assert_array_equal(cam.T_world_cam, ref.T_world_cam)
    third = s.cameras[2]
    assert third.size_px == (320, 240) and third.c_world[2] > 3.0  # above the throw, to its side
    assert disc_margin_px(third, _nominal_positions(s), s.ball.radius_m).min() >= 30.0


def test_three_camera_datasets_analytic_and_rendered_round_trip(tmp_path):
    s = load_scenario("lund2002_3cam")
    analytic = make_dataset(s, seed=3, n_throws=2, mode="analytic")
    rendered = make_dataset(s, seed=3, n_throws=1, mode="render", keep_images=True)
    assert analytic.throws[0].uv_px.shape == (20, 3, 2)
    assert rendered.throws[0].images.shape == (20, 3, 240, 320, 3)
    track = rendered.throws[0].track
    assert type(track) is estim.PixelTrack and track.n_cameras == 3 and track.both_detected.all()
    # the same noise draws: the rendered centroids are the projections to a fraction of a pixel
    assert np.abs(rendered.throws[0].uv_px - analytic.throws[0].uv_px).max() < 0.5
    for ds, name in ((analytic, "a.npz"), (rendered, "r.npz")):
        back = load_dataset(save_dataset(ds, tmp_path / name))
        assert type(back.rig) is estim.Rig and back.rig.names == ("cam2", "cam3", "cam4")
        for th, th_back in zip(ds.throws, back.throws):
            np.testing.assert_array_equal(th.uv_px, th_back.uv_px)
            np.testing.assert_array_equal(th.spin_radps, np.zeros(3))
        assert (back.throws[0].images is None) == (name == "a.npz")
    est = estim.estimate_ballistic(back.rig, back.throws[0].track, method="gtsam", sigma_px=0.5)
    assert np.linalg.norm(est.state_at(0.0)[0][:3] - back.throws[0].p0_world) < 0.02


def test_a_three_camera_dataset_is_viewed_with_every_camera(tmp_path):
    from estim.recording import write_dataset_recording
    from estim.recording.readback import blueprint_views, entity_data_rows

    ds = make_dataset(load_scenario("lund2002_3cam"), seed=0, n_throws=1, mode="analytic")
    path = write_dataset_recording(ds, tmp_path / "three.rrd")
    rows = entity_data_rows(path)
    for cam in ("cam2", "cam3", "cam4"):
        assert rows.get(f"/world/{cam}/image/detection", 0) > 0 and rows.get(f"/plots/pixels/{cam}/u", 0) > 0
    assert {"cam2", "cam3", "cam4"} <= {v.name for v in blueprint_views(path)}


def test_a_one_camera_scenario_is_refused():
    data = copy.deepcopy(load_scenario("lund2002_3cam").raw)
    data["cameras"] = data["cameras"][:1]
    with pytest.raises(estim.ScenarioError, match=r"cameras must be 2 to 16"):
        parse_scenario(data, source="x.toml")


# ---------------------------------------------------------------------- spin
def test_magnus_world_matches_the_estimators_model_to_micrometres():
    s = load_scenario("tennis_topspin")
    p0, v0 = s.throw.nominal()
    spin = s.throw.spin_radps
    with ThrowWorld(s.ball, g=G) as world:
        flight = world.throw(p0, v0, PERIOD_S, 20, render=False, spin_radps=spin)
        plain = world.throw(p0, v0, PERIOD_S, 20, render=False)
    model = estim.BallisticModel(G, s.ball.drag_k_per_m, magnus_k=s.ball.magnus_k, spin_radps=tuple(spin))
    x = np.concatenate([p0, v0])
    for k in range(1, 20):
        x = model.propagate(x, PERIOD_S)
        assert np.abs(x[:3] - flight.p_world[k]).max() < 2e-6, k
        assert np.abs(x[3:] - flight.v_world[k]).max() < 2e-5, k
    # topspin: the Magnus force points down, the ball dips (0.2 m by the last frame)
    assert (flight.p_world[1:, 2] < plain.p_world[1:, 2]).all()
    assert plain.p_world[-1, 2] - flight.p_world[-1, 2] > 0.2
    assert s.ball.magnus_force_n(spin, np.array([v0[0], v0[1], 0.0]))[2] < 0


def test_tennis_topspin_is_30_rps_of_topspin_with_the_tennis_magnus_constant():
    s = load_scenario("tennis_topspin")
    tennis = load_scenario("tennis")
    assert s.ball.drag_k_per_m == pytest.approx(tennis.ball.drag_k_per_m)
    assert s.ball.magnus_k == pytest.approx(TENNIS_K_M)
    r = s.ball.radius_m  # k_M = rho A r / (2 m): C_L ~ r omega / v (the TOML's derivation)
    assert s.ball.magnus_k == pytest.approx(s.ball.air_density_kgpm3 * s.ball.area_m2 * r / (2 * s.ball.mass_kg),
                                            rel=0.01)
    np.testing.assert_allclose(s.throw.spin_radps, 2 * math.pi * 30.0 * _topspin_axis(s), atol=1e-9)


def test_tennis_topspin_frames_stay_in_both_images_and_crossings_stay_reachable():
    s = load_scenario("tennis_topspin").with_noise(sigma_px=0.0, dropout_probability=0.0)
    T_WB = lund2002_T_world_base()
    model_of = lambda th: estim.BallisticModel(s.g, s.ball.drag_k_per_m, magnus_k=s.ball.magnus_k,  # noqa: E731
                                               spin_radps=tuple(th.spin_radps))
    for th in iter_throws(s, 11, 20, "analytic"):
        assert np.isfinite(th.p_world_true).all()  # in the air for all 20 frames
        for cam in s.cameras:
            assert cam.in_image(cam.project(th.p_world_true), margin_px=10.0).all()
        c = crossing_of_state(model_of(th), 0.0, np.concatenate([th.p0_world, th.v0_world]),
                                    np.zeros((6, 6)), s.catch_plane)
        assert inverse_kinematics(c.p_world, -c.v_world / np.linalg.norm(c.v_world), T_world_base=T_WB).reachable


def test_spin_is_drawn_stored_and_loaded_back(tmp_path):
    data = copy.deepcopy(load_scenario("tennis_topspin").raw)
    data["throw"]["spread"]["spin_std_rps"] = [2.0, 2.0, 2.0]
    s = parse_scenario(data, source="spread.toml")
    ds = make_dataset(s, seed=4, n_throws=3, mode="analytic")
    spins = np.array([th.spin_radps for th in ds.throws])
    assert np.ptp(spins, axis=0).min() > 0.1  # every throw its own spin...
    np.testing.assert_allclose(spins.mean(axis=0), s.throw.spin_radps, atol=3 * 2 * math.pi * 2.0)
    back = load_dataset(save_dataset(ds, tmp_path / "spin.npz"))
    np.testing.assert_array_equal([th.spin_radps for th in back.throws], spins)
    # ...and the flight is the Magnus flight of that spin
    th = back.throws[1]
    model = estim.BallisticModel(s.g, s.ball.drag_k_per_m, magnus_k=s.ball.magnus_k, spin_radps=tuple(spins[1]))
    x = model.propagate(np.concatenate([th.p0_world, th.v0_world]), float(th.t_s[-1]))
    assert np.abs(x[:3] - th.p_world_true[-1]).max() < 1e-5


def test_spin_fields_are_checked():
    data = tomllib.loads((builtin_scenarios()["tennis"]).read_text(encoding="utf-8"))
    data["throw"]["spin_rps"] = [0.0, 30.0, 0.0]
    with pytest.raises(estim.ScenarioError, match=r"throw\.spin_rps needs ball\.magnus_k > 0"):
        parse_scenario(data, source="tennis.toml")
    data["ball"]["magnus_k"] = -1e-3
    with pytest.raises(estim.ScenarioError, match=r"ball\.magnus_k must be >= 0"):
        parse_scenario(data, source="tennis.toml")
    data["ball"]["magnus_k"] = 1e-3
    data["throw"]["spread"]["spin_std_rps"] = [1.0, -1.0, 0.0]
    with pytest.raises(estim.ScenarioError, match=r"throw\.spread\.spin_std_rps entries must be >= 0"):
        parse_scenario(data, source="tennis.toml")
    with pytest.raises(estim.InvalidInputError, match="magnus_k"):
        BallSpec(diameter_m=0.067, mass_kg=0.057, magnus_k=float("nan"))


# ---------------------------------------------------------------------- estim compare
def test_compare_lund2002_3cam_runs(capsys):
    assert main(["compare", "lund2002_3cam", "--throws", "3", "--estimators", "gtsam,isam2,ukf", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in ("gtsam", "isam2", "ukf")) and "thesis" not in out


def test_compare_lund2002_3cam_runs_with_the_default_estimators(capsys):
    assert main(["compare", "lund2002_3cam", "--throws", "3", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert all(f"\n{name} " in out for name in ("lsq", "kf", "ekf", "ukf", "gtsam", "isam2", "fixed_lag"))
    assert "thesis" not in out  # stereo only


def test_compare_tennis_topspin_runs(capsys):
    assert main(["compare", "tennis_topspin", "--throws", "3", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "ukf_drag_spin" in out and "ukf_drag " in out


# ---------------------------------------------------------------------- estim catch
@pytest.mark.parametrize("name, estimator", [("lund2002_3cam", "isam2"), ("tennis_topspin", "ukf_drag_spin")])
def test_the_arm_catches_a_throw_of_the_new_scenarios(name, estimator):
    from sim.catch import best_estimator, frame_table, run_catch

    s = load_scenario(name)
    assert best_estimator(s) == estimator  # the spin-aware UKF for a spinning ball
    r = run_catch(s, seed=2, mode="analytic")
    assert r.estimator == estimator and r.caught, (r.outcome, r.closest_approach_m)
    assert r.frames[0].uv_px.shape == (len(s.cameras), 2)
    assert "abc" in frame_table(r) if len(s.cameras) == 3 else "ab" in frame_table(r)
