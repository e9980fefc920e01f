"""The table-tennis loader on the real files, and its errors on broken copies."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from estim import PointTrack
from estim.errors import DatasetError
from estim.io.flights import PREDICTORS, default_root, load_table_tennis


@pytest.fixture(scope="module")
def data():
    return load_table_tennis()


def test_shipped_copy_is_the_datasets_folder():
    root = default_root()
    assert (root / "trajectories.csv").is_file() and (root / "LICENSE").is_file()
    repo_copy = Path(__file__).resolve().parents[2] / "datasets" / "table_tennis_125hz"
    assert (root / "trajectories.csv").read_bytes() == (repo_copy / "trajectories.csv").read_bytes()


def test_row_counts_and_folds(data):
    assert len(data.shots) == 167
    assert sum(s.n_frames for s in data.shots) == 13_735
    assert min(s.n_frames for s in data.shots) == 61 and max(s.n_frames for s in data.shots) == 125
    assert [s.shot_id for s in data.shots] == [f"shot_{i:04d}" for i in range(167)]
    left_out = [s for s in data.shots if not s.used_in_evaluation]
    assert [s.shot_id for s in left_out] == ["shot_0138"] and left_out[0].cv_fold is None
    folds = np.bincount([s.cv_fold for s in data.evaluated])
    assert folds.tolist() == [34, 33, 33, 33, 33]


def test_tracks_are_metres_and_seconds(data):
    tr = data.shot("shot_0000").track
    assert isinstance(tr, PointTrack)
    np.testing.assert_allclose(tr.p_world[0], [0.22527, -1.46913, 0.3927])
    assert tr.t_s[0] == pytest.approx(1377.8711)
    allp = np.concatenate([s.track.p_world for s in data.shots])
    assert np.abs(allp[:, :2]).max() < 3.0 and allp[:, 2].max() < 1.5  # metres, not millimetres
    np.testing.assert_allclose(data.corners_m[0], [0.85847, 1.41157, -0.05795])


def test_gaps(data):
    """Missing frames are absent rows: 12,563 single periods, 996 double, 8 triple, 1 quadruple."""
    period = 0.00804
    steps = np.concatenate([np.round(np.diff(s.track.t_s) / period).astype(int) for s in data.shots])
    assert np.bincount(steps).tolist() == [0, 12_563, 996, 8, 1]
    assert sum(1 for s in data.shots if (np.round(np.diff(s.track.t_s) / period) == 1).all()) == 33


def test_published_scores(data):
    assert len(data.scores) == 498
    status = [s.status for s in data.scores]
    assert status.count("ok") == 474 and status.count("no_z_e_crossing_after_bounce") == 18
    assert status.count("no_bounce") == 6
    for name, median in zip(PREDICTORS, (101.9, 88.2, 108.3), strict=True):
        err = [s.error_mm for s in data.scores_of(name).values() if s.status == "ok"]
        assert np.median(err) == pytest.approx(median, abs=0.05)
    assert [(c.predictor_a, c.predictor_b, c.n_paired_shots) for c in data.comparisons][0] == \
        ("Physics-only", "Hybrid-GP", 158)


def _broken_copy(tmp_path: Path, name: str, edit) -> Path:
    root = tmp_path / "tt"
    shutil.copytree(default_root(), root)
    path = root / name
    path.write_text(edit(path.read_text()))
    return root


@pytest.mark.parametrize(("name", "edit", "match"), [
    ("trajectories.csv", lambda s: s.replace("shot_id,t_s,x_mm", "shot,t_s,x_mm", 1), "header"),
    ("trajectories.csv", lambda s: "\n".join(s.splitlines()[:-1]) + "\n", "n_frames"),
    ("trajectories.csv", lambda s: s.replace("225.27", "abc", 1), "not a number"),
    ("trajectories.csv", lambda s: s.replace("225.27", "inf", 1), "not finite"),
    ("shot_index.csv", lambda s: s.replace("shot_0000,95,True,3", "shot_0000,95,True,7"), "cv_fold"),
    ("crossing_errors.csv", lambda s: s.replace(",ok,", ",good,", 1), "status"),
    ("crossing_errors.csv", lambda s: s.replace("Physics-only,ok,1821.8313", "Physics-only,no_bounce,1821.8313", 1),
     "given"),
    ("latency.csv", lambda s: s.replace("shot_0165,0,Hybrid-GP", "shot_0165,1,Hybrid-GP", 1), "key"),
    ("table_corners.csv", lambda s: s.replace("top_left", "top", 1), "corners"),
])
def test_broken_files_raise_dataset_error(tmp_path, name, edit, match):
    with pytest.raises(DatasetError, match=match):
        load_table_tennis(_broken_copy(tmp_path, name, edit))


def test_missing_folder_and_file(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        load_table_tennis(tmp_path / "nowhere")
    root = tmp_path / "tt"
    shutil.copytree(default_root(), root)
    (root / "latency.csv").unlink()
    with pytest.raises(DatasetError, match="latency.csv is missing"):
        load_table_tennis(root)
