"""The output files of one command: checked before the run, written whole or not at all.

Before anything long runs, each output given on the command line is checked
(`Outputs.check`: its folder exists and is writable, it has the right suffix, a file
the user already has is replaced only with --force). A writer then gets a staged
name (`Outputs.staged`), a fresh temporary file published under the real name only
when the command succeeds (`estim.io.atomic.atomic_output`): --force replaces the old
file only once the new one is whole, and an error or Ctrl-C leaves nothing.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

from estim.io.atomic import atomic_output, check_output_path, write_json_atomic

__all__ = ["Outputs"]


class Outputs:
    """The outputs of one running command.

    Parameters
    ----------
    stack : contextlib.ExitStack
        Closed by `estim_cli.app.main` when the command ends: staged files are
        published if it succeeded, removed if it raised.
    force : bool
        Whether files the user already has may be replaced (--force).
    """

    def __init__(self, stack: contextlib.ExitStack, force: bool) -> None:
        self.stack = stack
        self.force = bool(force)

    def check(self, path: Path | None, flag: str, suffix: str) -> None:
        """Refuse, before the run, an output `path` given as `flag` that cannot be written, does
        not end in `suffix`, or exists without --force (nothing to do for ``None``)."""
        if path is not None:
            check_output_path(path, overwrite=self.force, suffix=suffix, what=flag)

    def staged(self, path: Path | None) -> Path | None:
        """A fresh temporary name (not yet a file) for a writer of `path`, published as `path`
        when the command succeeds; ``None`` for ``None``. Tell the writer overwrite=False (its
        target is new)."""
        if path is None:
            return None
        return self.stack.enter_context(atomic_output(path, overwrite=self.force, what=str(path), create=False))

    def write_json(self, path: Path | None, as_json: object) -> None:
        """Write `as_json` for `path`, published with the command's other outputs when it succeeds,
        and say so once it is (nothing to do for ``None``)."""
        if path is None:
            return

        def say(exc_type: object, *_: object) -> bool:
            if exc_type is None:
                print(f"wrote {path}")
            return False

        self.stack.push(say)                       # runs after the publish below (the stack unwinds LIFO)
        write_json_atomic(self.staged(path), as_json)

    @staticmethod
    def say_recording(path: Path | None) -> None:
        """Say where a recording went and how to open it (nothing to do for ``None``)."""
        if path is not None:
            from estim.recording import viewer_hint

            print(f"wrote {path}; open it with `{viewer_hint(path)}`")
