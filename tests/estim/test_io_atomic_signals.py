"""A signal in the few microseconds between creating a temporary file and entering the block that
removes it must not leave the file behind (CI once caught a stray ``.v.rrd.*.tmp`` after a SIGTERM).
The signal is sent from inside the real ``mkstemp``, right after it made the file: the narrowest
window there is, hit every time instead of by chance."""

from __future__ import annotations

import os
import signal
import tempfile

import pytest

from estim.io import atomic
from estim.io.atomic import atomic_output, check_output_path


def _mkstemp_then_signal(monkeypatch, sig: int) -> list[str]:
    made: list[str] = []
    real = tempfile.mkstemp

    def mkstemp(*args, **kwargs):
        fd, name = real(*args, **kwargs)
        made.append(name)
        os.kill(os.getpid(), sig)  # delivered now, unless held back
        return fd, name

    monkeypatch.setattr(atomic.tempfile, "mkstemp", mkstemp)
    return made


@pytest.mark.parametrize(("sig", "raised"), [(signal.SIGINT, KeyboardInterrupt), (signal.SIGTERM, SystemExit)])
def test_signal_right_after_mkstemp_leaves_no_temporary(monkeypatch, tmp_path, sig, raised):
    made = _mkstemp_then_signal(monkeypatch, sig)
    target = tmp_path / "run.json"
    wrote = []
    with pytest.raises(raised), atomic_output(target) as tmp:
        wrote.append(tmp)
    assert made and not wrote  # the signal stopped the write before the writer got the file
    assert list(tmp_path.iterdir()) == []


def test_ctrl_c_right_after_the_probe_leaves_no_probe(monkeypatch, tmp_path):
    made = _mkstemp_then_signal(monkeypatch, signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        check_output_path(tmp_path / "out.npz", overwrite=False)
    assert made and list(tmp_path.iterdir()) == []


def test_signals_are_held_only_inside_the_window(tmp_path):
    before_term = signal.getsignal(signal.SIGTERM)
    with atomic.sigterm_raises(), atomic._signals_deferred() as deferral:
        os.kill(os.getpid(), signal.SIGINT)  # held
        with pytest.raises(KeyboardInterrupt):
            deferral.release()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert signal.getsignal(signal.SIGTERM) == before_term
