"""Detection files: pixels per camera on their own clocks, 3-D points per shot; damaged files name the row."""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim.errors import DatasetError, InvalidInputError, OutputExistsError
from estim.io import CameraDetections, PixelDetections, PointDetections, load_detections, save_detections

K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
PIXELS = """t_s,camera,u_px,v_px,sigma_px
0.000,left,100.5,200.25,0.5
0.0031,right,110.0,190.0,0.7
0.010,left,101.5,201.0,0.5
0.0131,right,111.0,191.5,0.7
0.020,left,102.5,202.0,0.5
"""
POINTS = """shot_id,t_s,x_m,y_m,z_m
a,0.0,0.1,0.2,0.3
a,0.008,0.11,0.21,0.29
b,0.5,1.0,2.0,3.0
b,0.508,1.1,2.1,3.1
b,0.516,1.2,2.2,3.2
"""


def _rig() -> estim.Rig:
    a = estim.Camera.look_at(K, (1.0, -2.0, 1.5), (0.0, 0.0, 0.5), (640, 480), name="left")
    b = estim.Camera.look_at(K, (-1.0, -2.0, 1.5), (0.0, 0.0, 0.5), (640, 480), name="right")
    return estim.Rig([b, a])


def test_pixels_keep_each_cameras_own_clock(tmp_path):
    (tmp_path / "d.csv").write_text(PIXELS)
    det = load_detections(tmp_path / "d.csv")
    assert isinstance(det, PixelDetections) and det.names == ("left", "right")
    right = det.camera("right")
    np.testing.assert_array_equal(right.t_s, [0.0031, 0.0131])
    np.testing.assert_array_equal(right.uv_px, [[110.0, 190.0], [111.0, 191.5]])
    np.testing.assert_array_equal(right.sigma_px, [0.7, 0.7])
    assert load_detections(tmp_path / "d.csv", rig=_rig()).names == ("right", "left")  # the rig's order


def test_pixel_track_on_common_frames(tmp_path):
    text = "t_s,camera,u_px,v_px\n0.0,left,1,2\n0.0,right,3,4\n0.01,left,5,6\n0.02,right,7,8\n"
    (tmp_path / "d.csv").write_text(text)
    track = load_detections(tmp_path / "d.csv").pixel_track(_rig())
    np.testing.assert_array_equal(track.t_s, [0.0, 0.01, 0.02])
    np.testing.assert_array_equal(track.uv_px[:, 0], [[3, 4], [np.nan, np.nan], [7, 8]])   # right first (rig order)
    np.testing.assert_array_equal(track.uv_px[:, 1], [[1, 2], [5, 6], [np.nan, np.nan]])


def test_points_one_track_per_shot(tmp_path):
    (tmp_path / "p.csv").write_text(POINTS)
    det = load_detections(tmp_path / "p.csv")
    assert isinstance(det, PointDetections) and det.shot_ids == ("a", "b")
    np.testing.assert_array_equal(det.tracks["b"].p_world[2], [1.2, 2.2, 3.2])
    with pytest.raises(DatasetError, match="2 shots"):
        _ = det.track
    (tmp_path / "q.csv").write_text("t_s,x_m,y_m,z_m\n0,1,2,3\n0.01,1,2,3.5\n")
    assert load_detections(tmp_path / "q.csv").track.n_frames == 2


def test_bom_and_crlf_read_as_plain_text(tmp_path):
    (tmp_path / "plain.csv").write_text(PIXELS)
    (tmp_path / "bom.csv").write_bytes(b"\xef\xbb\xbf" + PIXELS.replace("\n", "\r\n").encode())
    a, b = load_detections(tmp_path / "plain.csv"), load_detections(tmp_path / "bom.csv")
    assert a.names == b.names
    for ca, cb in zip(a.cameras, b.cameras):
        np.testing.assert_array_equal(ca.uv_px, cb.uv_px)
        np.testing.assert_array_equal(ca.t_s, cb.t_s)


def test_parquet(tmp_path):
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq
    table = pa.table({"t_s": [0.0, 0.01, 0.0], "camera": ["a", "a", "b"], "u_px": [1.0, 2.0, 3.0],
                      "v_px": [4.0, 5.0, None]})
    pq.write_table(table.slice(0, 2), tmp_path / "ok.parquet")
    det = load_detections(tmp_path / "ok.parquet")
    np.testing.assert_array_equal(det.camera("a").uv_px, [[1, 4], [2, 5]])
    pq.write_table(table, tmp_path / "bad.parquet")
    with pytest.raises(DatasetError, match=r"bad\.parquet, row 3: v_px is missing"):
        load_detections(tmp_path / "bad.parquet")


def _with(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new, 1)


