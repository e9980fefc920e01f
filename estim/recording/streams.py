"""Recording streams and where they go: an ``.rrd`` file, a spawned viewer, or both.

A file is written through `estim.io.atomic.atomic_output`: Rerun streams into a
temporary file next to the target, and `finish` publishes it under the real name
only once it is complete (flushed, footer written). An error or Ctrl-C before
`finish` (`abort`, or leaving `recording_to` by an exception) removes the
temporary file, so a half-written ``.rrd`` is never left behind.

The viewer is the ``rerun`` binary shipped with ``rerun-sdk`` (it is found without
an activated venv). `rerun.spawn` needs ``recording=``: without it, it acts on the
global recording, which estim never creates, and silently does nothing.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import socket
import sys
import warnings
import weakref
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

from estim.errors import DatasetError, EstimError, InvalidInputError
from estim.io.atomic import atomic_output, check_output_path
from estim.validation import as_int

DEFAULT_VIEWER_PORT = 9876
FLUSH_TIMEOUT_S = 120.0   # the longest `finish` waits for Rerun to write out what was logged [s]


_log = logging.getLogger(__name__)


@dataclass
class _Outputs:
    stack: contextlib.ExitStack
    path: Path | None
    tmp: Path | None
    viewer_url: str | None
    viewer_error: str | None


_OUTPUTS: weakref.WeakKeyDictionary[rr.RecordingStream, _Outputs] = weakref.WeakKeyDictionary()


def new_recording(application_id: str = "estim", recording_id: str | None = None) -> rr.RecordingStream:
    """A new, non-global, non-spawning recording stream.

    Parameters
    ----------
    application_id : str
        Rerun application id (recordings with the same id share the viewer's blueprint).
    recording_id : str, optional
        Rerun recording id; None lets Rerun draw a random one. Pass one (e.g. the
        scenario name and seed) for reproducible files.

    Returns
    -------
    rerun.RecordingStream
        Not made the global or thread default. Wall-clock ``log_time``, ``log_tick``
        and the start-time property are disabled. Nothing is written anywhere until
        `save_recording` or `open_outputs` is called.
    """
    if not isinstance(application_id, str) or not application_id:
        raise InvalidInputError(f"application_id must be a non-empty string, got {application_id!r}")
    if recording_id is not None and (not isinstance(recording_id, str) or not recording_id):
        raise InvalidInputError(f"recording_id must be None or a non-empty string, got {recording_id!r}")
    rec = rr.RecordingStream(
        application_id,
        recording_id=recording_id,
        make_default=False,
        make_thread_default=False,
        send_properties=False,
    )
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    return rec


def check_recording_path(path: str | Path, overwrite: bool = False) -> Path:
    """`path` as a `Path` if an ``.rrd`` can be written there (call it before a long run).

    Raises
    ------
    InvalidInputError
        If `path` does not end in ``.rrd``.
    estim.errors.OutputExistsError
        If it exists and not `overwrite`.
    estim.errors.DatasetError
        If its folder does not exist or cannot be written, or it is a folder.
    """
    return check_output_path(path, overwrite=overwrite, suffix=".rrd", what="recording")


def save_recording(
    rec: rr.RecordingStream,
    path: str | Path,
    blueprint: rrb.Blueprint | None = None,
    overwrite: bool = False,
) -> Path:
    """Stream the recording to an ``.rrd`` file. Call it **before** logging anything.

    Rerun writes to the file only what is logged after this call. Call `finish` when
    done: the file appears under `path` only then, complete (see the module docstring).

    Parameters
    ----------
    rec : rerun.RecordingStream
        From `new_recording`.
    path : str or Path
        Destination, ending in ``.rrd``; its folder must exist.
    blueprint : rerun.blueprint.Blueprint, optional
        Stored in the file as the default blueprint (see `estim.recording.blueprints`).
    overwrite : bool
        Replace an existing file. Without it an existing `path` raises.

    Returns
    -------
    Path
        The path that `finish` will publish.
    """
    out = open_outputs(rec, path, spawn=False, blueprint=blueprint, overwrite=overwrite)
    assert out is not None
    return out


def viewer_executable() -> str:
    """Path of the Rerun viewer binary that ships with ``rerun-sdk`` (``rerun`` on PATH as a fallback)."""
    try:
        import rerun_cli  # the wheel's own viewer

        exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if os.name == "nt" else "rerun")
        if exe.exists():
            return str(exe)
    except ImportError:  # pragma: no cover - rerun-sdk always ships it
        pass
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.exists() else "rerun"


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _no_display_reason() -> str | None:
    """Why a viewer window cannot open here, or None (Linux without X11/Wayland only)."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "no display (neither DISPLAY nor WAYLAND_DISPLAY is set)"
    return None


def open_outputs(
    rec: rr.RecordingStream,
    path: str | Path | None,
    *,
    spawn: bool = False,
    blueprint: rrb.Blueprint | None = None,
    overwrite: bool = False,
    port: int = DEFAULT_VIEWER_PORT,
) -> Path | None:
    """Stream `rec` to an ``.rrd`` file, to a spawned viewer, or to both at once. Call it before logging.

    With `spawn`, a viewer already listening on `port` (on this machine) is used;
    otherwise the shipped ``rerun`` binary is started there. With both a file and
    the viewer, the stream is tee'd to a `rerun.FileSink` and a `rerun.GrpcSink`.
    Where no viewer can open (no display and none listening), the file is still
    written and a warning is logged (``estim.recording.streams``; without a file it is an `EstimError`).

    Returns
    -------
    Path or None
        The file `finish` will publish, if any.

    Raises
    ------
    InvalidInputError, estim.errors.DatasetError
        A bad `path` (see `check_recording_path`), or neither a path nor `spawn`.
    """
    if path is None and not spawn:
        raise InvalidInputError("give a recording path, spawn=True, or both")
    port = as_int(port, "port", min=1, max=65535)
    stack = contextlib.ExitStack()
    out = tmp = None
    if path is not None:
        out = check_recording_path(path, overwrite=overwrite)
        tmp = stack.enter_context(atomic_output(out, overwrite=overwrite, what="recording"))
    url = error = None
    if spawn:
        if _listening(port) or (error := _no_display_reason()) is None:  # rr.spawn reuses a listening viewer
            try:
                rr.spawn(port=port, connect=False, recording=rec, executable_path=viewer_executable(),
                         hide_welcome_screen=True)
            except RuntimeError as exc:
                error = str(exc).splitlines()[0]
        if error is None:
            url = f"rerun+http://127.0.0.1:{port}/proxy"
        elif tmp is None:
            stack.close()
            raise EstimError(f"cannot open the Rerun viewer: {error}")
    sinks: list[rr.FileSink | rr.GrpcSink] = []
    if tmp is not None:
        try:
            _probe_room(tmp, out)
        except BaseException as exc:
            stack.__exit__(type(exc), exc, exc.__traceback__)   # removes the temporary file, publishes nothing
            raise
        sinks.append(rr.FileSink(tmp))
    if url is not None:
        sinks.append(rr.GrpcSink(url))
    # the blueprint is sent once the sinks are set, not with them: a file writer that fails while
    # `set_sinks` writes (a file-size limit, a full disk) leaves `set_sinks` waiting for it for ever
    rec.set_sinks(*sinks)
    if blueprint is not None:
        rec.send_blueprint(blueprint, make_active=False, make_default=True)
    _OUTPUTS[rec] = _Outputs(stack, out, tmp, url, error)
    return out


PROBE_BYTES = 16 * 1024   # more than the header Rerun writes while its sinks are set (about 1.2 KiB)


def _probe_room(tmp: Path, out: Path) -> None:
    """Write and drop `PROBE_BYTES` in the temporary file: a file-size limit (``ulimit -f``) or a
    full disk below that shows here, as a `DatasetError`. Rerun's file writer meets it otherwise
    while `set_sinks` writes the header, and its thread then dies with `set_sinks` waiting for it
    for ever (a limit met later ends the writer with an error that `finish` reports)."""
    try:
        with open(tmp, "r+b") as fh:
            try:
                fh.write(bytes(PROBE_BYTES))
                fh.flush()
            finally:
                fh.seek(0)
                fh.truncate()
    except OSError as exc:
        why = "the file is larger than this process may write (ulimit -f?)" if exc.errno == errno.EFBIG \
            else exc.strerror or str(exc)
        raise DatasetError(f"cannot write the recording {out}: {why}; nothing was written") from None


def verify_rrd(path: str | Path) -> None:
    """Raise `DatasetError` unless `path` is a complete ``.rrd`` file: every message decodes and
    the footer is there (a writer stopped by a full disk or a file-size limit leaves neither)."""
    problem = _rrd_problem(path)
    if problem is not None:
        raise DatasetError(f"{path} is not a complete recording: {problem}")


def _rrd_problem(path: str | Path) -> str | None:
    """What is wrong with the ``.rrd`` file at `path`, or None when it reads back whole."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            for _ in rr.chunk.RrdReader(str(path)).stream():
                pass
        except Exception as exc:  # noqa: BLE001 - rerun raises RuntimeError or its own types
            text = str(exc).splitlines()[0]
            return text.split(": ", 1)[1] if text.startswith("Failed to read RRD file at") and ": " in text else text
    if any("footer" in str(w.message) for w in caught):
        return "it ends before its footer"
    return None


def finish(rec: rr.RecordingStream) -> None:
    """Flush every pending chunk, close the file (footer written), check it and publish it under its name.

    After this the ``.rrd`` file is complete and can be read; `rec` must not be used
    for logging any more. The file is published only when it reads back whole
    (`verify_rrd`); otherwise (a full disk, a file-size limit) it is removed, the old
    file under that name is left as it was, and `DatasetError` says what failed.

    A viewer that was asked for but could not be reached is logged as a warning when
    the file was written completely.

    Raises
    ------
    DatasetError
        If the file could not be written completely.
    EstimError
        If a viewer was the only output and could not be reached.
    """
    outputs = _OUTPUTS.pop(rec, None)
    problem = None if outputs is None else outputs.viewer_error
    flush_error = None
    try:
        rec.flush(timeout_sec=FLUSH_TIMEOUT_S)     # a file writer that died can leave a flush waiting forever
    except RuntimeError as exc:  # a viewer that never came up, or the file writer failing: told apart below
        flush_error = str(exc).splitlines()[0]
    rec.disconnect()
    if outputs is not None and outputs.tmp is not None:
        bad = _rrd_problem(outputs.tmp)
        if bad is not None:
            error = DatasetError(f"the recording could not be written completely (the file writer stopped: "
                                 f"{flush_error or bad}; is the disk full, or a file-size limit set?); nothing "
                                 "was published, and a file already under its name is left as it was")
            outputs.stack.__exit__(DatasetError, error, None)          # removes the temporary file
            raise error
    if flush_error is not None and problem is None:
        problem = flush_error
    if outputs is not None:
        outputs.stack.close()  # publishes the file
    if problem is not None:
        if outputs is None or outputs.path is None:
            raise EstimError(f"the Rerun viewer could not be reached: {problem}")
        _log.warning("the Rerun viewer could not be reached (%s); the recording file is written completely", problem)


def abort(rec: rr.RecordingStream) -> None:
    """Stop `rec` after an error: disconnect and remove the unpublished file (nothing is left behind)."""
    outputs = _OUTPUTS.pop(rec, None)
    with contextlib.suppress(RuntimeError):
        rec.disconnect()
    if outputs is not None:
        outputs.stack.__exit__(EstimError, EstimError("recording aborted"), None)


@contextlib.contextmanager
def recording_to(
    path: str | Path | None,
    *,
    spawn: bool = False,
    blueprint: rrb.Blueprint | None = None,
    overwrite: bool = False,
    application_id: str = "estim",
    recording_id: str | None = None,
    port: int = DEFAULT_VIEWER_PORT,
) -> Iterator[rr.RecordingStream]:
    """A new recording streamed to `path` and/or a viewer; finished on success, aborted on error.

    >>> with recording_to("throw.rrd", blueprint=bp) as rec:   # doctest: +SKIP
    ...     log_rig(rec, rig)
    """
    rec = new_recording(application_id, recording_id)
    open_outputs(rec, path, spawn=spawn, blueprint=blueprint, overwrite=overwrite, port=port)
    try:
        yield rec
    except BaseException:
        abort(rec)
        raise
    finish(rec)


def viewer_hint(path: str | Path) -> str:
    """The command that opens `path` in the viewer, as this environment can run it (`.venv/bin/rerun` when
    the venv is not activated)."""
    exe = Path(sys.executable).parent / "rerun"
    on_path = os.environ.get("VIRTUAL_ENV") and Path(os.environ["VIRTUAL_ENV"]) == Path(sys.prefix)
    if exe.exists() and not on_path:
        try:
            exe_text = str(exe.relative_to(Path.cwd()))
        except ValueError:
            exe_text = str(exe)
        return f"{exe_text} {path}"
    return f"rerun {path}"
