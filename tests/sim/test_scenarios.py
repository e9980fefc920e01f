"""Scenario files: the built-ins load, lund2002 keeps the throw in view, bad fields are named."""

from __future__ import annotations

import copy
import tomllib

import numpy as np
import pytest

import estim
from sim.aiming import disc_margin_px
from sim.scenario import builtin_scenarios, load_scenario, parse_scenario
from tests.conftest import thesis_throw


def test_builtins_are_found():
    assert {"lund2002", "tennis"} <= set(builtin_scenarios())


def test_lund2002_is_the_thesis_throw():
    s = load_scenario("lund2002")
    t = s.frame_times_s
    assert len(t) == 20 and t[-1] == pytest.approx(0.57)
    p0, v0 = s.throw.nominal()
    p = p0 + v0 * t[:, None] + 0.5 * np.array([0, 0, -s.g]) * t[:, None] ** 2
    np.testing.assert_allclose(p, thesis_throw(t), atol=1e-12)
    assert s.ball.rgb == (0, 127, 0) and s.ball.drag_coefficient == 0.0


def test_lund2002_samples_stay_inside_both_images_with_10px_margin():
    """The re-aimed cameras (docs/sources.md, Lund 2002) see the whole 6 cm ball disc >= 10 px inside the border."""
    s = load_scenario("lund2002")
    p = thesis_throw(s.frame_times_s)
    for cam in s.cameras:
        margin = disc_margin_px(cam, p, s.ball.radius_m)
        assert margin.min() >= 10.0, (cam.name, margin.min())
        # and the centres themselves, with the plain 10 px margin
        assert cam.in_image(cam.project(p), margin_px=10.0).all()


def test_thesis_positions_and_intrinsics_are_kept():
    s = load_scenario("lund2002")
    np.testing.assert_allclose(s.cameras[0].c_world, [1, -0.5, 1.1])
    np.testing.assert_allclose(s.cameras[1].c_world, [1, 0.5, 1.1])
    assert s.cameras[0].K[0, 0] == 456.2578 and s.cameras[1].K[1, 2] == 152.6292


def test_tennis_drag_and_spread():
    s = load_scenario("tennis")
    assert s.ball.drag_k_per_m == pytest.approx(1.2 * 0.55 * np.pi * 0.0335**2 / (2 * 0.057))
    rng = np.random.default_rng(0)
    speeds = np.array([np.linalg.norm(s.throw.sample(rng)[1]) for _ in range(4000)])
    assert speeds.mean() == pytest.approx(7.5, abs=0.02)
    assert speeds.std() == pytest.approx(0.25, rel=0.08)
    assert np.abs(speeds - 7.5).max() <= 3 * 0.25 + 1e-9


def test_sampling_is_seeded():
    s = load_scenario("tennis")
    a = s.throw.sample(np.random.default_rng(5))
    b = s.throw.sample(np.random.default_rng(5))
    np.testing.assert_array_equal(a[1], b[1])


def _lund_dict():
    return tomllib.loads(builtin_scenarios()["lund2002"].read_text())


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["ball"].update(mass_kg=-1), r"ball\.mass_kg must be > 0, got -1"),
        (lambda d: d["ball"].update(rgb=[0, 300, 0]), r"ball\.rgb must be three integers"),
        (lambda d: d["ball"].pop("diameter_m"), r"ball\.diameter_m is missing"),
        (lambda d: d["ball"].update(colour=[1, 2, 3]), r"ball\.colour is not a known field"),
        (lambda d: d["noise"].update(dropout_probability=1.5), r"noise\.dropout_probability must be <= 1"),
        (lambda d: d["noise"].update(mode="video"), r"noise\.mode must be one of render, analytic"),
        (lambda d: d["camera_rate"].update(n_frames=2.5), r"camera_rate\.n_frames must be an integer"),
        (lambda d: d["cameras"][1].update(K=[[1, 0], [0, 1]]), r"cameras\[1\]\.K must be a 3x3"),
        (lambda d: d["cameras"][0].update(position_m=[1, 2]), r"cameras\[0\]\.position_m must be a list of 3"),
        (lambda d: d["cameras"].pop(), r"cameras must be 2 to 16 \[\[cameras\]\] tables, got 1"),
        (lambda d: d["cameras"][1].update(name="cam2"), r"cameras must have distinct names"),
        (lambda d: d["cameras"][1].update(position_m=[1.0, -0.5, 1.1]), r"zero baseline"),
        (lambda d: d.update(schema=7), r"schema is 7"),
        (lambda d: d["throw"].update(speed_mps=float("nan")), r"throw\.speed_mps must be a finite number"),
    ],
)
def test_bad_fields_are_named(edit, message):
    data = copy.deepcopy(_lund_dict())
    edit(data)
    with pytest.raises(estim.ScenarioError, match=message):
        parse_scenario(data, source="lund2002.toml")