@pytest.mark.parametrize("text,match", [
    ("", r"d\.csv is empty"),
    ("\n  \n", r"d\.csv is empty"),
    ("t_s,camera,u_px,v_px\n", "a header but no rows"),
    (_with(PIXELS, "0.010,left,101.5", "0.010,left,"), r"line 4: u_px is missing"),
    (_with(PIXELS, "0.010,left,101.5", "0.010,left,nan"), r"line 4: u_px = 'nan' is not finite"),
    (_with(PIXELS, "0.010,left,101.5", "0.010,left,inf"), r"line 4: u_px = 'inf' is not finite"),
    (_with(PIXELS, "0.010,left,101.5", "0.010,left,10 px"), r"line 4: u_px = '10 px' is not a number"),
    (_with(PIXELS, "0.010,left", "0.000,left"), r"line 4: t_s = 0.0 repeats the previous row of camera 'left'"),
    (_with(PIXELS, "0.020,left", "0.005,left"), r"line 6: t_s = 0.005 is before"),
    (_with(PIXELS, "0.010,left,101.5,201.0,0.5", "0.010,,101.5,201.0,0.5"), r"line 4: camera is missing"),
    (_with(PIXELS, "0.010,left,101.5,201.0,0.5", "0.010,left,101.5,201.0"), r"line 4: 4 fields, the header has 5"),
    (_with(PIXELS, ",0.5\n0.0031", ",-0.5\n0.0031"), r"line 2: sigma_px must be > 0"),
    (_with(PIXELS, "u_px,v_px", "u,v"), r"line 1: header .* neither pixels .*mixed or other units: \['u', 'v'\]"),
    (_with(POINTS, "z_m", "z_mm"), r"line 1: .*mixed or other units: \['z_mm'\]"),
    (_with(POINTS, "shot_id,t_s", "shot_id,t_ms"), r"mixed or other units: \['t_ms'\]"),
    (_with(PIXELS, "sigma_px", "weight"), r"line 1: unknown columns \['weight'\]"),
    (_with(PIXELS, "t_s,camera", "t_s,t_s"), r"line 1: columns \['t_s'\] appear twice"),
    (_with(POINTS, "b,0.508", "b,0.5"), r"line 5: t_s = 0.5 repeats the previous row of shot_id 'b'"),
    ("t_s,camera,u_px,v_px\n0.0,\"left,1,2\n", r"line \d+"),
])
def test_damaged_detection_files_name_the_row(tmp_path, text, match):
    (tmp_path / "d.csv").write_text(text)
    with pytest.raises(DatasetError, match=match):
        load_detections(tmp_path / "d.csv")


def test_unknown_cameras_given_a_rig(tmp_path):
    (tmp_path / "d.csv").write_text(_with(PIXELS, "0.0131,right", "0.0131,top"))
    with pytest.raises(DatasetError, match=r"d\.csv, line 5: camera 'top' is not in the rig"):
        load_detections(tmp_path / "d.csv", rig=_rig())
    det = load_detections(tmp_path / "d.csv")
    with pytest.raises(DatasetError, match=r"cameras \['top'\] are not in the rig"):
        det.pixel_track(_rig())
    with pytest.raises(DatasetError, match="no such file"):
        load_detections(tmp_path / "missing.csv")


def test_a_written_flight_reads_back_and_triangulates(tmp_path):
    rig = _rig()
    t = np.arange(20) * 0.01
    p = np.column_stack([0.1 * t, 2.0 * t, 1.0 + 3.0 * t - 4.91 * t**2])
    uv = rig.project(p)
    rows = ["t_s,camera,u_px,v_px"]
    for k in range(t.size):
        for j, name in enumerate(rig.names):
            if not (j == 1 and k == 7):  # the second camera misses frame 7
                rows.append(f"{float(t[k])!r},{name},{float(uv[k, j, 0])!r},{float(uv[k, j, 1])!r}")
    (tmp_path / "flight.csv").write_text("\n".join(rows) + "\n")
    track = load_detections(tmp_path / "flight.csv", rig=rig).pixel_track(rig)
    assert isinstance(track, estim.StereoTrack) and track.n_frames == 20
    assert np.isnan(track.uv_px[7, 1]).all() and not np.isnan(track.uv_px[8]).any()
    ok = track.both_detected
    np.testing.assert_allclose(estim.triangulate(rig, track.uv_px[ok], method="dlt"), p[ok], rtol=0, atol=1e-9)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_detections_written_read_back_the_same(tmp_path, suffix):
    (tmp_path / "d.csv").write_text(PIXELS)
    (tmp_path / "p.csv").write_text(POINTS)
    for src in ("d.csv", "p.csv"):
        det = load_detections(tmp_path / src)
        out = save_detections(det, tmp_path / f"out_{src[0]}{suffix}")
        back = load_detections(out)
        assert type(back) is type(det)
        if isinstance(det, PixelDetections):
            assert back.names == det.names
            for a, b in zip(det.cameras, back.cameras):
                np.testing.assert_array_equal(b.t_s, a.t_s)
                np.testing.assert_array_equal(b.uv_px, a.uv_px)
                np.testing.assert_array_equal(b.sigma_px, a.sigma_px)
        else:
            assert back.shot_ids == det.shot_ids
            for k in det.tracks:
                np.testing.assert_array_equal(back.tracks[k].p_world, det.tracks[k].p_world)
    with pytest.raises(OutputExistsError):
        save_detections(det, out)


def test_detections_of_a_track_and_refused_values():
    rig = _rig()
    t = np.array([0.0, 0.01, 0.02])
    uv = np.arange(12, dtype=float).reshape(3, 2, 2)
    uv[1, 0] = np.nan
    det = PixelDetections.from_track(rig, estim.StereoTrack(t, uv))
    assert det.names == rig.names and len(det.camera("right")) == 2
    np.testing.assert_array_equal(det.pixel_track(rig).uv_px, uv)
    with pytest.raises(InvalidInputError, match="increase strictly"):
        CameraDetections("a", [0.0, 0.0], [[1, 2], [3, 4]])
    with pytest.raises(InvalidInputError, match="uv_px must have shape"):
        CameraDetections("a", [0.0, 1.0], [[1, 2]])
    with pytest.raises(InvalidInputError, match="distinct"):
        PixelDetections((CameraDetections("a", [0.0], [[1, 2]]),) * 2)
    with pytest.raises(InvalidInputError, match="PointTrack"):
        PointDetections({"a": "not a track"})
