"""OpenCV rig files written by cv2 itself: calibrations read by estim project as cv2.projectPoints does."""

from __future__ import annotations

import numpy as np
import pytest

import estim
from estim.errors import DatasetError
from estim.io import load_rig, load_rig_file, save_rig

cv2 = pytest.importorskip("cv2")

SIZE = (640, 480)
K_TRUE = np.array([[520.0, 0.0, 322.5], [0.0, 518.0, 241.0], [0.0, 0.0, 1.0]])
DIST_TRUE = np.array([-0.21, 0.08, 0.0012, -0.0007, -0.01])


def _board() -> np.ndarray:
    """A 9 x 6 chessboard's inner corners [m], 25 mm squares, in the board's frame (z = 0)."""
    j, i = np.mgrid[0:6, 0:9]
    return np.column_stack([i.ravel() * 0.025, j.ravel() * 0.025, np.zeros(54)]).astype(np.float32)


def _views(rng: np.random.Generator, n: int = 12) -> list[tuple[np.ndarray, np.ndarray]]:
    """Board poses (rvec, tvec), world (board) -> camera, that keep the board in view."""
    out = []
    for _ in range(n):
        rvec = rng.normal(0, 0.3, 3)
        tvec = np.array([-0.1, -0.06, 0.55]) + rng.normal(0, 0.04, 3)
        out.append((rvec, tvec))
    return out


def _project(obj, rvec, tvec, K, dist):
    uv, _ = cv2.projectPoints(np.asarray(obj, dtype=np.float64), np.asarray(rvec, dtype=np.float64),
                              np.asarray(tvec, dtype=np.float64), K, dist)
    return uv.reshape(-1, 2)


def _write(path, entries):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for key, value in entries:
        fs.write(key, value)
    fs.release()


@pytest.fixture(scope="module")
def calibration():
    """cv2.calibrateCamera on a synthetic chessboard seen in 12 views, with a little pixel noise."""
    rng = np.random.default_rng(3)
    obj = _board()
    views = _views(rng)
    img = [(_project(obj, r, t, K_TRUE, DIST_TRUE) + rng.normal(0, 0.05, (54, 2))).astype(np.float32)
           for r, t in views]
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera([obj] * len(img), img, SIZE, None, None)
    assert rms < 0.2
    return K, dist, rvecs, tvecs


@pytest.mark.parametrize("suffix", [".yml", ".xml", ".json"])
def test_calibrate_camera_output_projects_as_cv2(tmp_path, calibration, suffix):
    K, dist, rvecs, tvecs = calibration
    path = tmp_path / f"left{suffix}"
    # the keys of OpenCV's samples/cpp/calibration.cpp, plus the camera's pose as rvec/tvec
    _write(path, [("calibration_time", "Tue Dec 22 12:00:00 2026"), ("nframes", len(rvecs)),
                  ("image_width", SIZE[0]), ("image_height", SIZE[1]), ("board_width", 9), ("board_height", 6),
                  ("square_size", 0.025), ("flags", 0), ("camera_matrix", K), ("distortion_coefficients", dist),
                  ("avg_reprojection_error", 0.05), ("rvec", rvecs[0]), ("tvec", tvecs[0])])
    rig = load_rig(path)
    cam = rig.cameras[0]
    assert cam.name == "left" and cam.size_px == SIZE
    p = np.random.default_rng(0).uniform([-0.3, -0.2, 0.0], [0.4, 0.3, 0.3], (200, 3))
    np.testing.assert_allclose(cam.project(p), _project(p, rvecs[0], tvecs[0], K, dist), rtol=0, atol=1e-9)


def test_r_t_pose_and_eight_coefficients(tmp_path, calibration):
    K, dist, rvecs, tvecs = calibration
    R, _ = cv2.Rodrigues(rvecs[1])
    d8 = np.zeros((8, 1))
    d8[:5, 0] = dist.ravel()
    _write(tmp_path / "c.yml", [("image_width", 640), ("image_height", 480), ("camera_matrix", K),
                                ("distortion_coefficients", d8), ("R", R), ("T", tvecs[1])])
    cam = load_rig(tmp_path / "c.yml").cameras[0]
    p = np.random.default_rng(1).uniform(-0.2, 0.3, (50, 3))
    np.testing.assert_allclose(cam.project(p), _project(p, rvecs[1], tvecs[1], K, dist), rtol=0, atol=1e-9)


