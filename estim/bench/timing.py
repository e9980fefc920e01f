"""Wall-clock timing of repeated calls: the one helper of every benchmark.

A benchmark calls the code it measures a few times and reports the best run (the
one least disturbed by other load on the machine) or the median run (the typical
one). `time_calls` records every call, in wall-clock time (`time.perf_counter`)
and in the process's CPU time (`time.process_time`, which a loaded machine
inflates less); `best_of` and `median_of` are its two usual summaries.

Nothing here asserts a time: timings depend on the machine, so they are reported
(docs/results.md), never tested against a bound.

Example
-------
>>> from estim.bench.timing import best_of, time_calls
>>> best_s = best_of(lambda: sum(range(1000)), repeats=3)          # doctest: +SKIP
>>> t = time_calls(lambda: sorted(range(1000)), repeats=5)
>>> t.n, t.best_s <= t.median_s
(5, True)
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from estim.validation import as_int

__all__ = ["Timing", "best_of", "median_of", "time_calls"]


@dataclass(frozen=True, eq=False)
class Timing:
    """The durations of `n` calls of one function, in call order.

    Attributes
    ----------
    wall_s : tuple of float, length n
        Wall-clock duration of each call [s].
    cpu_s : tuple of float, length n
        CPU time of this process during each call [s] (all its threads).
    result : object
        What the last call returned (a fitted model, say), so that the timed
        work need not be done once more to get it.
    """

    wall_s: tuple[float, ...]
    cpu_s: tuple[float, ...]
    result: Any = None

    @property
    def n(self) -> int:
        """The number of calls."""
        return len(self.wall_s)

    @property
    def best_s(self) -> float:
        """The shortest wall-clock duration [s]: the call least disturbed by other load."""
        return min(self.wall_s)

    @property
    def median_s(self) -> float:
        """The median wall-clock duration [s]: the typical call."""
        return float(statistics.median(self.wall_s))

    @property
    def best_cpu_s(self) -> float:
        """The least CPU time of one call [s]."""
        return min(self.cpu_s)

    @property
    def median_cpu_s(self) -> float:
        """The median CPU time of one call [s]."""
        return float(statistics.median(self.cpu_s))


def time_calls(fn: Callable[[], Any], repeats: int) -> Timing:
    """Call `fn()` `repeats` times in a row and time each call.

    Parameters
    ----------
    fn : callable
        The work to time, without arguments (bind them with a lambda or
        `functools.partial`).
    repeats : int
        How many calls, >= 1.

    Returns
    -------
    Timing
        Each call's wall-clock and CPU duration [s], and the last call's result.

    Raises
    ------
    InvalidInputError
        If `repeats` is not an integer >= 1.
    """
    repeats = as_int(repeats, "repeats", min=1)
    wall, cpu = [], []
    result = None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        result = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return Timing(tuple(wall), tuple(cpu), result)


def best_of(fn: Callable[[], Any], repeats: int) -> float:
    """The shortest wall-clock duration [s] of `repeats` calls of `fn()` (see `time_calls`)."""
    return time_calls(fn, repeats).best_s


def median_of(fn: Callable[[], Any], repeats: int) -> float:
    """The median wall-clock duration [s] of `repeats` calls of `fn()` (see `time_calls`)."""
    return time_calls(fn, repeats).median_s
