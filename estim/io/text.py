"""Reading a user's text file (rig files, detection files) with the library's errors.

One reader, so that every file format says the same thing about a missing, unreadable,
oversized, non-UTF-8 or empty file (and about a pipe or a device given as one), names the
file, and reads a byte-order mark and CRLF line ends as any editor writes them.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

from estim.errors import DatasetError


def input_path(path: object, what: str) -> Path:
    """`path` (a str or an os.PathLike) as a `Path`, or a `DatasetError` naming `what` it should be."""
    if isinstance(path, (str, os.PathLike)) and not isinstance(path, bool):
        text = os.fspath(path)
        if isinstance(text, str) and text:
            if "\x00" in text:
                raise DatasetError(f"{text!r}: a path cannot hold a NUL character")
            return Path(text)
    raise DatasetError(f"a {what} must be given as a path (str or pathlib.Path), got {type(path).__name__} "
                       f"{path!r:.80}")


def read_file_bytes(path: Path, what: str, max_bytes: int) -> bytes:
    """The bytes of the regular file `path`, at most `max_bytes`, or a `DatasetError` naming it.

    A named pipe, a device (``/dev/zero``), a socket or a folder is refused before a byte is
    read (opened without blocking, then checked), so that a wrong path never hangs or reads
    forever; a path holding a NUL character, a file that grows past `max_bytes` while it is
    read, a symlink loop and a file the user may not read are refused too.
    """
    if "\x00" in str(path):
        raise DatasetError(f"{str(path)!r}: a path cannot hold a NUL character")
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise DatasetError(f"{path} is a folder, not a {what}") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise DatasetError(f"{path}: a symbolic link that loops; not a {what}") from None
        raise DatasetError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise DatasetError(f"{path} is a folder, not a {what}")
        if not stat.S_ISREG(st.st_mode):
            kind = "a named pipe" if stat.S_ISFIFO(st.st_mode) else \
                "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "not a regular file"
            raise DatasetError(f"{path} is {kind}, not a {what}")
        if st.st_size > max_bytes:
            raise DatasetError(f"{path}: {st.st_size} bytes is too large for a {what} (at most {max_bytes})")
        chunks, total = [], 0
        while True:
            chunk = os.read(fd, min(1 << 20, max_bytes + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > max_bytes:
                raise DatasetError(f"{path}: more than {max_bytes} bytes is too large for a {what}")
        return b"".join(chunks)
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)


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
        The file is missing, a folder, a pipe or a device, unreadable, larger than `max_bytes`,
        not UTF-8, or empty.
    """
    data = read_file_bytes(path, what, max_bytes)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    text = text.replace("\r\n", "\n").replace("\r", "\n")
    if not text.strip():
        raise DatasetError(f"{path} is empty")
    return text
