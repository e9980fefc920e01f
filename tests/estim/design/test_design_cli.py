"""``estim design rig``: the JSON keys, the rig file that reads back, the recording, the errors (in-process)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

import estim
from estim import recording
from estim.io import load_rig, save_rig
from estim_cli import main
from tests.conftest import K2

QUICK = ["--maxiter", "8", "--starts", "1"]


def test_json_rig_file_and_recording(tmp_path, capsys):
    out = tmp_path / "rig.toml"
    argv = ["design", "rig", "--scenario", "lund2002", "--cameras", "2", "--objective", "final", "--sigma-px", "0.5",
            "--json", str(tmp_path / "d.json"), "--out", str(out), "--rrd", str(tmp_path / "d.rrd"), *QUICK]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "designed / scenario's" in text
    d = json.loads((tmp_path / "d.json").read_text())
    assert [c["name"] for c in d["cameras"]] == ["cam2", "cam3"]
    for cam in d["cameras"]:
        assert np.array(cam["K"]).shape == (3, 3) and np.array(cam["T_world_cam"]).shape == (4, 4)
        assert cam["size_px"] == [320, 240]
    assert set(d["design"]["margins"]) == {"image_px", "clearance_m", "region_m", "angle_deg"}
    assert d["design_over_scenario"] == pytest.approx(d["design"]["objective"] / d["scenario_rig"]["objective"])
    assert d["scenario_rig"]["feasible"]
    rig = load_rig(out)
    for cam, want in zip(rig.cameras, d["cameras"]):
        np.testing.assert_allclose(cam.T_world_cam, want["T_world_cam"], atol=1e-9)
    views = {v.name.split(" [mm]")[0]: v.origin for v in recording.blueprint_views(tmp_path / "d.rrd")}
    assert views == {"rigs and flights": "world", "scenario rig: crossing bound": "design/scenario",
                     "design rig: crossing bound": "design/design"}
    scales = {v.name for v in recording.blueprint_views(tmp_path / "d.rrd") if "mean 1σ" in v.name}
    assert len(scales) == 2                                 # each 2-D view names its rig's mean bound [mm]
    rows = recording.entity_data_rows(tmp_path / "d.rrd")
    for entity in ("/world/flights", "/world/scenario_cam2", "/world/design_cam3", "/design/scenario/ellipses",
                   "/design/design/ellipses"):
        assert rows[entity] == 1
    assert main(argv) == 2  # the outputs exist: refused without --force
    assert "--force" in capsys.readouterr().err


@pytest.mark.parametrize(("extra", "message"), [
    (["--cameras", "0"], "--cameras must be >= 1, got 0"),
    (["--region", "0,0,0,1,1"], "--region must be six numbers"),
    (["--region=-0.2,-0.2,0.8,0.2,0.2,1.2"], "no feasible rig.*'clearance_m'"),
    (["--out", "rig.yaml"], "--out"),
])
def test_user_errors(tmp_path, monkeypatch, capsys, extra, message):
    monkeypatch.chdir(tmp_path)
    assert main(["design", "rig", "--scenario", "lund2002", *QUICK, *extra]) == 2
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]          # after the progress bar, when the design ran
    assert last.startswith("estim: error:"), err
    assert re.search(message, last), err


def test_compare_takes_the_designed_rig(tmp_path, capsys):
    """`estim compare --rig FILE`: the bound it reports is the designed rig's (the design's `final` objective)."""
    rig = tmp_path / "rig.toml"
    assert main(["design", "rig", "--scenario", "lund2002", "--objective", "final", "--sigma-px", "0.5",
                 "--out", str(rig), "--json", str(tmp_path / "d.json"), *QUICK]) == 0
    design = json.loads((tmp_path / "d.json").read_text())
    bounds = {}
    for name, extra in (("designed", ["--rig", str(rig)]), ("thesis", [])):
        out = tmp_path / f"{name}.json"
        assert main(["compare", "lund2002", "--throws", "2", "--sigma-px", "0.5", "--analytic", "--estimators",
                     "gtsam", "--quiet", "--json", str(out), *extra]) == 0
        bounds[name] = json.loads(out.read_text())["estimators"]["gtsam"]["bound_rms_mm"]
    capsys.readouterr()
    assert bounds["designed"] == pytest.approx(1e3 * design["design"]["objective"], rel=1e-6)
    assert bounds["thesis"] == pytest.approx(1e3 * design["scenario_rig"]["objective"], rel=1e-6)


def test_catch_takes_a_rig_file(tmp_path, capsys):
    """`estim catch --rig FILE`: the designed rig catches the thesis throw; a rig that looks away loses it."""
    rig = tmp_path / "rig.toml"
    assert main(["design", "rig", "--scenario", "lund2002", "--objective", "final", "--out", str(rig), *QUICK]) == 0
    away = tmp_path / "away.toml"
    save_rig([estim.Camera.look_at(K2, (1.0, y, 1.1), (3.0, y, 1.1), (320, 240), name=f"c{i}")
              for i, y in enumerate((-0.5, 0.5))], away)
    caught = {}
    for name, path in (("designed", rig), ("away", away)):
        out = tmp_path / f"{name}.json"
        assert main(["catch", "--scenario", "lund2002", "--rig", str(path), "--analytic", "--json", str(out)]) == 0
        caught[name] = json.loads(out.read_text())["throws"]["isam2"][0]["caught"]
    capsys.readouterr()
    assert caught == {"designed": True, "away": False}
    assert main(["catch", "--rig", str(tmp_path / "missing.toml"), "--analytic"]) == 2
    assert "missing.toml" in capsys.readouterr().err


def test_the_progress_bar_changes_no_design(tmp_path, monkeypatch, capsys):
    """The same design with and without --quiet (a progress callback must never stop the search): the
    bar redraws at every generation here, and tqdm's update returns True when it redraws."""
    import functools

    from tqdm import tqdm

    import estim.design.optimise as optimise

    monkeypatch.setattr(optimise, "tqdm", functools.partial(tqdm, mininterval=0.0, miniters=1))
    monkeypatch.chdir(tmp_path)
    for name, extra in (("quiet", ["--quiet"]), ("loud", [])):
        assert main(["design", "rig", "--scenario", "lund2002", "--objective", "final", "--sigma-px", "0.5",
                     "--maxiter", "30", "--starts", "1", "--json",
                     f"{name}.json", *extra]) == 0
    capsys.readouterr()
    quiet, loud = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("quiet", "loud"))
    assert quiet["cameras"] == loud["cameras"]
