"""`estim rig show` and `estim rig view` on rig files."""

from __future__ import annotations

import numpy as np

import estim
import estim.io
from estim.io import save_rig
from estim.recording import entity_data_rows
from estim_cli.app import main

K = np.array([[500.0, 0.0, 319.5], [0.0, 501.0, 239.5], [0.0, 0.0, 1.0]])


def _files(tmp_path):
    a = estim.Camera.look_at(K, (1.0, -2.0, 1.5), (0.0, 0.0, 0.5), (640, 480), dist=[0.1, 0, 0, 0, 0], name="left")
    b = estim.Camera.look_at(K, (-1.0, -2.0, 1.5), (0.0, 0.0, 0.5), (800, 600), name="right")
    return save_rig([a, b], tmp_path / "rig", "opencv"), (a, b)


def test_rig_show_prints_each_camera(tmp_path, capsys):
    paths, (_, b) = _files(tmp_path)
    assert main(["rig", "show", *map(str, paths)]) == 0
    out = capsys.readouterr().out
    assert "2 cameras (opencv:" in out and "left: 640 x 480 px" in out and "right: 800 x 600 px" in out
    assert "centre in world [m] = [ 1. , -2. ,  1.5]" in out
    axis = np.round(b.T_world_cam[:3, 2], 6)
    assert f"{axis[1]:.6f}" in out


def test_rig_view_writes_a_recording_of_the_cameras(tmp_path, capsys):
    paths, _ = _files(tmp_path)
    out = tmp_path / "rig.rrd"
    assert main(["rig", "view", *map(str, paths), "--rrd", str(out)]) == 0
    rows = entity_data_rows(out)
    assert rows["/world/left/image"] >= 1 and rows["/world/right/image"] >= 1 and rows["/world/ground"] >= 1
    assert main(["rig", "view", *map(str, paths), "--rrd", str(out)]) == 2   # exists, no --force
    assert "already exists" in capsys.readouterr().err


def test_rig_show_errors_name_the_file(tmp_path, capsys):
    bad = tmp_path / "bad.yml"
    bad.write_text("%YAML:1.0\n---\nimage_width: 640\n")
    assert main(["rig", "show", str(bad)]) == 2
    assert "bad.yml" in capsys.readouterr().err


def test_rig_commands_need_neither_the_simulator_nor_cv2(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    paths, _ = _files(tmp_path)
    code = ("import sys\nfor name in ('sim', 'pybullet', 'cv2'):\n    sys.modules[name] = None  # importing it now fails\n"
            "from estim_cli.app import main\n"
            f"raise SystemExit(main(['rig', 'view', *{[str(p) for p in paths]!r}, '--rrd', {str(tmp_path / 'r.rrd')!r}]))")
    root = Path(__file__).resolve().parents[3]
    done = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=300,
                          check=False)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "r.rrd").stat().st_size > 0


def test_rig_convert_between_formats(tmp_path, capsys):
    paths, (_, b) = _files(tmp_path)
    out = tmp_path / "rig.toml"
    assert main(["rig", "convert", *map(str, paths), "--out", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    back = estim.io.load_rig(out)
    assert back.names == ("left", "right")
    np.testing.assert_allclose(back.cameras[1].T_world_cam, b.T_world_cam, rtol=0, atol=1e-12)
    assert main(["rig", "convert", str(out), "--out", str(tmp_path / "k.yaml")]) == 2
    assert "pass format=" in capsys.readouterr().err
    assert main(["rig", "convert", str(out), "--out", str(tmp_path / "k.yaml"), "--format", "kalibr"]) == 0
    assert main(["rig", "convert", str(out), "--out", str(out)]) == 2   # exists, no --force


def test_rig_view_shows_the_rig_without_an_empty_detection_plot(tmp_path):
    """A rig has no detections: its recording's layout is the workspace and the cameras' frames."""
    import estim
    from estim import recording
    from estim.io import save_rig
    from estim_cli import main

    K = np.array([[400.0, 0.0, 160.0], [0.0, 400.0, 120.0], [0.0, 0.0, 1.0]])
    cams = [estim.Camera.look_at(K, c, (0.0, 0.0, 1.0), (320, 240), name=n) for c, n in (((3, -1, 1.5), "a"),
                                                                                          ((3, 1, 1.5), "b"))]
    save_rig(cams, tmp_path / "rig.toml")
    assert main(["rig", "view", str(tmp_path / "rig.toml"), "--rrd", str(tmp_path / "rig.rrd")]) == 0
    views = {v.name: v.kind for v in recording.blueprint_views(tmp_path / "rig.rrd")}
    assert views == {"workspace": "3D", "a": "2D", "b": "2D"}
