"""One writing discipline for every output file (datasets, networks, recordings, JSON, figures).

A long run first checks where it will write (`check_output_path`): the folder
exists and is writable, the target is not a folder, has the right suffix and is
not a file the user already has (unless asked to replace it). The file itself is
then written through `atomic_output`:

1. the writer gets a fresh, uniquely named temporary file in the target's folder
   (``tempfile.mkstemp``: two writers never share it);
2. when the writer is done, the file is flushed to disk (``fsync``) and published
   under the real name in one step: ``os.link`` when an existing file must be
   refused (the link fails atomically if the target appeared meanwhile, so of two
   racing writers exactly one wins and the file is never mixed), ``os.replace``
   when it may be replaced (the old file stays whole until the new one is);
3. on any error, ``KeyboardInterrupt`` (SIGINT) or SIGTERM the temporary file is
   removed: nothing half-written is ever left, under the real name or another.

Example
-------
>>> with atomic_output("run.json", overwrite=False) as tmp:   # doctest: +SKIP
...     tmp.write_text("{}")
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import signal
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from estim.errors import DatasetError, InvalidInputError, OutputExistsError

__all__ = ["atomic_output", "check_output_path", "hold_signals", "output_path", "sigterm_raises", "write_json_atomic",
           "write_text_atomic"]

_TMP_SUFFIX = ".tmp"
# What a writer meets when the system refuses the bytes: a file size limit (``ulimit -f``), a full disk
# or quota, an I/O error. Raised as `DatasetError` (the temporary removed, the old file untouched).
_WRITE_ERRNOS = frozenset({errno.EFBIG, errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EROFS})


def _as_path(path: object, what: str) -> Path:
    if isinstance(path, bool) or not isinstance(path, (str, os.PathLike)) or not isinstance(os.fspath(path), str):
        raise InvalidInputError(f"{what} path must be a str or a path, got {type(path).__name__}")
    out = Path(path)
    if str(path) == "" or out.name in ("", ".", ".."):
        raise InvalidInputError(f"{what} path {str(path)!r} does not name a file")
    if "\x00" in str(path):
        raise InvalidInputError(f"{what} path {str(path)!r} holds a NUL character")
    return out


def output_path(path: object, what: str = "output") -> Path:
    """`path` as the `Path` of a file to write, or `InvalidInputError` (not a str / path, no file name, NUL)."""
    return _as_path(path, what)


def _write_failed(exc: OSError, out: Path, what: str) -> DatasetError:
    """The `DatasetError` of a write that the system refused (disk full, file size limit, I/O error)."""
    why = {errno.EFBIG: "the file is larger than this process may write (ulimit -f?)",
           errno.ENOSPC: "no space left on the device", errno.EDQUOT: "the disk quota is exhausted"} \
        .get(exc.errno or 0, exc.strerror or str(exc))
    return DatasetError(f"cannot write the {what} {out}: {why}; nothing was written")


def check_output_path(path: str | os.PathLike[str], *, overwrite: bool, suffix: str | None = None,
                      what: str = "output") -> Path:
    """Check, before a long run, that `path` can be written; return it as a `Path`.

    Parameters
    ----------
    path : str or path
        The file to be written.
    overwrite : bool
        Whether an existing file may be replaced.
    suffix : str, optional
        The required suffix, e.g. ``".npz"`` (compared without regard to case).
    what : str
        What the file is, for the messages (``"dataset"``, ``"recording"``...).

    Raises
    ------
    InvalidInputError
        If `path` is not a path or has another suffix than `suffix`.
    OutputExistsError
        If the file exists and not `overwrite` (a `DatasetError`).
    DatasetError
        If `path` is a folder, its folder does not exist, is not a folder, or
        cannot be written to.
    """
    out = _as_path(path, what)
    if suffix is not None and out.suffix.lower() != suffix.lower():
        raise InvalidInputError(f"{what} {out} must end in {suffix}, got "
                                f"{repr(out.suffix) if out.suffix else 'no suffix'}")
    if out.is_dir():
        raise DatasetError(f"{what} {out} is a folder; give a file name")
    parent = out.parent
    if not parent.exists():
        raise DatasetError(f"folder {parent} of the {what} {out} does not exist")
    if not parent.is_dir():
        raise DatasetError(f"{parent} (folder of the {what} {out}) is not a folder")
    if out.exists() and not overwrite:
        raise OutputExistsError(out, what)
    with _signals_deferred():  # a signal between creating and removing the probe would leave it behind
        try:  # a real probe: permissions, read-only mounts, quotas and ACLs all show here
            fd, probe = tempfile.mkstemp(prefix=f".{out.name}.", suffix=_TMP_SUFFIX, dir=parent)
        except OSError as exc:
            raise DatasetError(f"cannot write the {what} {out} in {parent}: {exc.strerror or exc}") from None
        os.close(fd)
        os.unlink(probe)
    return out


class _Deferral:
    """SIGINT and SIGTERM recorded, not acted on, until `release` hands them to their own handlers."""

    _SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self._previous: dict[int, Any] = {}
        self._pending: list[int] = []
        if threading.current_thread() is not threading.main_thread():
            return
        for sig in self._SIGNALS:
            previous = signal.getsignal(sig)
            if previous is None:  # a handler not installed from Python: leave it alone
                continue
            self._previous[sig] = previous
            signal.signal(sig, self._record)

    def _record(self, signum: int, frame: object) -> None:
        self._pending.append(signum)

    def release(self) -> None:
        """Put the handlers back and deliver what came meanwhile; it is handled as this returns."""
        previous, self._previous = self._previous, {}
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        pending, self._pending = self._pending, []
        for sig in dict.fromkeys(pending):
            signal.raise_signal(sig)

    def drop(self) -> None:
        """Put the handlers back and forget what came meanwhile (too late to act on)."""
        self._pending.clear()
        self.release()


def hold_signals() -> _Deferral:
    """SIGINT and SIGTERM recorded from now on, not acted on, until the result's ``release()``
    (delivered then) or ``drop()`` (forgotten). A no-op off the main thread."""
    return _Deferral()


@contextlib.contextmanager
def _signals_deferred() -> Iterator[_Deferral]:
    """Hold SIGINT and SIGTERM back for a few system calls that must not be cut apart.

    Python runs a signal handler between any two bytecodes, so a Ctrl-C can land after
    ``mkstemp`` has made a file and before the ``try`` that removes it is entered. Inside this
    block a signal is only recorded; `release`, called once the cleanup is in place, puts the
    handlers back and raises it again, so nothing is lost, only postponed by microseconds.
    Handlers are swapped rather than the signals blocked (``pthread_sigmask``) because a
    signal sent to the process goes to any thread that does not block it (Rerun, tqdm and Dask
    all start threads), and Python then runs the handler in the main thread all the same.
    A no-op off the main thread, where Python cannot change handlers.
    """
    deferral = _Deferral()
    try:
        yield deferral
    finally:
        deferral.release()


@contextlib.contextmanager
def sigterm_raises() -> Iterator[None]:
    """Within this block, SIGTERM raises ``SystemExit(143)`` instead of killing the process at once,
    so that ``finally`` clauses (removing temporary files) run. A handler someone else installed is
    left alone, and so is everything outside the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    try:
        previous = signal.getsignal(signal.SIGTERM)
    except (ValueError, OSError):  # pragma: no cover - no signals here
        yield
        return
    if previous not in (signal.SIG_DFL, None):
        yield
        return

    def _raise(signum: int, frame: object) -> None:
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, _raise)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _umask() -> int:
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _fsync_path(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - e.g. Windows: no directory handles
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - some file systems refuse fsync on a folder
        pass
    finally:
        os.close(fd)


def _publish(tmp: Path, out: Path, *, overwrite: bool, what: str) -> None:
    if overwrite:
        try:
            os.replace(tmp, out)
        except IsADirectoryError:
            raise DatasetError(f"{what} {out} is a folder; give a file name") from None
        return
    try:
        os.link(tmp, out)  # fails if `out` exists, atomically
    except FileExistsError:
        raise OutputExistsError(out, what) from None
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK, errno.ENOSYS):
            raise
        # A file system without hard links: claim the name exclusively, then move the whole file over it.
        try:
            fd = os.open(out, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            raise OutputExistsError(out, what) from None
        os.close(fd)
        os.replace(tmp, out)
        return
    os.unlink(tmp)


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str], *, overwrite: bool = False, what: str = "output",
                  create: bool = True) -> Iterator[Path]:
    """Yield a unique temporary path next to `path`; publish it as `path` when the block succeeds.

    The writer writes (and closes) the yielded file; with ``create=False`` the yielded
    name does not exist yet, for writers that refuse an existing file (the name is
    still unique: it was reserved by ``mkstemp`` and released just before the yield).
    On leaving the block normally the file
    is fsync'ed and renamed to `path` (see the module docstring). On any exception,
    ``KeyboardInterrupt`` or SIGTERM it is removed and `path` is left as it was.

    Parameters
    ----------
    path : str or path
        The file to produce. Its folder must exist.
    overwrite : bool
        Replace an existing `path` (atomically: the old file is whole until the new one is).
        Without it an existing `path` raises `OutputExistsError`, also when it appears while
        the block runs.
    what : str
        What the file is, for the messages.
    create : bool
        Whether the yielded temporary file exists (empty) when the block starts.

    Raises
    ------
    OutputExistsError
        If `path` exists (before or after the block) and not `overwrite`.
    DatasetError
        If the folder does not exist or cannot be written, `path` is a folder, or the
        block left no file to publish.
    """
    out = _as_path(path, what)
    if out.is_dir():
        raise DatasetError(f"{what} {out} is a folder; give a file name")
    if not overwrite and out.exists():
        raise OutputExistsError(out, what)
    # SIGTERM raises from here on, and both signals wait until the `try` that removes the file is entered
    with sigterm_raises(), _signals_deferred() as deferral:
        try:
            # the target's suffix last, so that writers choosing a format by suffix (savefig, np.save) agree
            fd, name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=_TMP_SUFFIX + out.suffix, dir=out.parent)
        except (FileNotFoundError, NotADirectoryError):
            raise DatasetError(f"folder {out.parent} of the {what} {out} does not exist") from None
        except OSError as exc:
            raise DatasetError(f"cannot write the {what} {out} in {out.parent}: {exc.strerror or exc}") from None
        tmp = Path(name)
        try:
            try:
                if hasattr(os, "fchmod"):  # mkstemp makes 0600 files; give the usual permissions
                    os.fchmod(fd, 0o666 & ~_umask())
            finally:
                os.close(fd)
            if not create:
                os.unlink(tmp)
            deferral.release()  # a signal that came meanwhile is handled here, with the cleanup in place
            try:
                yield tmp
            except OSError as exc:
                if exc.errno in _WRITE_ERRNOS:
                    raise _write_failed(exc, out, what) from None
                raise
            if not tmp.is_file():
                raise DatasetError(f"the writer of the {what} {out} left no file to publish")
            try:
                _fsync_path(tmp)
                _publish(tmp, out, overwrite=overwrite, what=what)
                _fsync_dir(out.parent)
            except OSError as exc:
                if exc.errno in _WRITE_ERRNOS:
                    raise _write_failed(exc, out, what) from None
                raise
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)


def write_text_atomic(path: str | os.PathLike[str], text: str, *, overwrite: bool = False,
                      what: str = "output", encoding: str = "utf-8") -> Path:
    """Write `text` to `path` through `atomic_output`; return the path."""
    if not isinstance(text, str):
        raise InvalidInputError(f"text must be a str, got {type(text).__name__}")
    out = _as_path(path, what)
    with atomic_output(out, overwrite=overwrite, what=what) as tmp:
        tmp.write_text(text, encoding=encoding)
    return out


def write_json_atomic(path: str | os.PathLike[str], obj: Any, *, overwrite: bool = False, what: str = "JSON file",
                      indent: int | None = 2, allow_nan: bool = True) -> Path:
    """Write `obj` as JSON (with a final newline) to `path` through `atomic_output`; return the path.

    Raises `InvalidInputError` if `obj` is not JSON-serialisable (before anything is written).
    """
    try:
        text = json.dumps(obj, indent=indent, allow_nan=allow_nan) + "\n"
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"cannot write {what} {path}: {exc}") from None
    return write_text_atomic(path, text, overwrite=overwrite, what=what)