def test_unknown_scenario_and_bad_file(tmp_path):
    with pytest.raises(estim.ScenarioError, match="unknown scenario 'nope'.*lund2002"):
        load_scenario("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text("schema = [")
    with pytest.raises(estim.ScenarioError, match="bad.toml: not valid TOML"):
        load_scenario(bad)
    with pytest.raises(estim.ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "missing.toml")


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["camera_rate"].update(n_frames=10**7), r"camera_rate\.n_frames must be <= 100,000"),
        (lambda d: d["camera_rate"].update(n_frames=10**15), r"camera_rate\.n_frames must be <= 100,000"),
        (lambda d: d["camera_rate"].update(n_frames=90_000, frame_period_s=0.5), r"s of flight to simulate"),
        (lambda d: d["camera_rate"].update(frame_period_s=1e300), r"frame_period_s must be <= 10"),
        (lambda d: d["cameras"][0].update(size_px=[320.5, 240]), r"cameras\[0\]\.size_px must be a list of 2 integers"),
        (lambda d: d["cameras"][0].update(size_px=[True, 240]), r"cameras\[0\]\.size_px must be a list of 2 integers"),
        (lambda d: d["ball"].update(mass_kg=10**400), r"ball\.mass_kg must be a finite number"),
        (lambda d: d["ball"].update(mass_kg="1"), r"ball\.mass_kg must be a finite number"),
    ],
)
def test_size_limits_and_integer_fields(edit, message):
    data = copy.deepcopy(_lund_dict())
    edit(data)
    with pytest.raises(estim.ScenarioError, match=message):
        parse_scenario(data, source="lund2002.toml")


def test_latin1_npz_folder_and_non_path_scenarios(tmp_path):
    latin1 = tmp_path / "cafe.toml"
    latin1.write_bytes(builtin_scenarios()["lund2002"].read_text().replace("lund2002", "caf\u00e9", 1)
                       .encode("latin-1"))
    with pytest.raises(estim.ScenarioError, match="cafe.toml: not UTF-8 text"):
        load_scenario(latin1)
    npz = tmp_path / "d.npz"
    npz.write_bytes(b"PK\x03\x04 not a scenario")
    with pytest.raises(estim.ScenarioError, match=r"is not a \.toml file \(a dataset\?"):
        load_scenario(npz)
    folder = tmp_path / "f.toml"
    folder.mkdir()
    with pytest.raises(estim.ScenarioError, match="is a folder"):
        load_scenario(folder)
    for bad in ("", None, 3, True):
        with pytest.raises(estim.ScenarioError, match="a scenario is a built-in name or a .toml path"):
            load_scenario(bad)


def test_with_noise_checks_its_values():
    s = load_scenario("lund2002")
    assert s.with_noise(sigma_px=0.5).noise.sigma_px == 0.5
    for kwargs, message in (({"sigma_px": -1.0}, "sigma_px must be >= 0, got -1"),
                            ({"sigma_px": True}, "sigma_px must be a number, got the boolean True"),
                            ({"dropout_probability": 2}, "dropout_probability must be <= 1, got 2"),
                            ({"outlier_probability": float("nan")}, "outlier_probability must be finite"),
                            ({"mode": "video"}, "mode must be one of")):
        with pytest.raises(estim.ScenarioError, match=message):
            s.with_noise(**kwargs)
