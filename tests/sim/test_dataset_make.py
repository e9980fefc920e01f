"""`estim dataset make` / `estim view`: determinism, the canonical dataset, refusals, recordings."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rerun as rr

import estim
from estim.io import load_dataset
from estim_cli import main
from sim.generate import make_dataset, throw_rngs
from sim.scenario import load_scenario

CANONICAL = Path(__file__).parents[2] / "datasets" / "lund2002_seed0.npz"


def test_same_scenario_and_seed_give_identical_bytes(tmp_path):
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    for out in (a, b):
        assert main(["dataset", "make", "tennis", "--seed", "7", "--throws", "3", "--analytic",
                     "--out", str(out), "--quiet"]) == 0
    assert a.read_bytes() == b.read_bytes()
    assert main(["dataset", "make", "tennis", "--seed", "8", "--throws", "3", "--analytic",
                 "--out", str(tmp_path / "c.npz"), "--quiet"]) == 0
    assert (tmp_path / "c.npz").read_bytes() != a.read_bytes()


def test_throw_i_does_not_depend_on_the_number_of_throws():
    s = load_scenario("tennis")
    three = make_dataset(s, seed=4, n_throws=3, mode="analytic")
    one = make_dataset(s, seed=4, n_throws=1, mode="analytic")
    np.testing.assert_array_equal(three.throws[0].uv_px, one.throws[0].uv_px)
    assert not np.array_equal(three.throws[0].v0_world, three.throws[1].v0_world)
    assert len(throw_rngs(4, 2)) == 2


def test_tennis_dataset_statistics():
    s = load_scenario("tennis")
    ds = make_dataset(s, seed=0, n_throws=30, mode="analytic")
    detected = np.concatenate([t.track.detected.ravel() for t in ds.throws])
    assert 0.90 < detected.mean() < 0.99  # 5 % dropouts, a few frames out of view
    err = np.concatenate([(t.uv_px - s.rig.project(t.p_world_true)).reshape(-1, 2) for t in ds.throws])
    err = err[np.isfinite(err).all(axis=1)]
    assert err.std() == pytest.approx(0.5, rel=0.1)
    speeds = np.linalg.norm([t.v0_world for t in ds.throws], axis=1)
    assert speeds.std() > 0.1  # random throws


@pytest.mark.slow
def test_canonical_dataset_is_reproduced_byte_for_byte(tmp_path):
    out = tmp_path / "lund.npz"
    assert main(["dataset", "make", "lund2002", "--seed", "0", "--render", "--images", "--out", str(out),
                 "--quiet"]) == 0
    assert out.read_bytes() == CANONICAL.read_bytes(), (
        "datasets/lund2002_seed0.npz is stale: regenerate it with the command in datasets/README.md")


def test_canonical_dataset_content():
    ds = load_dataset(CANONICAL)
    throw = ds.throws[0]
    assert ds.scenario_name == "lund2002" and ds.metadata["mode"] == "render"
    assert throw.images.shape == (20, 2, 240, 320, 3)
    assert throw.track.both_detected.all()
    # rendered detections match the pinhole projection of the simulated centre
    err = throw.uv_px - ds.rig.project(throw.p_world_true)
    assert np.abs(err).max() < 0.5
    # and triangulate back to the truth within millimetres
    X = estim.triangulate(ds.rig, throw.uv_px, method="optimal")
    assert np.linalg.norm(X - throw.p_world_true, axis=1).max() < 0.01


def test_existing_output_is_not_overwritten(tmp_path, capsys):
    out = tmp_path / "d.npz"
    out.write_bytes(b"keep me")
    assert main(["dataset", "make", "tennis", "--analytic", "--out", str(out), "--quiet"]) == 2
    assert "already exists; add --force" in capsys.readouterr().err
    assert out.read_bytes() == b"keep me"
    assert main(["dataset", "make", "tennis", "--analytic", "--out", str(out), "--quiet", "--force"]) == 0
    assert len(load_dataset(out)) == 1


def test_bad_scenario_is_a_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    good = Path(__file__).parents[2] / "datasets" / "scenarios" / "lund2002.toml"
    bad.write_text(good.read_text().replace("mass_kg = 0.057", "mass_kg = -1.0"))
    assert main(["dataset", "make", str(bad), "--out", str(tmp_path / "x.npz"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "bad.toml: ball.mass_kg must be > 0" in err and "Traceback" not in err


def test_view_writes_a_recording_that_reads_back(tmp_path):
    rrd = tmp_path / "lund.rrd"
    assert main(["view", str(CANONICAL), "--rrd", str(rrd)]) == 0
    reader = rr.chunk.RrdReader(rrd)
    rows: dict[str, int] = {}
    for chunk in reader.stream():
        rows[str(chunk.entity_path)] = rows.get(str(chunk.entity_path), 0) + chunk.num_rows
    assert rows["/world/ball/true"] >= 20  # 20 positions (+ the static style row of estim.recording)
    for cam in ("cam2", "cam3"):
        assert rows[f"/world/{cam}/image/detection"] == 20
        assert rows[f"/world/{cam}/image"] >= 20  # 20 images + the static pinhole
    assert main(["view", str(CANONICAL), "--rrd", str(rrd)]) == 2  # no overwrite without --force


def test_view_of_a_corrupt_file_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(CANONICAL.read_bytes()[:1000])
    assert main(["view", str(bad), "--rrd", str(tmp_path / "x.rrd")]) == 2
    assert "truncated or corrupt" in capsys.readouterr().err
