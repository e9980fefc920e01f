"""Reading a user's text file (rig files, detection files) with the library's errors.

One reader, so that every file format says the same thing about a missing, unreadable,
oversized, non-UTF-8 or empty file, names the file, and reads a byte-order mark and CRLF
line ends as any editor writes them.
"""

from __future__ import annotations

from pathlib import Path

from estim.errors import DatasetError


def read_text_file(path: Path, what: str, max_bytes: int) -> str:
    """The text of `path` [UTF-8; a byte-order mark dropped; CRLF and CR read as LF].

    Parameters
    ----------
    path : Path
    what : str
        What the file is, for the messages ("rig file", "detection file").
    max_bytes : int
        The largest file accepted (a guard against reading a wrong, huge file whole).

    Raises
    ------
    DatasetError
        The file is missing, a folder, unreadable, larger than `max_bytes`, not UTF-8, or empty.
    """
    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise DatasetError(f"{path}: {size} bytes is too large for a {what} (at most {max_bytes})")
        data = path.read_bytes()
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise DatasetError(f"{path} is a folder, not a {what}") from None
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    text = text.replace("\r\n", "\n").replace("\r", "\n")
    if not text.strip():
        raise DatasetError(f"{path} is empty")
    return text
