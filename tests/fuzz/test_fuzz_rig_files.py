"""Fuzz: rig files (OpenCV YAML/XML, stereo, ROS, Kalibr, TOML) and detection files (CSV).

Random rigs round-trip through every format or are refused on writing; bit-flipped,
truncated and line-edited files read as a rig (or detections) or raise the library's
own error, never a parser's exception.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import estim
from estim.io import load_detections, load_rig, save_rig
from tests.fuzz._common import fuzz_settings, outcome

K = np.array([[500.0, 0.0, 319.5], [0.0, 501.0, 239.5], [0.0, 0.0, 1.0]])
FORMATS = {"toml": "rig.toml", "opencv": "cv", "ros": "ros", "kalibr": "k.yaml"}
NASTY = ["", "nan", ".Nan", "-.Inf", "1e400", "[]", "[1, 2", "{", "'x'", "!!opencv-matrix", "null", "true", "0",
         "-1", "\ufeff", "\r", "<a>", "]]", "\"", "1.0.0", "1e-400"]


def _rig(seed: int) -> estim.Rig:
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(int(rng.integers(1, 4))):
        c = rng.uniform(-3, 3, 3) + np.array([0.0, 0.0, 3.0])
        dist = None if rng.random() < 0.3 else np.round(rng.normal(0, 0.05, 5), 6)
        Ki = K.copy()
        Ki[0, 0], Ki[1, 1] = rng.uniform(200, 2000, 2)
        cams.append(estim.Camera.look_at(Ki, c, rng.uniform(-0.5, 0.5, 3), (int(rng.integers(16, 4000)), 480),
                                         dist=dist, name=f"c{i}"))
    return estim.Rig(cams)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("rigfuzz")


@pytest.fixture(scope="module")
def samples(folder) -> dict[str, list[Path]]:
    # k3 = 0 so that Kalibr's radtan holds every camera
    rig = estim.Rig([c.with_dist(None if c.dist is None else np.append(c.dist[:4], 0.0)) for c in _rig(1).cameras])
    (folder / "src").mkdir(exist_ok=True)
    out = {fmt: save_rig(rig, folder / "src" / name, fmt) for fmt, name in FORMATS.items()}
    one = estim.Rig([rig.cameras[0]])
    out["xml"] = save_rig(one, folder / "src" / "one.xml", "opencv")
    b = rig.cameras[1]
    two = estim.Rig([estim.Camera(K, np.eye(4), b.size_px, [0.1, 0, 0, 0, 0]), b])
    out["opencv-stereo"] = save_rig(two, folder / "src" / "stereo.yml", "opencv-stereo")
    return out


@fuzz_settings(60)
@given(seed=st.integers(0, 10_000), fmt=st.sampled_from(sorted(FORMATS)))
def test_random_rigs_round_trip_or_are_refused(count_case, folder, seed, fmt):
    count_case()
    rig = _rig(seed)
    target = folder / f"rt_{seed}_{fmt}" / FORMATS[fmt]
    target.parent.mkdir(exist_ok=True)
    ok, paths = outcome(save_rig, rig, target, fmt, overwrite=True)
    if not ok:
        assert fmt == "kalibr", f"{fmt} refused a rig: {paths}"
        return
    back = load_rig(paths)
    for a, b in zip(rig.cameras, back.cameras):
        np.testing.assert_allclose(b.T_world_cam, a.T_world_cam, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.K, a.K, rtol=0, atol=1e-12)
        assert a.size_px == b.size_px


@fuzz_settings(150)
@given(data=st.data(), kind=st.sampled_from(["toml", "opencv", "ros", "kalibr", "xml", "opencv-stereo"]),
       edit=st.sampled_from(["flip", "truncate", "line", "token"]))
def test_damaged_rig_files_are_rigs_or_dataset_errors(count_case, folder, samples, data, kind, edit):
    count_case()
    src = samples[kind][0]
    raw = bytearray(src.read_bytes())
    if edit == "flip":
        for _ in range(data.draw(st.integers(1, 4))):
            i = data.draw(st.integers(0, len(raw) - 1))
            raw[i] ^= 1 << data.draw(st.integers(0, 7))
    elif edit == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw)))]
    else:
        lines = raw.decode().split("\n")
        i = data.draw(st.integers(0, len(lines) - 1))
        if edit == "line":
            op = data.draw(st.sampled_from(["drop", "repeat", "indent"]))
            lines[i:i + 1] = [] if op == "drop" else [lines[i]] * 2 if op == "repeat" else ["  " + lines[i]]
        else:
            words = lines[i].replace(",", " ").split()
            if words:
                w = data.draw(st.sampled_from(words))
                lines[i] = lines[i].replace(w, data.draw(st.sampled_from(NASTY)), 1)
        raw = bytearray("\n".join(lines).encode())
    bad = folder / f"bad_{kind}{src.suffix}"
    bad.write_bytes(bytes(raw))
    ok, rig = outcome(load_rig, bad, size_px=(640, 480))
    assert not ok or isinstance(rig, estim.Rig)


PIXELS = ("t_s,camera,u_px,v_px,sigma_px\n0.0,a,1.5,2.5,0.5\n0.001,b,3,4,0.5\n0.01,a,5,6,0.5\n"
          "0.011,b,7,8,0.5\n")
POINTS = "shot_id,t_s,x_m,y_m,z_m\ns1,0.0,1,2,3\ns1,0.01,1.1,2.1,3.1\ns2,1.0,0,0,0\n"


@fuzz_settings(150)
@given(data=st.data(), text=st.sampled_from([PIXELS, POINTS]),
       edit=st.sampled_from(["flip", "truncate", "token", "crlf", "cell"]))
def test_damaged_detection_files_are_detections_or_dataset_errors(count_case, folder, data, text, edit):
    count_case()
    raw = bytearray(text.encode())
    if edit == "flip":
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] ^= 1 << data.draw(st.integers(0, 7))
    elif edit == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw)))]
    elif edit == "crlf":
        raw = bytearray(b"\xef\xbb\xbf" + text.replace("\n", "\r\n").encode())
    else:
        cells = [line.split(",") for line in text.strip().split("\n")]
        r = data.draw(st.integers(0, len(cells) - 1))
        c = data.draw(st.integers(0, len(cells[r]) - 1))
        cells[r][c] = data.draw(st.sampled_from(NASTY + ["a", "b", "1e308", "-0", " 1 "])) if edit == "token" \
            else data.draw(st.text(max_size=4))
        raw = bytearray(("\n".join(",".join(row) for row in cells) + "\n").encode("utf-8", "surrogatepass"))
    path = folder / "det.csv"
    path.write_bytes(bytes(raw))
    ok, det = outcome(load_detections, path)
    if ok and edit == "crlf":
        assert det.path == path


KEYS = ["cam0", "cam1", "intrinsics", "resolution", "distortion_model", "distortion_coeffs", "T_cn_cnm1",
        "camera_model", "timeshift_cam_imu", "T_world_cam", "camera_matrix", "image_width", "image_height",
        "camera_name", "distortion_coefficients", "rows", "cols", "data", "dt", "rvec", "tvec", "R", "T", "M1",
        "M2", "D1", "D2", "imageSize", "fisheye_model", "cameras", "name", "size_px", "K", "dist", "format"]
_leaf = st.one_of(st.none(), st.booleans(), st.integers(-5, 5000), st.floats(allow_nan=True, allow_infinity=True),
                  st.sampled_from(["radtan", "pinhole", "plumb_bob", "none", "d", "equidistant", "estim.rig", ""]),
                  st.text(max_size=3))
_values = st.recursive(_leaf, lambda inner: st.one_of(st.lists(inner, max_size=17),
                                                      st.dictionaries(st.sampled_from(KEYS), inner, max_size=5)),
                       max_leaves=40)


@fuzz_settings(200)
@given(doc=st.dictionaries(st.sampled_from(KEYS), _values, min_size=1, max_size=6),
       header=st.sampled_from(["", "%YAML:1.0\n---\n"]))
def test_structured_yaml_rig_files_are_rigs_or_dataset_errors(count_case, folder, doc, header):
    import yaml

    count_case()
    path = folder / "structured.yaml"
    path.write_text(header + yaml.safe_dump(doc))
    ok, rig = outcome(load_rig, path, size_px=(640, 480))
    assert not ok or isinstance(rig, estim.Rig)


def _paths(doc, prefix=()):
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, (*prefix, i))


@fuzz_settings(200)
@given(data=st.data(), kind=st.sampled_from(["ros", "kalibr"]), value=_values)
def test_valid_yaml_rig_files_with_one_value_replaced(count_case, folder, samples, data, kind, value):
    import yaml

    count_case()
    doc = yaml.safe_load(samples[kind][0].read_text())
    where = data.draw(st.sampled_from(list(_paths(doc))[1:]))
    node = doc
    for k in where[:-1]:
        node = node[k]
    node[where[-1]] = value
    path = folder / "replaced.yaml"
    path.write_text(yaml.safe_dump(doc))
    ok, rig = outcome(load_rig, path)
    assert not ok or isinstance(rig, estim.Rig)
