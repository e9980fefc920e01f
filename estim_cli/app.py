"""The `estim` parser, built from one module per command, and `main`, which runs one command.

Each module of `estim_cli.commands` adds its subcommand(s) with ``add_parser(sub)``
and names the function that runs it (``set_defaults(run=...)``); that function gets
the parsed arguments and the command's `Outputs` and returns the exit status. A
command module imports the simulator (`sim`) only inside the functions that need it,
so that building the parser, and running the commands that need only estim, never
imports it.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from typing import Any

try:  # importing estim takes a second: Ctrl-C then is a clean exit too (nothing is written yet)
    from estim.errors import EstimError, OutputExistsError
    from estim.io.atomic import sigterm_raises
    from estim_cli.args import Parser, check_common_args
    from estim_cli.commands import COMMAND_MODULES
    from estim_cli.outputs import Outputs
except KeyboardInterrupt:
    sys.stderr.write("estim: interrupted\n")
    raise SystemExit(130) from None

__all__ = ["build_parser", "main"]

DESCRIPTION = "The `estim` command line: datasets, recordings, comparisons, the catch, benchmarks and the demo."


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command (see `estim_cli` for the list)."""
    parser = Parser(prog="estim", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    for module in COMMAND_MODULES:
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command. A user error prints one line ``estim: error: ...`` (the library's own
    message) and returns 2; Ctrl-C returns 130 and SIGTERM exits 143, both leaving no output
    half-written. argparse's own errors exit 2 through `SystemExit`.

    Run as the program (`argv` None), a Ctrl-C once the command has returned is ignored: the
    interpreter is only shutting down (joining the threads Rerun, tqdm or Dask started), and a
    KeyboardInterrupt there printed a traceback after the command had finished."""
    status = _run(argv)
    try:                        # what was said once the outputs were published ("wrote ...")
        sys.stdout.flush()
    except BrokenPipeError:
        _stdout_to_devnull()
    if argv is None and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    return status


def _run(argv: Sequence[str] | None) -> int:
    """`main` without its exit."""
    try:  # building the parser imports every command module: a Ctrl-C there is a clean exit too
        args = build_parser().parse_args(argv)
    except KeyboardInterrupt:
        _quiet_after_interrupt()
        print("estim: interrupted", file=sys.stderr)
        return 130
    try:
        with sigterm_raises(), _too_late_to_interrupt() as commit, contextlib.ExitStack() as stack:
            check_common_args(args)
            status = args.run(args, Outputs(stack, force=getattr(args, "force", False)))
            sys.stdout.flush()  # a closed pipe fails here, where it is caught, not at exit
            commit.begin()      # the stack now publishes every output: a Ctrl-C can no longer stop it
            return status
    except OutputExistsError as exc:
        print(f"estim: error: {exc.path} already exists; add --force to overwrite it", file=sys.stderr)
        return 2
    except EstimError as exc:
        print(f"estim: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        _quiet_after_interrupt()
        print("estim: interrupted; no output was left half-written", file=sys.stderr)
        return 130
    except SystemExit as exc:
        if exc.code == 143:  # SIGTERM (`sigterm_raises`): the same clean-up as a Ctrl-C
            _quiet_after_interrupt()
        raise
    except BrokenPipeError:  # `estim scenarios | head`: the reader has gone, which is no error of ours
        _stdout_to_devnull()
        return 141                # 128 + SIGPIPE, as a command killed by the signal reports
    except OSError as exc:  # a disk full, a file vanished: the user's to fix, not a traceback
        where = f": {exc.filename}" if exc.filename else ""
        print(f"estim: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2


class _Commit:
    """`_too_late_to_interrupt`'s switch: `begin` holds SIGINT and SIGTERM back from then on."""

    def __init__(self) -> None:
        self.deferral: Any = None

    def begin(self) -> None:
        from estim.io.atomic import hold_signals

        self.deferral = hold_signals()


@contextlib.contextmanager
def _too_late_to_interrupt() -> Iterator[_Commit]:
    """Once the command has run (`_Commit.begin`), its outputs are published together as the
    command's stack closes; a Ctrl-C or SIGTERM that comes then is too late to stop them, so it is
    dropped and the command ends as it would have a moment earlier, its outputs whole. (Handled, it
    would report an interruption after the files were in place.)"""
    commit = _Commit()
    try:
        yield commit
    finally:
        if commit.deferral is not None:
            commit.deferral.drop()             # the signals that came while publishing


def _stdout_to_devnull() -> None:
    """Point stdout at /dev/null, so that the interpreter's last flush at exit does not fail again on
    the closed pipe (the recipe of Python's documentation of `signal`, "Note on SIGPIPE")."""
    import os

    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def _quiet_after_interrupt() -> None:
    """After a Ctrl-C or SIGTERM the process only cleans up and exits: objects cut off halfway (a
    pybullet client interrupted while connecting, a zip member interrupted while it was closed) may
    fail in their destructors, and Python would print each as "Exception ignored in ...", a
    traceback after the one line."""
    sys.unraisablehook = lambda unraisable: None
