"""Fuzz: concurrent writers and signals mid-write. Two or more processes saving the same target:
with overwrite=False exactly one wins, the file is whole and is the winner's, no temporary file is
left; with overwrite=True the file is one writer's whole dataset. A SIGINT or SIGTERM in the middle
of a write leaves the old file (or nothing) and no temporary file."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import estim
from estim.errors import OutputExistsError
from estim.io import Dataset, Throw, load_dataset, save_dataset
from estim.io.atomic import write_text_atomic
from tests.conftest import K2, K3, TARGET_CAM2, TARGET_CAM3
from tests.fuzz._common import fuzz_settings

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="fork-based writers (Linux)")
CTX = mp.get_context("fork") if sys.platform == "linux" else None
W, H = 64, 48


def _rig() -> estim.StereoRig:
    cam2 = estim.Camera.look_at(K2, (1.0, -0.5, 1.1), TARGET_CAM2, (W, H), name="cam2")
    cam3 = estim.Camera.look_at(K3, (1.0, 0.5, 1.1), TARGET_CAM3, (W, H), name="cam3")
    return estim.StereoRig(cam2, cam3)


def _dataset(writer: int, n_frames: int) -> Dataset:
    """Writer i's dataset: i + 1 throws, random images (slow to compress: the writes overlap)."""
    rng = np.random.default_rng(writer)
    throws = []
    for _ in range(writer + 1):
        t = np.arange(n_frames) * 0.01
        p = rng.normal(size=(n_frames, 3))
        throws.append(Throw(t, rng.uniform(0, 40, (n_frames, 2, 2)), p, p, p[0], p[1],
                            rng.integers(0, 255, (n_frames, 2, H, W, 3), dtype=np.uint8)))
    return Dataset(_rig(), tuple(throws), {"scenario": {"name": f"writer{writer}"}, "seed": writer})


def _writer(path: str, writer: int, n_frames: int, overwrite: bool, start, results) -> None:
    ds = _dataset(writer, n_frames)
    start.wait()
    try:
        save_dataset(ds, path, overwrite=overwrite)
        results.put((writer, "won"))
    except OutputExistsError:
        results.put((writer, "refused"))
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which fails the test
        results.put((writer, f"{type(exc).__name__}: {exc}"))


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name != "race.npz" and p.name != "old.npz")


@fuzz_settings(6)
@given(n_writers=st.integers(2, 4), overwrite=st.booleans(), n_frames=st.sampled_from([20, 60]),
       existing=st.booleans())
def test_racing_writers(count_case, tmp_path_factory, n_writers, overwrite, n_frames, existing):
    count_case()
    folder = tmp_path_factory.mktemp("race")
    target = folder / "race.npz"
    if existing:
        target.write_bytes(b"the user's file")
    start = CTX.Barrier(n_writers)
    results = CTX.Queue()
    procs = [CTX.Process(target=_writer, args=(str(target), i, n_frames, overwrite, start, results))
             for i in range(n_writers)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    outcome = dict(results.get(timeout=10) for _ in procs)
    assert set(outcome.values()) <= {"won", "refused"}, outcome
    winners = [w for w, o in outcome.items() if o == "won"]
    if existing and not overwrite:
        assert winners == [] and target.read_bytes() == b"the user's file"
    elif overwrite:
        assert len(winners) == n_writers
    else:
        assert len(winners) == 1, outcome
    if winners:
        ds = load_dataset(target)  # whole, and one writer's: never a mix
        writer = len(ds) - 1
        assert writer in winners and ds.scenario_name == f"writer{writer}" and ds.seed == writer
        ref = _dataset(writer, n_frames)
        for a, b in zip(ds.throws, ref.throws):
            np.testing.assert_array_equal(a.images, b.images)
            np.testing.assert_array_equal(a.uv_px, b.uv_px)
    assert _leftovers(folder) == []


def _slow_save(path: str, overwrite: bool) -> None:
    save_dataset(_dataset(3, 150), path, overwrite=overwrite)


@pytest.mark.parametrize(("sig", "old"), [(signal.SIGINT, False), (signal.SIGINT, True), (signal.SIGTERM, True)])
def test_signal_mid_write_leaves_nothing(count_case, tmp_path, sig, old):
    count_case()
    target = tmp_path / ("old.npz" if old else "new.npz")
    if old:
        target.write_bytes(b"the user's old file")
    proc = CTX.Process(target=_slow_save, args=(str(target), old))
    proc.start()
    t_end = time.monotonic() + 60
    while time.monotonic() < t_end and proc.is_alive() and not [p for p in tmp_path.iterdir() if ".tmp" in p.name]:
        time.sleep(0.001)
    assert proc.is_alive(), "the write ended before it could be interrupted"
    time.sleep(0.05)  # well inside the compression of ~28 MB of images
    os.kill(proc.pid, sig)
    proc.join(60)
    assert proc.exitcode != 0
    if old:
        assert target.read_bytes() == b"the user's old file"
    else:
        assert not target.exists()
    assert [p.name for p in tmp_path.iterdir() if p != target] == []


def test_many_text_writers_exactly_one_wins(count_case, tmp_path):
    """16 processes publish a 1 MB text file at the same name: one wins, the text is whole."""
    count_case()
    target = tmp_path / "x.txt"
    start = CTX.Barrier(16)
    results = CTX.Queue()

    def write(i: int) -> None:
        start.wait()
        try:
            write_text_atomic(target, str(i % 10) * 1_000_000)
            results.put("won")
        except OutputExistsError:
            results.put("refused")

    procs = [CTX.Process(target=write, args=(i,)) for i in range(16)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    got = sorted(results.get(timeout=10) for _ in procs)
    assert got.count("won") == 1 and got.count("refused") == 15
    text = target.read_text()
    assert len(text) == 1_000_000 and len(set(text)) == 1
    assert [p.name for p in tmp_path.iterdir()] == ["x.txt"]
