"""Deterministic ``.npz`` files: arrays plus one JSON metadata member.

Shared by the dataset files (`estim.io.dataset`) and the Jacobian-network files
(`estim.jacnet.network`). `numpy.savez` stamps zip members with the wall-clock
time; `write_npz` writes the same layout by hand with a fixed timestamp, sorted
members and sorted JSON keys, so that equal content gives equal bytes. Files are
written through `estim.io.atomic.atomic_output`, so an interrupted or racing
write never leaves a half or mixed file, under the real name or another. `read_npz` turns every way a file can be
unreadable into a `DatasetError` naming the file.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from estim.errors import DatasetError, OutputExistsError
from estim.io.atomic import atomic_output

_ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # the earliest zip timestamp: no wall-clock in the bytes
METADATA_MEMBER = "metadata"


def write_npz(path: str | Path, arrays: dict[str, np.ndarray], metadata: dict[str, Any], *,
              overwrite: bool = False, what: str = "file") -> Path:
    """Write `arrays` and the JSON `metadata` to `path`; refuse to replace it unless `overwrite`.

    Written through `estim.io.atomic.atomic_output`: a unique temporary file, fsync'ed
    and published in one step, removed on any failure or signal. The folder of `path`
    must exist.

    Raises
    ------
    OutputExistsError
        If `path` exists (or appears while writing) and not `overwrite`.
    DatasetError
        If the metadata is not JSON (or holds NaN/inf), an array holds Python objects,
        or the folder cannot be written.
    """
    path = Path(path)
    if not overwrite and path.exists():
        raise OutputExistsError(path, what)
    if METADATA_MEMBER in arrays:
        raise DatasetError(f"'{METADATA_MEMBER}' is reserved for the JSON metadata")
    members = {}
    for key, value in arrays.items():
        arr = np.ascontiguousarray(value)
        if arr.dtype.hasobject:
            raise DatasetError(f"array {key!r} holds Python objects ({arr.dtype}); a {what} holds numbers only")
        members[key] = arr
    try:
        meta_bytes = json.dumps(metadata, sort_keys=True, indent=1, allow_nan=False).encode("utf-8")
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"the metadata of a {what} must be JSON without NaN/inf: {exc}") from None
    members[METADATA_MEMBER] = np.frombuffer(meta_bytes, dtype=np.uint8)
    with atomic_output(path, overwrite=overwrite, what=what) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=6) as zf:
            for key in sorted(members):
                info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_DATE)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                buf = io.BytesIO()
                np.lib.format.write_array(buf, members[key], allow_pickle=False)
                zf.writestr(info, buf.getvalue())
    return path


def read_npz(path: str | Path, *, format_name: str, what: str = "file") -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays and the metadata of a file written by `write_npz` with ``metadata["format"] == format_name``."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such {what}")
    try:
        with np.load(path, allow_pickle=False) as npz:
            members = {k: npz[k] for k in npz.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
        raise DatasetError(f"{path}: not a readable {what} (truncated or corrupt?): {exc}") from None
    if METADATA_MEMBER not in members:
        raise DatasetError(f"{path}: no metadata member; not an estim {what}")
    try:
        meta = json.loads(members.pop(METADATA_MEMBER).tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: metadata is not valid JSON: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != format_name:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise DatasetError(f"{path}: format is {found!r}, expected {format_name!r}")
    return members, meta
