"""Fault injection for the Dask tests: kill a worker process while it runs a task."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable
from typing import Any


def run_killing_a_busy_worker(client: Any, work: Callable[[], Any], *, timeout_s: float, settle_s: float,
                              poll_s: float) -> tuple[Any, str]:
    """Run `work()` in a thread; SIGKILL the first worker seen running a task, `settle_s` after
    seeing it (so the kill lands inside the task); return work's result and the victim's address.
    The work's own error is re-raised here."""
    out: dict = {}

    def run() -> None:
        try:
            out["results"] = work()
        except BaseException as exc:  # noqa: BLE001 (re-raised below)
            out["error"] = exc

    pids = client.run(os.getpid)
    thread = threading.Thread(target=run)
    thread.start()
    victim = None
    deadline = time.monotonic() + timeout_s
    while victim is None and time.monotonic() < deadline:
        busy = [addr for addr, keys in client.processing().items() if keys]
        if busy:
            time.sleep(settle_s)
            victim = busy[0]
        else:
            time.sleep(poll_s)
    assert victim is not None, "no worker ever ran a task"
    os.kill(pids[victim], signal.SIGKILL)
    thread.join(120)
    assert not thread.is_alive()
    if "error" in out:
        raise out["error"]
    return out["results"], victim
