"""Rig files: ROS camera_info, Kalibr camchain and estim TOML in and out with the same numbers; damaged files."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

import estim
from estim.errors import DatasetError, InvalidInputError, OutputExistsError
from estim.io import load_rig, load_rig_file, save_rig

K = np.array([[500.0, 0.0, 319.5], [0.0, 501.25, 239.5], [0.0, 0.0, 1.0]])

# As Kalibr writes camchain.yaml (Kalibr's wiki "Yaml formats"): cam1's T_cn_cnm1 maps cam0 into cam1.
KALIBR = """\
cam0:
  cam_overlaps: [1]
  camera_model: pinhole
  distortion_coeffs: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
  distortion_model: radtan
  intrinsics: [458.654, 457.296, 367.215, 248.375]
  resolution: [752, 480]
  rostopic: /cam0/image_raw
  timeshift_cam_imu: 0.0021
cam1:
  T_cn_cnm1:
  - [0.9999972564778, 0.002312067192424, 0.0003760081024156, -0.1100738081272]
  - [-0.002317135723275, 0.9998980485066, 0.01408983584665, 0.0003991215300346]
  - [-0.0003433937740456, -0.01409066484764, 0.9999006626494, -0.0008537437988473]
  - [0.0, 0.0, 0.0, 1.0]
  cam_overlaps: [0]
  camera_model: pinhole
  distortion_coeffs: [-0.28368365, 0.07451284, -0.00010473, -3.555907e-05]
  distortion_model: radtan
  intrinsics: [457.587, 456.134, 379.999, 255.238]
  resolution: [752, 480]
  rostopic: /cam1/image_raw
  timeshift_cam_imu: -0.0035
