"""Dataset files: round trip, byte-identical writes, and clear errors for bad files."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest

import estim
from estim.io import Dataset, Throw, load_dataset, save_dataset
from tests.conftest import thesis_throw


def _dataset(rig, n_throws=2, images=False):
    rng = np.random.default_rng(0)
    t = np.arange(20) * 0.03
    throws = []
    for _ in range(n_throws):
        p = thesis_throw(t)
        uv = rig.project(p) + rng.normal(scale=0.5, size=(20, 2, 2))
        uv[3, 1] = np.nan
        img = np.zeros((20, 2, 240, 320, 3), np.uint8) if images else None
        throws.append(Throw(t, uv, p, np.gradient(p, t, axis=0), p[0], np.array([-6.3, -1.575, 3.75]), img))
    return Dataset(rig, tuple(throws), {"scenario": {"name": "test"}, "seed": 3, "mode": "analytic"})


def test_round_trip(tmp_path, rig):
    ds = _dataset(rig, images=True)
    path = save_dataset(ds, tmp_path / "d.npz")
    back = load_dataset(path)
    assert len(back) == 2 and back.seed == 3 and back.scenario_name == "test"
    for a, b in zip(ds.throws, back.throws):
        np.testing.assert_array_equal(a.uv_px, b.uv_px)
        np.testing.assert_array_equal(a.p_world_true, b.p_world_true)
        assert b.images.shape == (20, 2, 240, 320, 3)
    np.testing.assert_array_equal(back.rig.cam_b.T_world_cam, rig.cam_b.T_world_cam)
    assert back.rig.cam_a.name == rig.cam_a.name
    assert isinstance(back.throws[0].track, estim.StereoTrack)


def test_same_content_gives_identical_bytes(tmp_path, rig):
    a = save_dataset(_dataset(rig), tmp_path / "a.npz").read_bytes()
    b = save_dataset(_dataset(rig), tmp_path / "b.npz").read_bytes()
    assert a == b


def test_existing_file_is_not_overwritten(tmp_path, rig):
    path = tmp_path / "d.npz"
    path.write_bytes(b"precious")
    with pytest.raises(estim.DatasetError, match="already exists.*overwrite=True"):
        save_dataset(_dataset(rig), path)
    assert path.read_bytes() == b"precious"
    save_dataset(_dataset(rig), path, overwrite=True)
    assert len(load_dataset(path)) == 2


def test_truncated_file(tmp_path, rig):
    path = save_dataset(_dataset(rig), tmp_path / "d.npz")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(estim.DatasetError, match="truncated or corrupt"):
        load_dataset(path)


def _rewrite(path, edit_meta=None, edit_arrays=None):
    with np.load(path) as npz:
        members = {k: npz[k] for k in npz.files}
    meta = json.loads(members["metadata"].tobytes())
    if edit_meta:
        edit_meta(meta)
    if edit_arrays:
        edit_arrays(members)
    members["metadata"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    with zipfile.ZipFile(path, "w") as zf:
        for k, v in members.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, v)
            zf.writestr(k + ".npy", buf.getvalue())


@pytest.mark.parametrize(
    ("edit_meta", "edit_arrays", "message"),
    [
        (lambda m: m.update(schema_version=99), None, "schema version 99"),
        (lambda m: m.update(format="other"), None, "format is 'other'"),
        (None, lambda a: a.update(uv_px=a["uv_px"][:, :, :1]), r"'uv_px' has shape \(2, 20, 1, 2\)"),
        (None, lambda a: a.pop("t_s"), "'t_s' is missing"),
        (None, lambda a: a["t_s"].__setitem__((0, 5), 0.0), r"throw 0: t_s must be strictly increasing"),
        (lambda m: m["cameras"][0].update(K=[[1]]), None, "'cameras' is invalid"),
    ],
)
def test_bad_files_raise_dataset_error(tmp_path, rig, edit_meta, edit_arrays, message):
    path = save_dataset(_dataset(rig), tmp_path / "d.npz")
    _rewrite(path, edit_meta, edit_arrays)
    with pytest.raises(estim.DatasetError, match=message):
        load_dataset(path)


def test_not_a_dataset(tmp_path):
    with pytest.raises(estim.DatasetError, match="no such dataset file"):
        load_dataset(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(estim.DatasetError, match="no metadata"):
        load_dataset(tmp_path / "other.npz")
