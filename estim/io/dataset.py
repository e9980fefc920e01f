"""Stereo-throw dataset files: arrays plus JSON metadata in one ``.npz``.

The schema is documented in ``datasets/README.md``. Files are written
deterministically (fixed zip timestamps, sorted members, no pickles) and atomically
(`estim.io.atomic`), so the same scenario and seed give byte-identical files and an
interrupted write leaves nothing. One validator (`_validate`) serves the loader and
the saver: a truncated, corrupt, mis-shaped, wrong-typed or wrong-version file
raises `DatasetError`, and `save_dataset` refuses what `load_dataset` would refuse.

One idea, so one module despite its length: the dataset file format (writer, loader and their one validator).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from estim.errors import DatasetError, EstimError, InvalidInputError, OutputExistsError
from estim.geometry.camera import Camera, Rig, StereoRig
from estim.io.npz import read_npz, write_npz
from estim.tracks import PixelTrack, StereoTrack
from estim.typing import FloatArray, NDArray
from estim.validation import as_int, to_float

SCHEMA_VERSION = 1
FORMAT_NAME = "estim.stereo_throws"
# Size limits, shared with `sim.scenario` and `sim.generate` (a clear error instead of minutes of
# silence or a raw MemoryError): 1e5 frames is 1,000 s at 100 Hz; 1e7 frames in all is ~1 GB of arrays.
MAX_FRAMES = 100_000
MAX_THROWS = 100_000
MAX_TOTAL_FRAMES = 10_000_000
MAX_IMAGE_SIDE_PX = 16_384
MAX_CAMERAS = 16


def rig_of(cameras: tuple[Camera, ...] | list[Camera]) -> Rig:
    """The rig of n cameras: a `StereoRig` for two, an `estim.Rig` otherwise."""
    return StereoRig(cameras[0], cameras[1]) if len(cameras) == 2 else Rig(tuple(cameras))


def pixel_track(t_s: FloatArray, uv_px: FloatArray) -> PixelTrack:
    """The track of detections uv_px (N, n, 2): a `StereoTrack` for n = 2, a `PixelTrack` otherwise."""
    return StereoTrack(t_s, uv_px) if np.ndim(uv_px) == 3 and np.shape(uv_px)[1] == 2 else PixelTrack(t_s, uv_px)


@dataclass(frozen=True, eq=False)
class Throw:
    """One recorded throw.

    Attributes
    ----------
    t_s : array, shape (N,)
        Frame times [s] from release.
    uv_px : array, shape (N, n, 2)
        Detections [px] (frame, camera, (u, v)) of the n cameras of the rig; NaN = missing.
    p_world_true, v_world_true : array, shape (N, 3)
        Simulated ball position [m] and velocity [m/s] at the frame times.
    p0_world, v0_world : array, shape (3,)
        Release state [m], [m/s].
    images : array, shape (N, n, H, W, 3), uint8, optional
        The rendered frames, when the dataset was made with images.
    spin_radps : array, shape (3,)
        The ball's true spin omega [rad/s] in world, constant over the flight
        (zero for a ball without spin; stored only when some throw spins).
    """

    t_s: FloatArray
    uv_px: FloatArray
    p_world_true: FloatArray
    v_world_true: FloatArray
    p0_world: FloatArray
    v0_world: FloatArray
    images: NDArray[np.uint8] | None = None
    spin_radps: FloatArray = field(default_factory=lambda: np.zeros(3))

    @property
    def track(self) -> PixelTrack:
        """The detections: a `StereoTrack` for two cameras, a `PixelTrack` for n."""
        return pixel_track(self.t_s, self.uv_px)


@dataclass(frozen=True, eq=False)
class Dataset:
    """Throws recorded with one rig, and what made them.

    `metadata` holds the schema version, the scenario (its name and full
    content), the seed, the detection mode, the cameras and package versions.
    The properties read it defensively: a user-made `Dataset` with odd metadata
    still prints (`save_dataset` refuses to write it, see `validate_metadata`).
    """

    rig: Rig
    throws: tuple[Throw, ...]
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.rig, Rig):
            raise InvalidInputError(f"rig must be an estim.Rig (a StereoRig for two cameras), "
                                    f"got {type(self.rig).__name__}")
        if isinstance(self.throws, (str, bytes)) or not hasattr(self.throws, "__iter__"):
            raise InvalidInputError(f"throws must be a sequence of Throw, got {type(self.throws).__name__}")
        throws = tuple(self.throws)
        for i, th in enumerate(throws):
            if not isinstance(th, Throw):
                raise InvalidInputError(f"throws[{i}] must be a Throw, got {type(th).__name__}")
        object.__setattr__(self, "throws", throws)
        if not isinstance(self.metadata, dict):
            raise InvalidInputError(f"metadata must be a dict, got {type(self.metadata).__name__}")

    @property
    def scenario_name(self) -> str:
        scenario = self.metadata.get("scenario")
        name = scenario.get("name") if isinstance(scenario, dict) else None
        return name if isinstance(name, str) else "?"

    @property
    def seed(self) -> int | None:
        seed = self.metadata.get("seed")
        return seed if isinstance(seed, int) and not isinstance(seed, bool) else None

    @property
    def mode(self) -> str | None:
        mode = self.metadata.get("mode")
        return mode if isinstance(mode, str) else None

    @property
    def versions(self) -> dict[str, str]:
        """Package versions that made the file (empty when unknown)."""
        versions = self.metadata.get("versions")
        if not isinstance(versions, dict):
            return {}
        return {str(k): str(v) for k, v in versions.items()}

    def __len__(self) -> int:
        return len(self.throws)

    def __repr__(self) -> str:
        n = np.shape(self.throws[0].t_s)[0] if self.throws and np.ndim(self.throws[0].t_s) else 0
        imgs = "with images" if self.throws and self.throws[0].images is not None else "no images"
        return (f"Dataset({self.scenario_name!r}, seed={self.seed}, {len(self.throws)} throw(s) of {n} frames, "
                f"mode={self.mode}, {imgs})")


# ---------------------------------------------------------------------- cameras as JSON
def camera_to_dict(cam: Camera) -> dict[str, Any]:
    return {
        "name": cam.name,
        "K": cam.K.tolist(),
        "T_world_cam": cam.T_world_cam.tolist(),
        "size_px": [int(v) for v in cam.size_px],
        "dist": None if cam.dist is None else cam.dist.tolist(),
    }


def camera_from_dict(d: dict[str, Any]) -> Camera:
    """The `Camera` of a `camera_to_dict` mapping.

    Raises
    ------
    InvalidInputError
        A field is missing or of the wrong type (a name that is not a string, a
        fractional or boolean ``size_px``, a non-numeric ``K``...), or the camera
        itself is invalid.
    """
    if not isinstance(d, dict):
        raise InvalidInputError(f"a camera must be a JSON object, got {type(d).__name__}")
    missing = [k for k in ("K", "T_world_cam", "size_px") if k not in d]
    if missing:
        raise InvalidInputError(f"camera field(s) {', '.join(missing)} missing")
    name = d.get("name", "cam")
    if not isinstance(name, str) or not name:
        raise InvalidInputError(f"camera name must be a non-empty string, got {name!r}")
    size = d["size_px"]
    if not isinstance(size, (list, tuple)) or len(size) != 2:
        raise InvalidInputError(f"camera {name!r}: size_px must be [width, height], got {size!r}")
    size_px = (as_int(size[0], f"camera {name!r} size_px[0]", min=1, max=MAX_IMAGE_SIDE_PX),
               as_int(size[1], f"camera {name!r} size_px[1]", min=1, max=MAX_IMAGE_SIDE_PX))
    dist = d.get("dist")
    return Camera(to_float(d["K"], f"camera {name!r} K"), to_float(d["T_world_cam"], f"camera {name!r} T_world_cam"),
                  size_px, None if dist is None else to_float(dist, f"camera {name!r} dist"), name)


# ---------------------------------------------------------------------- the one validator
def _fail(where: str, what: str) -> DatasetError:
    return DatasetError(f"{where}: {what}")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def validate_metadata(meta: dict[str, Any], where: str = "dataset") -> tuple[int, int]:
    """Check the metadata of a dataset file; return (n_throws, n_frames).

    Used by both `load_dataset` and `save_dataset`, so that one never writes what
    the other refuses. `where` starts every message (the file, or "cannot save ...").

    Raises
    ------
    DatasetError
        Another schema version; `n_throws` / `n_frames` not positive integers or
        beyond `MAX_THROWS`, `MAX_FRAMES`, `MAX_TOTAL_FRAMES`; a `scenario` that is
        not an object with a string `name`; a `seed` that is not a non-negative
        integer; a `mode` that is not a string; `versions` not an object of strings;
        `cameras` not a list of 2 to `MAX_CAMERAS` objects.
    """
    version = meta.get("schema_version")
    if not _is_int(version) or version != SCHEMA_VERSION:
        raise _fail(where, f"schema version {version!r}; this estim reads version {SCHEMA_VERSION} "
                           f"(regenerate it with `estim dataset make`)")
    n_throws, n_frames = meta.get("n_throws"), meta.get("n_frames")
    if not _is_int(n_throws) or not _is_int(n_frames) or n_throws < 1 or n_frames < 1:
        raise _fail(where, f"metadata n_throws / n_frames are not positive integers ({n_throws!r}, {n_frames!r})")
    if n_throws > MAX_THROWS:
        raise _fail(where, f"{n_throws} throws, more than the limit of {MAX_THROWS}")
    if n_frames > MAX_FRAMES:
        raise _fail(where, f"{n_frames} frames per throw, more than the limit of {MAX_FRAMES}")
    if n_throws * n_frames > MAX_TOTAL_FRAMES:
        raise _fail(where, f"{n_throws} throws x {n_frames} frames = {n_throws * n_frames} frames, more than the "
                           f"limit of {MAX_TOTAL_FRAMES}")
    scenario = meta.get("scenario")
    if scenario is not None and (not isinstance(scenario, dict) or not isinstance(scenario.get("name", ""), str)):
        raise _fail(where, f"metadata 'scenario' must be an object with a string 'name', got {scenario!r:.80}")
    seed = meta.get("seed")
    if seed is not None and (not _is_int(seed) or seed < 0):
        raise _fail(where, f"metadata 'seed' must be a non-negative integer or null, got {seed!r}")
    mode = meta.get("mode")
    if mode is not None and not isinstance(mode, str):
        raise _fail(where, f"metadata 'mode' must be a string or null, got {mode!r}")
    if "images" in meta and not isinstance(meta["images"], bool):
        raise _fail(where, f"metadata 'images' must be true or false, got {meta['images']!r}")
    versions = meta.get("versions")
    if versions is not None and (not isinstance(versions, dict)
                                 or not all(isinstance(v, str) for v in versions.values())):
        raise _fail(where, f"metadata 'versions' must be an object of strings or null, got {versions!r:.80}")
    cameras = meta.get("cameras")
    if (not isinstance(cameras, list) or not 2 <= len(cameras) <= MAX_CAMERAS
            or not all(isinstance(c, dict) for c in cameras)):
        raise _fail(where, f"metadata 'cameras' is malformed: it must be a list of 2 to {MAX_CAMERAS} camera objects")
    return n_throws, n_frames


def _validate(members: dict[str, np.ndarray], meta: dict[str, Any], where: str
              ) -> tuple[Rig, tuple[Throw, ...]]:
    """The rig and throws of a dataset's arrays and metadata, every field checked (load and save alike)."""
    n_throws, n_frames = validate_metadata(meta, where)
    n_cams = len(meta["cameras"])
    expected = {
        "t_s": (n_throws, n_frames),
        "uv_px": (n_throws, n_frames, n_cams, 2),
        "p_world_true": (n_throws, n_frames, 3),
        "v_world_true": (n_throws, n_frames, 3),
        "p0_world": (n_throws, 3),
        "v0_world": (n_throws, 3),
    }
    for key, shape in expected.items():
        if key not in members:
            raise _fail(where, f"array {key!r} is missing")
        if members[key].shape != shape or members[key].dtype != np.float64:
            raise _fail(where, f"array {key!r} has shape {members[key].shape} and dtype {members[key].dtype}, "
                               f"expected {shape} float64")
    unknown = sorted(set(members) - set(expected) - {"images", "spin_radps"})
    if unknown:
        raise _fail(where, f"array {unknown[0]!r} is not part of a dataset")
    spin = members.get("spin_radps")  # optional: only datasets with spinning balls hold it
    if spin is not None and (spin.shape != (n_throws, 3) or spin.dtype != np.float64):
        raise _fail(where, f"array 'spin_radps' has shape {spin.shape} and dtype {spin.dtype}, "
                           f"expected {(n_throws, 3)} float64")
    for key in ("p_world_true", "v_world_true", "p0_world", "v0_world", "spin_radps"):
        if key not in members:
            continue
        bad = ~np.isfinite(members[key])
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise _fail(where, f"array {key!r} holds NaN or inf (first at throw {idx[0]}, index {idx[1:]})")
    images = members.get("images")
    if images is not None and (images.dtype != np.uint8 or images.ndim != 6
                               or images.shape[:3] != (n_throws, n_frames, n_cams) or images.shape[-1] != 3):
        raise _fail(where, f"array 'images' has shape {images.shape} and dtype {images.dtype}, expected "
                           f"({n_throws}, {n_frames}, {n_cams}, H, W, 3) uint8")
    if "images" in meta and meta["images"] != (images is not None):
        has = "has" if images is not None else "has no"
        raise _fail(where, f"metadata 'images' is {meta['images']!r} but the file {has} images")
    try:
        cams = [camera_from_dict(d) for d in meta["cameras"]]
        rig = rig_of(cams)
    except EstimError as exc:
        raise _fail(where, f"metadata 'cameras' is invalid: {exc}") from None
    if images is not None:
        for cam in rig.cameras:
            w, h = cam.size_px
            if images.shape[3:5] != (h, w):
                raise _fail(where, f"images are {images.shape[4]}x{images.shape[3]} px, camera {cam.name!r} is "
                                   f"{w}x{h} px")
    throws = tuple(
        Throw(t_s=members["t_s"][i], uv_px=members["uv_px"][i], p_world_true=members["p_world_true"][i],
              v_world_true=members["v_world_true"][i], p0_world=members["p0_world"][i],
              v0_world=members["v0_world"][i], images=None if images is None else images[i],
              spin_radps=np.zeros(3) if spin is None else spin[i])
        for i in range(n_throws)
    )
    for i, th in enumerate(throws):
        try:
            pixel_track(th.t_s, th.uv_px)  # validates times (finite, increasing) and detections (no inf)
        except EstimError as exc:
            raise _fail(where, f"throw {i}: {exc}") from None
    return rig, throws


