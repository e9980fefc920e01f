"""Stereo-throw dataset files: arrays plus JSON metadata in one ``.npz``.

The schema is documented in ``datasets/README.md``. Files are written
deterministically (fixed zip timestamps, sorted members, no pickles), so the same
scenario and seed give byte-identical files, and loaded back with every shape
checked: a truncated, mis-shaped or wrong-version file raises `DatasetError`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from estim.errors import DatasetError, EstimError, OutputExistsError
from estim.geometry.camera import Camera, StereoRig
from estim.io.npz import read_npz, write_npz
from estim.tracks import StereoTrack
from estim.typing import FloatArray, NDArray

SCHEMA_VERSION = 1
FORMAT_NAME = "estim.stereo_throws"


@dataclass(frozen=True, eq=False)
class Throw:
    """One recorded throw.

    Attributes
    ----------
    t_s : array, shape (N,)
        Frame times [s] from release.
    uv_px : array, shape (N, 2, 2)
        Detections [px] (frame, camera, (u, v)); NaN = missing.
    p_world_true, v_world_true : array, shape (N, 3)
        Simulated ball position [m] and velocity [m/s] at the frame times.
    p0_world, v0_world : array, shape (3,)
        Release state [m], [m/s].
    images : array, shape (N, 2, H, W, 3), uint8, optional
        The rendered frames, when the dataset was made with images.
    """

    t_s: FloatArray
    uv_px: FloatArray
    p_world_true: FloatArray
    v_world_true: FloatArray
    p0_world: FloatArray
    v0_world: FloatArray
    images: NDArray[np.uint8] | None = None

    @property
    def track(self) -> StereoTrack:
        return StereoTrack(self.t_s, self.uv_px)


@dataclass(frozen=True, eq=False)
class Dataset:
    """Throws recorded with one rig, and what made them.

    `metadata` holds the schema version, the scenario (its name and full
    content), the seed, the detection mode, the cameras and package versions.
    """

    rig: StereoRig
    throws: tuple[Throw, ...]
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def scenario_name(self) -> str:
        return str(self.metadata.get("scenario", {}).get("name", "?"))

    @property
    def seed(self) -> int | None:
        return self.metadata.get("seed")

    def __len__(self) -> int:
        return len(self.throws)

    def __repr__(self) -> str:
        n = self.throws[0].t_s.shape[0] if self.throws else 0
        imgs = "with images" if self.throws and self.throws[0].images is not None else "no images"
        return (f"Dataset({self.scenario_name!r}, seed={self.seed}, {len(self.throws)} throw(s) of {n} frames, "
                f"mode={self.metadata.get('mode')}, {imgs})")


# ---------------------------------------------------------------------- cameras as JSON
def camera_to_dict(cam: Camera) -> dict[str, Any]:
    return {
        "name": cam.name,
        "K": cam.K.tolist(),
        "T_world_cam": cam.T_world_cam.tolist(),
        "size_px": list(cam.size_px),
        "dist": None if cam.dist is None else cam.dist.tolist(),
    }


def camera_from_dict(d: dict[str, Any]) -> Camera:
    return Camera(np.array(d["K"]), np.array(d["T_world_cam"]), tuple(d["size_px"]),
                  None if d.get("dist") is None else np.array(d["dist"]), d.get("name", "cam"))


# ---------------------------------------------------------------------- writing
def _stack(throws: tuple[Throw, ...], name: str) -> np.ndarray:
    return np.stack([getattr(t, name) for t in throws])


def save_dataset(dataset: Dataset, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write `dataset` to `path` (``.npz``).

    Raises `DatasetError` if the file exists and `overwrite` is False, or if
    the throws have different lengths or only some have images.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise OutputExistsError(path, "dataset")
    throws = dataset.throws
    if not throws:
        raise DatasetError("a dataset needs at least one throw")
    lengths = {t.t_s.shape[0] for t in throws}
    if len(lengths) != 1:
        raise DatasetError(f"all throws must have the same number of frames, got {sorted(lengths)}")
    with_images = [t.images is not None for t in throws]
    if any(with_images) and not all(with_images):
        raise DatasetError("either every throw has images or none has")
    arrays: dict[str, np.ndarray] = {
        "t_s": _stack(throws, "t_s").astype(np.float64),
        "uv_px": _stack(throws, "uv_px").astype(np.float64),
        "p_world_true": _stack(throws, "p_world_true").astype(np.float64),
        "v_world_true": _stack(throws, "v_world_true").astype(np.float64),
        "p0_world": _stack(throws, "p0_world").astype(np.float64),
        "v0_world": _stack(throws, "v0_world").astype(np.float64),
    }
    if all(with_images):
        arrays["images"] = _stack(throws, "images").astype(np.uint8)
    meta = dict(dataset.metadata)
    meta.update({
        "format": FORMAT_NAME,
        "schema_version": SCHEMA_VERSION,
        "cameras": [camera_to_dict(c) for c in dataset.rig.cameras],
        "n_throws": len(throws),
        "n_frames": lengths.pop(),
        "arrays": {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k, v in sorted(arrays.items())},
    })
    return write_npz(path, arrays, meta, overwrite=overwrite, what="dataset")


# ---------------------------------------------------------------------- reading
def load_dataset(path: str | Path) -> Dataset:
    """Read and validate a dataset file written by `save_dataset`.

    Raises
    ------
    DatasetError
        If the file is missing, truncated or not a dataset, of another schema
        version, or its arrays do not have the shapes its metadata declares.
    """
    path = Path(path)
    members, meta = read_npz(path, format_name=FORMAT_NAME, what="dataset file")
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise DatasetError(f"{path}: schema version {meta.get('schema_version')!r}; this estim reads version "
                           f"{SCHEMA_VERSION} (regenerate it with `estim dataset make`)")
    n_throws, n_frames = meta.get("n_throws"), meta.get("n_frames")
    if not isinstance(n_throws, int) or not isinstance(n_frames, int) or n_throws < 1 or n_frames < 1:
        raise DatasetError(f"{path}: metadata n_throws / n_frames are not positive integers")
    expected = {
        "t_s": (n_throws, n_frames),
        "uv_px": (n_throws, n_frames, 2, 2),
        "p_world_true": (n_throws, n_frames, 3),
        "v_world_true": (n_throws, n_frames, 3),
        "p0_world": (n_throws, 3),
        "v0_world": (n_throws, 3),
    }
    for key, shape in expected.items():
        if key not in members:
            raise DatasetError(f"{path}: array {key!r} is missing")
        if members[key].shape != shape or members[key].dtype != np.float64:
            raise DatasetError(f"{path}: array {key!r} has shape {members[key].shape} and dtype "
                               f"{members[key].dtype}, expected {shape} float64")
    images = members.get("images")
    if images is not None and (images.dtype != np.uint8 or images.ndim != 6 or images.shape[:3] != (n_throws, n_frames, 2)
                               or images.shape[-1] != 3):
        raise DatasetError(f"{path}: array 'images' has shape {images.shape}, expected "
                           f"({n_throws}, {n_frames}, 2, H, W, 3) uint8")
    try:
        cams = [camera_from_dict(d) for d in meta["cameras"]]
        rig = StereoRig(cams[0], cams[1])
        throws = tuple(
            Throw(t_s=members["t_s"][i], uv_px=members["uv_px"][i], p_world_true=members["p_world_true"][i],
                  v_world_true=members["v_world_true"][i], p0_world=members["p0_world"][i],
                  v0_world=members["v0_world"][i], images=None if images is None else images[i])
            for i in range(n_throws)
        )
    except (KeyError, IndexError, TypeError) as exc:
        raise DatasetError(f"{path}: metadata 'cameras' is malformed: {exc!r}") from None
    except EstimError as exc:
        raise DatasetError(f"{path}: metadata 'cameras' is invalid: {exc}") from None
    for i, th in enumerate(throws):
        try:
            StereoTrack(th.t_s, th.uv_px)  # validates times and detections
        except EstimError as exc:
            raise DatasetError(f"{path}: throw {i}: {exc}") from None
    if images is not None:
        w, h = rig.cam_a.size_px
        if images.shape[3:5] != (h, w):
            raise DatasetError(f"{path}: images are {images.shape[4]}x{images.shape[3]} px, cameras are {w}x{h} px")
    return Dataset(rig=rig, throws=throws, metadata=meta)
