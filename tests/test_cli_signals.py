"""Ctrl-C and SIGTERM in the middle of a write: exit 130 / 143, the old file untouched, nothing
half-written and no temporary file left. Through a real subprocess; the signal is sent
when the temporary file of the output has appeared, so the write is really under way."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LUND = ROOT / "datasets" / "lund2002_seed0.npz"


def _estim(*argv: str) -> subprocess.Popen:
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "estim_cli", *argv], cwd=ROOT, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _temporaries(folder: Path) -> list[str]:
    return [p.name for p in folder.iterdir() if ".tmp" in p.name]


def _signal_when_writing(proc: subprocess.Popen, folder: Path, sig: int, timeout_s: float = 60.0) -> bool:
    """Send `sig` once a temporary output appears in `folder`; False if the process ended first."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end and proc.poll() is None:
        if _temporaries(folder):
            proc.send_signal(sig)
            return True
        time.sleep(0.002)
    return False


@pytest.mark.parametrize(("sig", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_view_force_interrupted_mid_write_keeps_the_old_recording(tmp_path, sig, status):
    old = tmp_path / "v.rrd"
    old.write_bytes(b"the user's old recording")
    proc = _estim("view", str(LUND), "--rrd", str(old), "--force")
    sent = _signal_when_writing(proc, tmp_path, sig)
    _, err = proc.communicate(timeout=60)
    if not sent:
        pytest.fail(f"the write finished before a temporary file was seen (rc {proc.returncode}): {err}")
    assert proc.returncode in (status, 0), err  # 0: the signal came after the new file was published
    if proc.returncode == status:
        # the old file, or (a signal in the moment after the publish) the whole new one: never a mix
        assert old.read_bytes() == b"the user's old recording" or old.stat().st_size > 100_000
        assert "Traceback" not in err
    else:
        assert old.stat().st_size > 100_000  # published whole
    assert _temporaries(tmp_path) == []


def test_interrupted_new_output_leaves_nothing_and_a_rerun_works(tmp_path):
    out = tmp_path / "new.rrd"
    proc = _estim("view", str(LUND), "--rrd", str(out))
    assert _signal_when_writing(proc, tmp_path, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode in (130, 0), err
    if proc.returncode == 130:
        assert not out.exists() and "estim: interrupted" in err and "Traceback" not in err
    assert _temporaries(tmp_path) == []
    rerun = subprocess.run([sys.executable, "-m", "estim_cli", "view", str(LUND), "--rrd", str(out), "--force"],
                           check=False, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    assert out.stat().st_size > 100_000 and _temporaries(tmp_path) == []


def test_a_reader_that_goes_away_is_no_error():
    """`estim scenarios | head -1`: the pipe closes under the command; no traceback, no error line."""
    proc = subprocess.Popen([sys.executable, "-m", "estim_cli", "scenarios"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    proc.stdout.close()                                    # the reader is gone before the first line
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141, err
    assert err == "", err


def test_a_ctrl_c_while_the_outputs_are_published_is_too_late_to_stop_them():
    """Once the command has run, `main` publishes its staged outputs together; a SIGINT then is
    dropped (handled, it reported an interruption with the files already in place). Before
    `begin` and after the block, Ctrl-C is a KeyboardInterrupt as ever."""
    from estim.io.atomic import hold_signals
    from estim_cli.app import _too_late_to_interrupt

    with _too_late_to_interrupt() as commit:
        commit.begin()
        signal.raise_signal(signal.SIGINT)                  # recorded, not raised
        published = True
    assert published and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with pytest.raises(KeyboardInterrupt), _too_late_to_interrupt():
        signal.raise_signal(signal.SIGINT)                  # before begin: an interruption
    held = hold_signals()
    signal.raise_signal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        held.release()                                      # delivered once released