# ---------------------------------------------------------------------- writing
_FIELDS = {"t_s": (None,), "uv_px": (None, 2, 2), "p_world_true": (None, 3), "v_world_true": (None, 3),
           "p0_world": (3,), "v0_world": (3,), "spin_radps": (3,)}


def _throw_arrays(throws: tuple[Throw, ...], where: str, n_cams: int = 2) -> dict[str, np.ndarray]:
    """The throws' fields stacked, each checked per throw (a clear message before any stacking error)."""
    n_frames = None
    fields = dict(_FIELDS, uv_px=(None, n_cams, 2))
    columns: dict[str, list[np.ndarray]] = {k: [] for k in fields}
    images: list[np.ndarray] = []
    for i, th in enumerate(throws):
        for key, shape in fields.items():
            try:
                arr = to_float(getattr(th, key), key)
            except EstimError as exc:
                raise _fail(where, f"throw {i}: {exc}") from None
            if shape[0] is None and n_frames is None and arr.ndim >= 1:
                n_frames = arr.shape[0]  # the first throw's t_s sets the length of all
            want = (n_frames, *shape[1:]) if shape[0] is None else shape
            if arr.shape != want:
                raise _fail(where, f"throw {i}: {key} has shape {arr.shape}, expected {want}")
            columns[key].append(arr)
        if th.images is not None:
            img = np.asarray(th.images)
            if img.dtype != np.uint8:
                raise _fail(where, f"throw {i}: images must be uint8, got {img.dtype}")
            images.append(img)
    if images and len(images) != len(throws):
        raise _fail(where, "either every throw has images or none has")
    arrays = {k: np.stack(v).astype(np.float64, copy=False) for k, v in columns.items()}
    if not arrays["spin_radps"].any():
        del arrays["spin_radps"]  # spin-free datasets keep the bytes they had before spin existed
    if images:
        if len({img.shape for img in images}) != 1:
            raise _fail(where, f"the throws' images have different shapes: {sorted({img.shape for img in images})}")
        arrays["images"] = np.stack(images)
    return arrays


