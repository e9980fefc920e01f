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


# ---------------------------------------------------------------------- one validator, decoding errors
def _bad_throw(rig, **changes):
    ds = _dataset(rig, n_throws=1)
    th = ds.throws[0]
    fields = {k: getattr(th, k) for k in ("t_s", "uv_px", "p_world_true", "v_world_true", "p0_world", "v0_world")}
    fields.update(changes)
    return Dataset(rig, (Throw(**fields),), ds.metadata)


@pytest.mark.parametrize(
    ("edit_meta", "edit_arrays", "message"),
    [
        (None, lambda a: a["p0_world"].__setitem__((0, 1), np.nan), "'p0_world' holds NaN or inf"),
        (None, lambda a: a["v0_world"].__setitem__((1, 2), np.inf), "'v0_world' holds NaN or inf"),
        (None, lambda a: a["p_world_true"].__setitem__((0, 3, 0), np.nan), "'p_world_true' holds NaN or inf"),
        (lambda m: m.update(scenario="lund2002"), None, "'scenario' must be an object"),
        (lambda m: m.update(versions=["numpy"]), None, "'versions' must be an object of strings"),
        (lambda m: m.update(seed=-1), None, "'seed' must be a non-negative integer"),
        (lambda m: m.update(seed=True), None, "'seed' must be a non-negative integer"),
        (lambda m: m.update(schema_version=True), None, "schema version True"),
        (lambda m: m.update(n_frames=20.0), None, "not positive integers"),
        (lambda m: m.update(n_throws=10**9), None, "more than the limit"),
        (lambda m: m["cameras"][0].update(name=7), None, "camera name must be a non-empty string"),
        (lambda m: m["cameras"][0].update(size_px=[320.5, 240]), None, r"size_px\[0\] must be an integer"),
        (lambda m: m["cameras"][0].update(size_px=[True, 240]), None, r"size_px\[0\] must be an integer"),
        (lambda m: m.update(cameras="two"), None, "'cameras' is malformed"),
        (None, lambda a: a.update(extra=np.zeros(3)), "'extra' is not part of a dataset"),
    ],
)
def test_more_bad_files_raise_dataset_error(tmp_path, rig, edit_meta, edit_arrays, message):
    path = save_dataset(_dataset(rig), tmp_path / "d.npz")
    _rewrite(path, edit_meta, edit_arrays)
    with pytest.raises(estim.DatasetError, match=message):
        load_dataset(path)


def test_null_versions_and_missing_scenario_still_load_and_print(tmp_path, rig):
    path = save_dataset(_dataset(rig), tmp_path / "d.npz")
    _rewrite(path, lambda m: (m.update(versions=None), m.pop("scenario")))
    ds = load_dataset(path)
    assert ds.versions == {} and ds.scenario_name == "?" and "seed=3" in repr(ds)


def test_bit_flips_and_duplicate_members_are_dataset_errors(tmp_path, rig):
    path = save_dataset(_dataset(rig), tmp_path / "d.npz")
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("uv_px.npy")
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    for offset in (5, info.compress_size // 2, info.compress_size - 3):
        flipped = bytearray(data)
        flipped[start + offset] ^= 0x5A
        path.write_bytes(bytes(flipped))
        with pytest.raises(estim.DatasetError, match="truncated or corrupt"):
            load_dataset(path)
    path.write_bytes(bytes(data))
    with zipfile.ZipFile(path, "a") as zf, pytest.warns(UserWarning, match="Duplicate name"):
        zf.writestr("t_s.npy", zf.read("t_s.npy"))
    with pytest.raises(estim.DatasetError, match="'t_s.npy' appears more than once"):
        load_dataset(path)


def test_not_npz_and_folder(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(estim.DatasetError, match="not a readable dataset file"):
        load_dataset(tmp_path / "notes.txt")
    with pytest.raises(estim.DatasetError, match="is not a dataset file"):
        load_dataset(tmp_path)
    np.save(tmp_path / "pickled.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with zipfile.ZipFile(tmp_path / "p.npz", "w") as zf:
        zf.write(tmp_path / "pickled.npy", "metadata.npy")
    with pytest.raises(estim.DatasetError, match="holds Python objects"):
        load_dataset(tmp_path / "p.npz")


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"t_s": np.arange(20)[::-1] * 0.03}, "throw 0: t_s must be strictly increasing"),
        ({"uv_px": np.zeros(20)}, r"throw 0: uv_px has shape \(20,\), expected \(20, 2, 2\)"),
        ({"p0_world": np.array([np.nan, 0, 0])}, "'p0_world' holds NaN or inf"),
        ({"v_world_true": np.full((20, 3), np.inf)}, "'v_world_true' holds NaN or inf"),
        ({"uv_px": np.full((20, 2, 2), True)}, "uv_px must be numeric, got booleans"),
        ({"t_s": np.arange(15) * 0.03}, r"uv_px has shape \(20, 2, 2\), expected \(15, 2, 2\)"),
    ],
)
def test_save_refuses_what_load_would_refuse(tmp_path, rig, changes, message):
    path = tmp_path / "d.npz"
    with pytest.raises(estim.DatasetError, match=message):
        save_dataset(_bad_throw(rig, **changes), path)
    assert list(tmp_path.iterdir()) == []


def test_save_refuses_bad_metadata_and_suffix(tmp_path, rig):
    ds = _dataset(rig)
    for meta, message in (({"scenario": "x"}, "'scenario' must be an object"), ({"seed": 1.5}, "'seed'"),
                          ({"note": float("nan")}, "JSON without NaN"), ({"note": object()}, "JSON without NaN")):
        with pytest.raises(estim.DatasetError, match=message):
            save_dataset(Dataset(rig, ds.throws, meta), tmp_path / "d.npz")
    with pytest.raises(estim.DatasetError, match="ends in .npz"):
        save_dataset(ds, tmp_path / "d.txt")
    with pytest.raises(estim.DatasetError, match="does not exist"):
        save_dataset(ds, tmp_path / "nodir" / "d.npz")
    (tmp_path / "afile").write_text("x")
    with pytest.raises(estim.DatasetError, match="does not exist|not a folder"):
        save_dataset(ds, tmp_path / "afile" / "d.npz")
    (tmp_path / "adir.npz").mkdir()
    with pytest.raises(estim.DatasetError, match="is a folder"):
        save_dataset(ds, tmp_path / "adir.npz", overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir.npz", "afile"]
