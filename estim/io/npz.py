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
import struct
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from estim.errors import DatasetError, OutputExistsError
from estim.io.atomic import atomic_output, output_path
from estim.io.text import input_path

_ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # the earliest zip timestamp: no wall-clock in the bytes
METADATA_MEMBER = "metadata"
MAX_FILE_BYTES = 16 * 2**30  # [bytes] of arrays, inflated: what `read_npz` accepts unless told otherwise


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
    path = output_path(path, what)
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
    with atomic_output(path, overwrite=overwrite, what=what) as tmp, open(tmp, "wb") as fh:
        # Closed only when every member is written. A write that fails (a file-size limit, a full
        # disk) or a Ctrl-C / SIGTERM landing inside a member's write leaves the zip half-done:
        # closing it then raises a ValueError in place of the real error, and so would its
        # destructor later, so it is dropped unclosed (`atomic_output` removes the file).
        zf = zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=6)
        try:
            for key in sorted(members):
                info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_DATE)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                buf = io.BytesIO()
                np.lib.format.write_array(buf, members[key], allow_pickle=False)
                zf.writestr(info, buf.getvalue())
        except BaseException:
            zf.fp = None                  # `ZipFile.close` (and its destructor) then does nothing
            raise
        zf.close()
    return path


def read_npz(path: str | Path, *, format_name: str, what: str = "file",
             max_bytes: int = MAX_FILE_BYTES) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays and the metadata of a file written by `write_npz` with ``metadata["format"] == format_name``.

    Every way a file can be unreadable is a `DatasetError` naming the file: not a zip,
    truncated, a bit flip (bad CRC or ``zlib.error``), a duplicate or foreign member, a
    pickled or malformed array, metadata that is not a JSON object, another format, or
    arrays declaring more than `max_bytes` in all (checked from the headers, before
    anything is inflated).
    """
    path = input_path(path, what)
    if not path.is_file():
        raise DatasetError(f"{path}: no such {what}" if not path.exists() else f"{path} is not a {what} (a folder?)")
    try:
        members = _read_members(path, max_bytes=max_bytes, what=what)
    except DatasetError:
        raise
    except MemoryError:
        raise DatasetError(f"{path}: too large to read into memory") from None
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError, IndexError, TypeError,
            NotImplementedError, RuntimeError, OverflowError, struct.error, UnicodeDecodeError, SyntaxError) as exc:
        raise DatasetError(f"{path}: not a readable {what} (truncated or corrupt?): {type(exc).__name__}: "
                           f"{exc}") from None
    if METADATA_MEMBER not in members:
        raise DatasetError(f"{path}: no metadata member; not an estim {what}")
    raw = members.pop(METADATA_MEMBER)
    if raw.dtype != np.uint8 or raw.ndim != 1:
        raise DatasetError(f"{path}: metadata member is not JSON bytes")
    try:
        meta = json.loads(raw.tobytes().decode("utf-8"), parse_constant=_refuse_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise DatasetError(f"{path}: metadata is not valid JSON: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != format_name:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise DatasetError(f"{path}: format is {found!r}, expected {format_name!r}")
    return members, meta


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


def _read_members(path: Path, *, max_bytes: int, what: str) -> dict[str, np.ndarray]:
    members: dict[str, np.ndarray] = {}
    with zipfile.ZipFile(path) as zf:
        infos = zf.infolist()
        names = [info.filename for info in infos]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise DatasetError(f"{path}: member {dupes[0]!r} appears more than once; not a {what} estim wrote")
        declared = sum(info.file_size for info in infos)
        if declared > max_bytes:
            raise DatasetError(f"{path}: declares {declared / 2**30:.1f} GiB of arrays, more than the "
                               f"{max_bytes / 2**30:.1f} GiB this reader accepts")
        for info in infos:
            if not info.filename.endswith(".npy") or "/" in info.filename:
                raise DatasetError(f"{path}: member {info.filename!r} is not an array; not a {what} estim wrote")
            data = zf.read(info)  # inflates the whole member and checks its CRC
            buf = io.BytesIO(data)
            version = np.lib.format.read_magic(buf)
            read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else \
                np.lib.format.read_array_header_2_0
            shape, _, dtype = read_header(buf)
            if dtype.hasobject:
                raise DatasetError(f"{path}: member {info.filename!r} holds Python objects; refused")
            need = int(np.prod(shape, dtype=object)) * dtype.itemsize
            if need != len(data) - buf.tell():
                raise DatasetError(f"{path}: member {info.filename!r} declares {need} bytes of data but holds "
                                   f"{len(data) - buf.tell()} (truncated or corrupt)")
            buf.seek(0)
            members[info.filename[:-4]] = np.lib.format.read_array(buf, allow_pickle=False)
    return members