def save_dataset(dataset: Dataset, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write `dataset` to `path` (``.npz``), atomically (`estim.io.atomic`).

    Everything `load_dataset` checks is checked first, by the same validator, so a
    file that `save_dataset` writes always loads.

    Raises
    ------
    OutputExistsError
        If the file exists (or appears while writing) and `overwrite` is False.
    DatasetError
        If `path` does not end in ``.npz`` or cannot be written, or the dataset would
        not load back: no throws, throws of different lengths, only some with images,
        NaN/inf in the true states, decreasing times, mis-shaped detections, metadata
        of the wrong type or not JSON, or beyond the size limits.
    """
    if not isinstance(dataset, Dataset):
        raise InvalidInputError(f"dataset must be a Dataset, got {type(dataset).__name__}")
    if isinstance(path, bool) or not isinstance(path, (str, os.PathLike)):
        raise InvalidInputError(f"path must be a str or a path, got {type(path).__name__}")
    path = Path(path)
    where = f"cannot save dataset {path}"
    if path.suffix.lower() != ".npz":
        raise _fail(where, f"a dataset file ends in .npz, got {path.suffix or 'no suffix'!r}")
    if path.exists() and not overwrite:
        raise OutputExistsError(path, "dataset")
    throws = dataset.throws
    if not throws:
        raise _fail(where, "a dataset needs at least one throw")
    if len(throws) > MAX_THROWS:
        raise _fail(where, f"{len(throws)} throws, more than the limit of {MAX_THROWS}")
    arrays = _throw_arrays(throws, where, dataset.rig.n_cameras)
    meta = dict(dataset.metadata)
    meta.update({
        "format": FORMAT_NAME,
        "schema_version": SCHEMA_VERSION,
        "cameras": [camera_to_dict(c) for c in dataset.rig.cameras],
        "n_throws": len(throws),
        "n_frames": int(arrays["t_s"].shape[1]),
        "images": "images" in arrays,
        "arrays": {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k, v in sorted(arrays.items())},
    })
    _validate(arrays, meta, where)
    return write_npz(path, arrays, meta, overwrite=overwrite, what="dataset")


# ---------------------------------------------------------------------- reading
def load_dataset(path: str | Path) -> Dataset:
    """Read and validate a dataset file written by `save_dataset`.

    Raises
    ------
    DatasetError
        If the file is missing, truncated, corrupt (bit flips, duplicate members) or
        not a dataset, of another schema version, beyond the size limits, its
        metadata has the wrong types, or its arrays do not have the shapes its
        metadata declares or hold NaN/inf where they must not.
    """
    if isinstance(path, bool) or not isinstance(path, (str, os.PathLike)):
        raise InvalidInputError(f"path must be a str or a path, got {type(path).__name__}")
    path = Path(path)
    members, meta = read_npz(path, format_name=FORMAT_NAME, what="dataset file")
    rig, throws = _validate(members, meta, str(path))
    return Dataset(rig=rig, throws=throws, metadata=meta)
