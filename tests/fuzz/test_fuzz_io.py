"""Fuzz: dataset, grid-sample and network files. Random content round-trips or is refused by
`save_dataset` (never written and then refused by `load_dataset`); truncated, bit-flipped and
edited files are a `DatasetError` or a dataset that passes every check."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import estim
from estim.io import Dataset, Throw, load_dataset, save_dataset
from estim.jacnet import JacobianNetwork, load_samples, save_samples
from estim.jacnet.analytic import ScaraPlant, measure_grid
from tests.conftest import K2, K3, TARGET_CAM2, TARGET_CAM3
from tests.fuzz._common import arrays_like, fuzz_settings, nasty_scalars, outcome

N = 6


@pytest.fixture(scope="module")
def rig() -> estim.StereoRig:
    cam2 = estim.Camera.look_at(K2, (1.0, -0.5, 1.1), TARGET_CAM2, (32, 24), name="cam2")
    cam3 = estim.Camera.look_at(K3, (1.0, 0.5, 1.1), TARGET_CAM3, (32, 24), name="cam3")
    return estim.StereoRig(cam2, cam3)


def _good_throw(seed: int, images: bool = False) -> Throw:
    rng = np.random.default_rng(seed)
    t = np.arange(N) * 0.03 + seed
    p = rng.normal(size=(N, 3))
    uv = rng.uniform(0, 30, (N, 2, 2))
    uv[rng.random((N, 2)) < 0.2] = np.nan
    img = rng.integers(0, 255, (N, 2, 24, 32, 3), dtype=np.uint8) if images else None
    return Throw(t, uv, p, rng.normal(size=(N, 3)), p[0].copy(), rng.normal(size=3), img)


@pytest.fixture(scope="module")
def dataset_bytes(rig, tmp_path_factory) -> bytes:
    ds = Dataset(rig, (_good_throw(0), _good_throw(1)), {"scenario": {"name": "fuzz"}, "seed": 1, "mode": "analytic"})
    return save_dataset(ds, tmp_path_factory.mktemp("io") / "d.npz").read_bytes()


FIELDS = {"t_s": (N,), "uv_px": (N, 2, 2), "p_world_true": (N, 3), "v_world_true": (N, 3), "p0_world": (3,),
          "v0_world": (3,)}


@fuzz_settings(120)
@given(data=st.data(), field=st.sampled_from(sorted(FIELDS)),
       meta=st.dictionaries(st.sampled_from(["scenario", "seed", "mode", "versions", "note", "images"]),
                            st.one_of(nasty_scalars.filter(lambda v: not isinstance(v, (np.ndarray, object.__class__))),
                                      st.text(max_size=4), st.dictionaries(st.text(max_size=3), st.text(max_size=3),
                                                                           max_size=2)), max_size=3))
def test_save_refuses_what_load_refuses(count_case, rig, tmp_path_factory, data, field, meta):
    count_case()
    throws = [_good_throw(0), _good_throw(1)]
    fields = {k: getattr(throws[1], k) for k in FIELDS}
    fields[field] = data.draw(arrays_like(FIELDS[field], st.floats(-50, 50)))
    try:
        throws[1] = Throw(**fields)
    except Exception as exc:  # noqa: BLE001 - Throw is a plain value: no checks of its own
        raise AssertionError(f"Throw(...) raised {exc!r}") from exc
    ok, ds = outcome(Dataset, rig, tuple(throws), meta)
    if not ok:
        return
    path = tmp_path_factory.mktemp("s") / "d.npz"
    ok, _ = outcome(save_dataset, ds, path)
    if not ok:
        assert list(path.parent.iterdir()) == [], "a refused save left a file"
        return
    ok, back = outcome(load_dataset, path)
    assert ok, f"save_dataset wrote a file that load_dataset refuses: {back}"
    for k in FIELDS:
        np.testing.assert_array_equal(getattr(back.throws[1], k), np.asarray(fields[k], dtype=float))
    repr(back)


def _flip(data: bytes, positions: list[int], masks: list[int]) -> bytes:
    out = bytearray(data)
    for pos, mask in zip(positions, masks):
        out[pos % len(out)] ^= mask
    return bytes(out)


def _check_loaded_or_refused(path: Path) -> None:
    ok, ds = outcome(load_dataset, path)
    if ok:  # a flip that left the file valid (e.g. in a NaN payload or a zip comment): a whole dataset
        repr(ds)
        for th in ds.throws:
            assert np.isfinite(th.t_s).all() and np.isfinite(th.p_world_true).all()
            estim.StereoTrack(th.t_s, th.uv_px)
    else:
        assert isinstance(ds, estim.DatasetError), ds


@fuzz_settings(150)
@given(cut=st.floats(0, 1, exclude_max=True), positions=st.lists(st.integers(0, 2**31), min_size=1, max_size=4),
       masks=st.lists(st.integers(1, 255), min_size=4, max_size=4), mode=st.sampled_from(["truncate", "flip", "both"]))
def test_damaged_dataset_files(count_case, tmp_path_factory, dataset_bytes, cut, positions, masks, mode):
    count_case()
    data = dataset_bytes
    if mode in ("flip", "both"):
        data = _flip(data, positions, masks)
    if mode in ("truncate", "both"):
        data = data[: int(cut * len(data))]
    path = tmp_path_factory.mktemp("dmg") / "d.npz"
    path.write_bytes(data)
    _check_loaded_or_refused(path)


json_values = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-(2**40), 2**40), st.floats(-1e9, 1e9),
                                     st.text(max_size=6)),
                           lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                   st.dictionaries(st.text(max_size=5), inner, max_size=3)),
                           max_leaves=8)
META_PATHS = [("schema_version",), ("format",), ("n_throws",), ("n_frames",), ("scenario",), ("scenario", "name"),
              ("seed",), ("mode",), ("versions",), ("images",), ("cameras",), ("cameras", 0), ("cameras", 1, "name"),
              ("cameras", 0, "K"), ("cameras", 1, "size_px"), ("cameras", 0, "dist"), ("cameras", 1, "T_world_cam")]


@fuzz_settings(200)
@given(where=st.sampled_from(META_PATHS), value=json_values,
       extra_member=st.sampled_from([None, "t_s", "x", "metadata"]))
def test_edited_metadata(count_case, tmp_path_factory, dataset_bytes, where, value, extra_member):
    count_case()
    with zipfile.ZipFile(io.BytesIO(dataset_bytes)) as zf:
        members = {info.filename: zf.read(info) for info in zf.infolist()}
    meta = json.loads(np.lib.format.read_array(io.BytesIO(members["metadata.npy"])).tobytes())
    node = meta
    for key in where[:-1]:
        node = node[key]
    node[where[-1]] = value
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.frombuffer(json.dumps(meta).encode(), np.uint8))
    members["metadata.npy"] = buf.getvalue()
    path = tmp_path_factory.mktemp("meta") / "d.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, payload in members.items():
            zf.writestr(name, payload)
        if extra_member is not None:
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # zipfile warns of the duplicate: the point
                zf.writestr(f"{extra_member}.npy", members.get(f"{extra_member}.npy", members["t_s.npy"]))
    _check_loaded_or_refused(path)


@pytest.fixture(scope="module")
def jacnet_files(tmp_path_factory) -> dict[str, bytes]:
    plant = ScaraPlant.default()
    samples = measure_grid(plant, shape=(2, 3, 2), spacing_m=0.06)
    folder = tmp_path_factory.mktemp("jac")
    save_samples(samples, folder / "s.npz", truth={"node_p_world": np.zeros((samples.n_nodes, 3))})
    JacobianNetwork.fit(samples).save(folder / "n.npz")
    return {"samples": (folder / "s.npz").read_bytes(), "network": (folder / "n.npz").read_bytes()}


@fuzz_settings(120)
@given(kind=st.sampled_from(["samples", "network"]), cut=st.floats(0.05, 1.0),
       positions=st.lists(st.integers(0, 2**31), min_size=0, max_size=3),
       masks=st.lists(st.integers(1, 255), min_size=3, max_size=3))
def test_damaged_jacnet_files(count_case, tmp_path_factory, jacnet_files, kind, cut, positions, masks):
    count_case()
    data = _flip(jacnet_files[kind], positions, masks)
    data = data[: max(1, int(cut * len(data)))]
    path = tmp_path_factory.mktemp("jd") / "f.npz"
    path.write_bytes(data)
    load = load_samples if kind == "samples" else JacobianNetwork.load
    ok, out = outcome(load, path)
    if not ok:
        assert isinstance(out, estim.DatasetError), out


@fuzz_settings(40)
@given(arrays=st.dictionaries(st.text("abcdefgh_", min_size=1, max_size=6),
                              st.one_of(hnp.arrays(st.sampled_from([np.float64, np.int32, np.uint8, np.bool_]),
                                                   hnp.array_shapes(max_dims=3, max_side=4)),
                                        st.just(np.array([object()], dtype=object))), max_size=4),
       meta=st.dictionaries(st.text(max_size=4), json_values, max_size=3))
def test_write_npz_round_trip(count_case, tmp_path_factory, arrays, meta):
    """The shared writer: round-trips numbers exactly, refuses objects and non-JSON metadata."""
    from estim.io.npz import read_npz, write_npz

    count_case()
    path = tmp_path_factory.mktemp("npz") / "f.npz"
    meta = dict(meta, format="fuzz")
    ok, _ = outcome(write_npz, path, arrays, meta)
    if not ok:
        assert not path.exists() and list(path.parent.iterdir()) == []
        return
    members, back = read_npz(path, format_name="fuzz")
    assert sorted(members) == sorted(arrays) and back == json.loads(json.dumps(meta, sort_keys=True))
    for k, v in arrays.items():
        np.testing.assert_array_equal(members[k], v)
        assert members[k].dtype == v.dtype