"""

# As camera_calibration_parsers writes camera_info YAML, with estim's T_world_cam.
ROS = """\
image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [430.2159, 0, 306.6968, 0, 430.531, 227.2229, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.337408, 0.111562, -0.000424, -0.000111, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [0.999977, 0.00469, -0.004889, -0.004676, 0.999986, 0.002797, 0.004902, -0.002774, 0.999984]
projection_matrix:
  rows: 3
  cols: 4
  data: [387.85, 0, 311.5, 0, 0, 387.85, 232.3, 0, 0, 0, 1, 0]
T_world_cam:
  rows: 4
  cols: 4
  data: [1, 0, 0, 0.5, 0, 0, 1, -2.0, 0, -1, 0, 1.25, 0, 0, 0, 1]
"""


def _rig() -> estim.Rig:
    a = estim.Camera.look_at(K, (1.0, -2.0, 1.5), (0.0, 0.0, 0.5), (640, 480),
                             dist=[0.1, -0.05, 1e-5, 2e-4, 0.0], name="left")
    b = estim.Camera.look_at(K, (-1.0, -2.0, 1.4), (0.0, 0.0, 0.5), (640, 480), name="right")
    c = estim.Camera.look_at(K, (0.0, 2.5, 2.0), (0.0, 0.0, 0.5), (800, 600), name="top")
    return estim.Rig([a, b, c])


def _same(r1: estim.Rig, r2: estim.Rig, names: bool = True) -> None:
    assert r1.n_cameras == r2.n_cameras
    for a, b in zip(r1.cameras, r2.cameras):
        assert not names or a.name == b.name
        assert a.size_px == b.size_px
        np.testing.assert_allclose(b.K, a.K, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.T_world_cam, a.T_world_cam, rtol=0, atol=1e-12)
        assert (a.dist is None) == (b.dist is None)
        if a.dist is not None:
            np.testing.assert_allclose(b.dist, a.dist, rtol=0, atol=1e-12)


@pytest.mark.parametrize("fmt,name", [("toml", "rig.toml"), ("opencv", "cv"), ("ros", "ros"), ("kalibr", "k.yaml")])
def test_estim_rig_round_trips_in_every_format(tmp_path, fmt, name):
    rig = _rig()
    paths = save_rig(rig, tmp_path / name, fmt)
    back = load_rig_file(paths)
    assert back.format == fmt
    _same(rig, back.rig, names=fmt != "kalibr")
    if fmt == "kalibr":
        assert back.rig.names == ("cam0", "cam1", "cam2")
    with pytest.raises(OutputExistsError):
        save_rig(rig, tmp_path / name, fmt)


def _numbers(doc):
    if isinstance(doc, dict):
        return {k: _numbers(v) for k, v in doc.items() if k not in ("rostopic", "cam_overlaps")}
    if isinstance(doc, list):
        return [_numbers(v) for v in doc]
    return doc


def _close(a, b, where=""):
    if isinstance(a, dict):
        for k in a:
            _close(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{where}[{i}]")
    elif isinstance(a, (int, float)) and not isinstance(a, bool):
        assert abs(float(a) - float(b)) <= 1e-12, f"{where}: {a} != {b}"
    else:
        assert a == b, where


def test_kalibr_camchain_in_and_out_with_the_same_numbers(tmp_path):
    (tmp_path / "camchain.yaml").write_text(KALIBR)
    rf = load_rig_file(tmp_path / "camchain.yaml")
    assert rf.format == "kalibr" and rf.rig.names == ("cam0", "cam1")
    assert rf.time_shift_s == {"cam0": 0.0021, "cam1": -0.0035}
    cam0, cam1 = rf.rig.cameras
    np.testing.assert_array_equal(cam0.T_world_cam, np.eye(4))
    T = np.array(yaml.safe_load(KALIBR)["cam1"]["T_cn_cnm1"])
    p_cam0 = np.array([0.1, -0.2, 3.0])
    # T_cn_cnm1 maps cam0 coordinates into cam1's: both cameras see the same world point (to the
    # file's rounding: its rotation block is orthonormal to 4e-9)
    np.testing.assert_allclose(cam1.to_camera(cam0.c_world + cam0.R_cam_world.T @ p_cam0),
                               (T @ np.append(p_cam0, 1.0))[:3], rtol=0, atol=1e-7)
    np.testing.assert_allclose(cam1.dist, [-0.28368365, 0.07451284, -0.00010473, -3.555907e-05, 0.0])
    (out,) = save_rig(rf.rig, tmp_path / "again.yaml", "kalibr", time_shift_s=rf.time_shift_s)
    _close(_numbers(yaml.safe_load(KALIBR)), _numbers(yaml.safe_load(out.read_text())))


def test_ros_camera_info_in_and_out_with_the_same_numbers(tmp_path):
    (tmp_path / "left.yaml").write_text(ROS)
    rf = load_rig_file(tmp_path / "left.yaml")
    cam = rf.rig.cameras[0]
    assert rf.format == "ros" and cam.name == "narrow_stereo" and cam.size_px == (640, 480)
    np.testing.assert_array_equal(cam.c_world, [0.5, -2.0, 1.25])
    (out,) = save_rig(rf.rig, tmp_path / "out.yaml", "ros")
    src, got = yaml.safe_load(ROS), yaml.safe_load(out.read_text())
    for key in ("image_width", "image_height", "camera_name", "camera_matrix", "distortion_coefficients",
                "T_world_cam", "distortion_model"):
        _close(src[key], got[key], key)


def test_toml_file_in_and_out_with_the_same_numbers(tmp_path):
    text = ('format = "estim.rig"\nversion = 1\n\n[[cameras]]\nname = "a"\nsize_px = [1280, 1024]\n'
            "K = [[1100.5, 0.0, 640.25], [0.0, 1100.75, 511.5], [0.0, 0.0, 1.0]]\n"
            "dist = [-0.12, 0.03, 0.0, 0.0, 1e-05]\n"
            "T_world_cam = [[1.0, 0.0, 0.0, 0.1], [0.0, 0.0, 1.0, -3.0], [0.0, -1.0, 0.0, 1.2], [0, 0, 0, 1]]\n"
            '\n[[cameras]]\nsize_px = [1280, 1024]\nK = [[900.0, 0.0, 640.0], [0.0, 900.0, 512.0], [0, 0, 1]]\n'
            "T_world_cam = [[1.0, 0.0, 0.0, -0.1], [0.0, 0.0, 1.0, -3.0], [0.0, -1.0, 0.0, 1.2], [0, 0, 0, 1]]\n")
    (tmp_path / "rig.toml").write_text(text)
    rig = load_rig(tmp_path / "rig.toml")
    assert rig.names == ("a", "cam1") and rig.cameras[0].dist[4] == 1e-05
    (out,) = save_rig(rig, tmp_path / "out.toml")
    _same(rig, load_rig(out))
    import tomllib
    _close(tomllib.loads(text), tomllib.loads(out.read_text()))


def test_bom_and_crlf_read_as_plain_text(tmp_path):
    for name, text in (("k.yaml", KALIBR), ("r.yaml", ROS)):
        plain = tmp_path / name
        plain.write_text(text)
        damaged = tmp_path / f"bom_{name}"
        damaged.write_bytes(b"\xef\xbb\xbf" + text.replace("\n", "\r\n").encode())
        _same(load_rig(plain), load_rig(damaged), names=False)
    paths = save_rig(_rig(), tmp_path / "rig.toml")
    crlf = tmp_path / "crlf.toml"
    crlf.write_bytes(b"\xef\xbb\xbf" + paths[0].read_bytes().replace(b"\n", b"\r\n"))
    _same(_rig(), load_rig(crlf))


def _replace(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new, 1)


@pytest.mark.parametrize("name,text,match", [
    ("empty.yaml", "", r"empty\.yaml is empty"),
    ("blank.toml", "  \n\n", r"blank\.toml is empty"),
    ("k.yaml", _replace(KALIBR, "intrinsics: [458.654", "intrinsics: [.nan"), r"cam0\.intrinsics\[0\].*finite"),
    ("k.yaml", _replace(KALIBR, "distortion_model: radtan", "distortion_model: equidistant"),
     r"k\.yaml: cam0\.distortion_model = 'equidistant'"),
    ("k.yaml", _replace(KALIBR, "  - [0.9999972564778,", "  - [1.5,"), r"cam1\.T_cn_cnm1.*not a rotation"),
    ("k.yaml", _replace(KALIBR, "  resolution: [752, 480]\n", "  resolutoin: [752, 480]\n"),
     r"cam0: missing key 'resolution'"),
    ("k.yaml", _replace(KALIBR, "cam1:", "cam2:"), r"cam0, cam1, \.\.\. without gaps"),
    ("r.yaml", _replace(ROS, "plumb_bob", "equidistant"), r"r\.yaml: distortion_model = 'equidistant'"),
    ("r.yaml", _replace(ROS, "data: [430.2159, 0,", "data: [430.2159, inf,"), r"camera_matrix\.data\[1\]"),
    ("r.yaml", _replace(ROS, "data: [1, 0, 0, 0.5,", "data: [2, 0, 0, 0.5,"), r"T_world_cam.*not a rotation"),
    ("r.yaml", _replace(ROS, "image_width: 640", "image_widht: 640"), r"missing key 'image_width'"),
    ("r.yaml", _replace(ROS, "image_width: 640", "image_width: 640.5"), r"image_width = 640\.5"),
    ("r.yaml", "a: [1, 2\n", r"r\.yaml: not valid YAML"),
    ("x.yaml", "foo: 1\nbar: 2\n", r"x\.yaml: not a rig file estim knows.*bar, foo"),
    ("p.yml", "camera_matrix: [[500, 0, 320], [0, 500], [0, 0, 1]]\nimage_width: 640\nimage_height: 480\n",
     r"p\.yml: camera_matrix must hold 9 numbers, got 8"),
    ("t.toml", ('format = "estim.rig"\n[[cameras]]\nname = "a"\nsize_px = [640, 480]\n'
                "K = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]\n"
                "T_world_cam = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]\n"),
     r"cameras\[0\]\.T_world_cam must be 4x4"),
    ("t.toml", ('[[cameras]]\nname = "a"\nsize_px = [640, 480]\nK = [[500.0, 0.0, 320.0]]\nT_world_cam = 1\n'
                "focal = 3\n"), r"cameras\[0\]: unknown keys \['focal'\]"),
])
def test_damaged_rig_files_name_the_file_and_key(tmp_path, name, text, match):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(DatasetError, match=match):
        load_rig(path)


def test_load_and_save_arguments(tmp_path):
    with pytest.raises(DatasetError, match="no such file"):
        load_rig(tmp_path / "missing.yml")
    with pytest.raises(DatasetError, match="non-empty list"):
        load_rig([])
    rig = _rig()
    with pytest.raises(InvalidInputError, match="pass format="):
        save_rig(rig, tmp_path / "x.yml")
    with pytest.raises(InvalidInputError, match="give a folder"):
        save_rig(rig, tmp_path / "x.yml", "opencv")
    with pytest.raises(InvalidInputError, match="world frame at camera 1"):
        save_rig(estim.Rig(rig.cameras[:2]), tmp_path / "s.yml", "opencv-stereo")
    skewed = estim.Camera(np.array([[500.0, 1.0, 320.0], [0.0, 500.0, 240.0], [0, 0, 1]]), np.eye(4), (640, 480))
    with pytest.raises(InvalidInputError, match="skew"):
        save_rig(estim.Rig([skewed]), tmp_path / "k.yaml", "kalibr")
    kalibr = tmp_path / "k2.yaml"
    kalibr.write_text(KALIBR)
    toml = save_rig(rig, tmp_path / "r.toml")[0]
    with pytest.raises(DatasetError, match="different formats"):
        load_rig([kalibr, toml])


def test_unnamed_cameras_form_a_rig_named_by_index():
    a = estim.Camera.look_at(K, (1.0, -2.0, 1.5), (0.0, 0.0, 0.5), (640, 480))
    b = estim.Camera.look_at(K, (-1.0, -2.0, 1.5), (0.0, 0.0, 0.5), (640, 480))
    assert estim.Rig([a, b]).names == ("cam0", "cam1")
    assert estim.StereoRig(a, b).cam_b.name == "cam1"
    # an unnamed camera never takes a name a named camera of the rig has
    named = estim.Camera.look_at(K, (1, 0, 0), (0, 0, 0), (640, 480), name="cam1")
    assert estim.Rig([named, b]).names == ("cam1", "cam2")
    with pytest.raises(InvalidInputError, match="distinct"):
        estim.Rig([named, estim.Camera.look_at(K, (-1, 0, 0), (0, 0, 0), (640, 480), name="cam1")])


def test_from_opencv_and_to_opencv_are_inverse():
    rng = np.random.default_rng(7)
    for _ in range(20):
        rvec, tvec = rng.normal(0, 1.2, 3), rng.normal(0, 2, 3)
        rvec *= min(1.0, 3.0 / np.linalg.norm(rvec))  # |rvec| < pi: to_opencv gives the shortest rotation vector
        cam = estim.Camera.from_opencv(K, rvec, tvec.reshape(3, 1), (640, 480), dist=[0.1, 0.01, 0, 0], name="x")
        _, r2, t2, size, d = cam.to_opencv()
        np.testing.assert_allclose(r2, rvec, rtol=0, atol=1e-12)
        np.testing.assert_allclose(t2, tvec, rtol=0, atol=1e-12)
        assert size == (640, 480) and d.tolist() == [0.1, 0.01, 0.0, 0.0, 0.0]
    with pytest.raises(InvalidInputError, match="thin-prism or tilt terms must be zero"):
        estim.Camera.from_opencv(K, np.zeros(3), np.zeros(3), (640, 480), dist=[0, 0, 0, 0, 0, 0, 0, 0, 0.1, 0, 0, 0])
    with pytest.raises(InvalidInputError, match="rvec must hold 3"):
        estim.Camera.from_opencv(K, np.zeros(4), np.zeros(3), (640, 480))


def test_nested_yaml_aliases_cost_their_size_not_their_expansion(tmp_path):
    lines = ["a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    for prev, name in zip("abcdefg", "bcdefgh"):
        lines.append(f"{name}: &{name} [" + ", ".join([f"*{prev}"] * 9) + "]")
    lines += ["cam0:", "  intrinsics: *h", "  resolution: [640, 480]"]
    (tmp_path / "bomb.yaml").write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"cam0\.intrinsics holds more than"):
        load_rig(tmp_path / "bomb.yaml")


def test_a_folder_reads_as_its_files_and_poseless_cameras_are_explained(tmp_path):
    rig = _rig()
    save_rig(rig, tmp_path / "cams", "ros")
    back = load_rig(tmp_path / "cams")
    assert back.names == ("left", "right", "top")   # name order, here the rig's
    _same(rig, back)
    for name in ("a", "b"):
        (tmp_path / f"{name}.yaml").write_text(ROS.split("T_world_cam:")[0].replace("narrow_stereo", name))
    with pytest.raises(DatasetError, match="does each file give its camera's pose"):
        load_rig([tmp_path / "a.yaml", tmp_path / "b.yaml"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="folder without rig files"):
        load_rig(tmp_path / "empty")


@pytest.mark.parametrize("text", ["a: " + "[" * 3000 + "]" * 3000 + "\n",
                                  '{"a": ' + "[" * 3000 + "]" * 3000 + ', "t": "opencv-matrix"}\n',
                                  "<opencv_storage>" + "<a>" * 3000 + "</a>" * 3000 + "</opencv_storage>\n"])
def test_deeply_nested_files_are_a_clear_error(tmp_path, text):
    (tmp_path / "deep.yml").write_text(text)
    with pytest.raises(DatasetError, match=r"deep\.yml"):
        load_rig(tmp_path / "deep.yml")