def test_stereo_calibrate_output_projects_as_cv2(tmp_path, calibration):
    """cv2.stereoCalibrate's result, saved as OpenCV's stereo_calib.cpp saves it (no image size there)."""
    rng = np.random.default_rng(5)
    obj = _board()
    K2 = np.array([[510.0, 0.0, 318.0], [0.0, 511.0, 236.0], [0.0, 0.0, 1.0]])
    D2 = np.array([-0.18, 0.05, -0.0004, 0.0009, 0.0])
    R12, _ = cv2.Rodrigues(np.array([0.02, -0.25, 0.01]))
    T12 = np.array([0.12, 0.005, 0.02])
    img1, img2 = [], []
    for r, t in _views(rng, 14):
        R1, _ = cv2.Rodrigues(r)
        r2, _ = cv2.Rodrigues(R12 @ R1)
        t2 = R12 @ t + T12
        img1.append((_project(obj, r, t, K_TRUE, DIST_TRUE) + rng.normal(0, 0.05, (54, 2))).astype(np.float32))
        img2.append((_project(obj, r2, t2, K2, D2) + rng.normal(0, 0.05, (54, 2))).astype(np.float32))
    out = cv2.stereoCalibrate([obj] * len(img1), img1, img2, K_TRUE.copy(), DIST_TRUE.copy(), K2.copy(),
                              D2.copy(), SIZE, flags=cv2.CALIB_USE_INTRINSIC_GUESS)
    _, M1, D1, M2, D2e, R, T = out[:7]
    R1, R2, P1, P2, Q, *_ = cv2.stereoRectify(M1, D1, M2, D2e, SIZE, R, T)
    _write(tmp_path / "intrinsics.yml", [("M1", M1), ("D1", D1), ("M2", M2), ("D2", D2e)])
    _write(tmp_path / "extrinsics.yml", [("R", R), ("T", T), ("R1", R1), ("R2", R2), ("P1", P1), ("P2", P2),
                                         ("Q", Q)])
    paths = [tmp_path / "intrinsics.yml", tmp_path / "extrinsics.yml"]
    with pytest.raises(DatasetError, match="no image size"):
        load_rig(paths)
    rf = load_rig_file(paths, size_px=SIZE)
    assert rf.format == "opencv-stereo" and rf.rig.names == ("cam1", "cam2")
    assert isinstance(rf.rig, estim.StereoRig)
    p = np.random.default_rng(2).uniform([-0.2, -0.2, 0.4], [0.3, 0.2, 0.9], (100, 3))
    a, b = rf.rig.cameras
    np.testing.assert_allclose(a.project(p), _project(p, np.zeros(3), np.zeros(3), M1, D1), rtol=0, atol=1e-9)
    rvec2, _ = cv2.Rodrigues(R)
    np.testing.assert_allclose(b.project(p), _project(p, rvec2, T, M2, D2e), rtol=0, atol=1e-9)
    # one file holding all the keys reads the same; the saved file reads back the same numbers
    again = load_rig(save_rig(rf.rig, tmp_path / "stereo.yml", "opencv-stereo"))
    for c1, c2 in zip(rf.rig.cameras, again.cameras):
        np.testing.assert_allclose(c2.T_world_cam, c1.T_world_cam, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(c2.K, c1.K)


@pytest.mark.parametrize("name", ["cam.yml", "cam.xml"])
def test_cv2_reads_what_estim_writes(tmp_path, name):
    K = np.array([[500.0, 0.0, 319.5], [0.0, 501.0, 239.5], [0.0, 0.0, 1.0]])
    cam = estim.Camera.look_at(K, (1.0, -2.0, 1.5), (0.0, 0.0, 0.5), (640, 480),
                               dist=[0.1, -0.05, 1e-5, 2e-4, 0.01])
    (path,) = save_rig(estim.Rig([cam]), tmp_path / name, "opencv")
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    K_cv, d_cv = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat()
    rvec, tvec = fs.getNode("rvec").mat(), fs.getNode("tvec").mat()
    assert int(fs.getNode("image_width").real()) == 640 and int(fs.getNode("image_height").real()) == 480
    fs.release()
    p = np.random.default_rng(0).uniform(-0.5, 0.5, (40, 3))
    np.testing.assert_allclose(_project(p, rvec, tvec, K_cv, d_cv), cam.project(p), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(d_cv.ravel(), cam.dist)


def test_round_trip_of_cv2_written_file_keeps_the_numbers(tmp_path, calibration):
    K, dist, rvecs, tvecs = calibration
    _write(tmp_path / "a.yml", [("image_width", 640), ("image_height", 480), ("camera_matrix", K),
                                ("distortion_coefficients", dist), ("rvec", rvecs[2]), ("tvec", tvecs[2])])
    (out,) = save_rig(load_rig(tmp_path / "a.yml"), tmp_path / "b.yml", "opencv")
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    for key, want in (("camera_matrix", K), ("distortion_coefficients", dist), ("rvec", rvecs[2]),
                      ("tvec", tvecs[2])):
        np.testing.assert_allclose(fs.getNode(key).mat().ravel(), np.ravel(want), rtol=0, atol=1e-12, err_msg=key)
    fs.release()


def test_fisheye_and_rational_terms_are_refused_by_key(tmp_path, calibration):
    K = calibration[0]
    d8 = np.zeros((8, 1))
    d8[5, 0] = 0.3
    _write(tmp_path / "r.yml", [("image_width", 640), ("image_height", 480), ("camera_matrix", K),
                                ("distortion_coefficients", d8)])
    with pytest.raises(DatasetError, match=r"r\.yml: distortion_coefficients.*k4=0\.3"):
        load_rig(tmp_path / "r.yml")
    bad_R = np.eye(3) * 1.01
    _write(tmp_path / "s.xml", [("image_width", 640), ("image_height", 480), ("camera_matrix", K),
                                ("R", bad_R), ("T", np.zeros((3, 1)))])
    with pytest.raises(DatasetError, match=r"s\.xml: R is not a rotation"):
        load_rig(tmp_path / "s.xml")
    # the calibration tutorial's (samples/cpp/tutorial_code/calib3d) flag for fisheye coefficients
    _write(tmp_path / "f.yml", [("image_width", 640), ("image_height", 480), ("fisheye_model", 1),
                                ("camera_matrix", K), ("distortion_coefficients", np.zeros((4, 1)))])
    with pytest.raises(DatasetError, match=r"f\.yml: fisheye_model = 1"):
        load_rig(tmp_path / "f.yml")
    nan_K = K.copy()
    nan_K[0, 2] = np.nan
    for suffix in (".yml", ".xml", ".json"):
        _write(tmp_path / f"n{suffix}", [("image_width", 640), ("image_height", 480), ("camera_matrix", nan_K)])
        with pytest.raises(DatasetError, match=rf"n\{suffix}: camera_matrix\[2\].*not finite"):
            load_rig(tmp_path / f"n{suffix}")


def test_from_opencv_projects_as_cv2_project_points():
    rng = np.random.default_rng(11)
    for _ in range(10):
        rvec, tvec = rng.normal(0, 0.8, 3), np.array([0.0, 0.0, 2.0]) + rng.normal(0, 0.2, 3)
        cam = estim.Camera.from_opencv(K_TRUE, rvec, tvec, SIZE, dist=DIST_TRUE[:4])
        p_cam = rng.uniform([-0.4, -0.3, 1.0], [0.4, 0.3, 2.0], (30, 3))
        R, _ = cv2.Rodrigues(rvec)
        p_world = (p_cam - tvec) @ R  # R^T (p_cam - t): points in front of the camera
        np.testing.assert_allclose(cam.project(p_world), _project(p_world, rvec, tvec, K_TRUE, DIST_TRUE[:4]),
                                   rtol=0, atol=1e-9)


def test_cv2_files_with_bom_and_crlf(tmp_path, calibration):
    K, dist, rvecs, tvecs = calibration
    entries = [("image_width", 640), ("image_height", 480), ("camera_matrix", K), ("distortion_coefficients", dist),
               ("rvec", rvecs[0]), ("tvec", tvecs[0])]
    for suffix in (".yml", ".xml"):
        _write(tmp_path / f"a{suffix}", entries)
        damaged = tmp_path / f"b{suffix}"
        damaged.write_bytes(b"\xef\xbb\xbf" + (tmp_path / f"a{suffix}").read_bytes().replace(b"\n", b"\r\n"))
        a, b = load_rig(tmp_path / f"a{suffix}").cameras[0], load_rig(damaged).cameras[0]
        np.testing.assert_array_equal(a.T_world_cam, b.T_world_cam)
        np.testing.assert_array_equal(a.K, b.K)


def test_the_opencv_3_and_4_yaml_directive(tmp_path, calibration):
    """OpenCV before 5 starts its YAML with ``%YAML:1.0``, which plain YAML parsers refuse."""
    K, dist, rvecs, tvecs = calibration
    _write(tmp_path / "new.yml", [("image_width", 640), ("image_height", 480), ("camera_matrix", K),
                                  ("distortion_coefficients", dist), ("rvec", rvecs[0]), ("tvec", tvecs[0])])
    text = (tmp_path / "new.yml").read_text()
    assert text.startswith("%YAML")
    (tmp_path / "old.yml").write_text("%YAML:1.0\n" + text.split("\n", 1)[1])
    a, b = load_rig(tmp_path / "new.yml").cameras[0], load_rig(tmp_path / "old.yml").cameras[0]
    np.testing.assert_array_equal(a.T_world_cam, b.T_world_cam)
    np.testing.assert_array_equal(a.dist, b.dist)


def test_ros_stereo_pair_posed_from_its_rectification(tmp_path):
    """ROS's stereo calibration writes OpenCV's stereoRectify output as camera_info: the pair's pose follows."""
    K2 = np.array([[510.0, 0.0, 318.0], [0.0, 511.0, 236.0], [0.0, 0.0, 1.0]])
    D2 = np.array([-0.18, 0.05, -0.0004, 0.0009, 0.0])
    R, _ = cv2.Rodrigues(np.array([0.02, -0.25, 0.01]))
    T = np.array([-0.12, 0.005, 0.02])
    R1, R2, P1, P2, *_ = cv2.stereoRectify(K_TRUE, DIST_TRUE, K2, D2, SIZE, R, T.reshape(3, 1))

    def rows(M):
        return ", ".join(repr(float(v)) for v in np.ravel(M))

    def info(name, K, D, Rr, P):
        return (f"image_width: 640\nimage_height: 480\ncamera_name: {name}\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
                f"  data: [{rows(K)}]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n"
                f"  data: [{rows(D)}]\nrectification_matrix:\n  rows: 3\n  cols: 3\n  data: [{rows(Rr)}]\n"
                f"projection_matrix:\n  rows: 3\n  cols: 4\n  data: [{rows(P)}]\n")

    (tmp_path / "left.yaml").write_text(info("left", K_TRUE, DIST_TRUE, R1, P1))
    (tmp_path / "right.yaml").write_text(info("right", K2, D2, R2, P2))
    left, right = load_rig([tmp_path / "left.yaml", tmp_path / "right.yaml"]).cameras
    np.testing.assert_array_equal(left.T_world_cam, np.eye(4))
    np.testing.assert_allclose(right.T_cam_world[:3, :3], R, rtol=0, atol=1e-9)
    np.testing.assert_allclose(right.T_cam_world[:3, 3], T, rtol=0, atol=1e-9)
    p = np.random.default_rng(4).uniform([-0.3, -0.2, 0.8], [0.3, 0.2, 1.5], (20, 3))
    rvec, _ = cv2.Rodrigues(R)
    np.testing.assert_allclose(right.project(p), _project(p, rvec, T, K2, D2), rtol=0, atol=1e-9)
