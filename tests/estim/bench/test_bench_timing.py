"""`estim.bench.timing`: every call is timed, best and median are what they say, bad input is refused."""

from __future__ import annotations

import time

import pytest

from estim.bench.timing import Timing, best_of, median_of, time_calls
from estim.errors import InvalidInputError


def test_time_calls_times_each_call_and_keeps_the_last_result():
    calls = []

    def work():
        calls.append(len(calls))
        time.sleep(0.002 * len(calls))  # 2, 4, 6 ms
        return len(calls)

    t = time_calls(work, 3)
    assert isinstance(t, Timing) and t.n == 3 and calls == [0, 1, 2] and t.result == 3
    assert t.wall_s[0] >= 0.002 and t.wall_s[2] >= 0.006
    assert t.best_s == min(t.wall_s) and t.median_s == sorted(t.wall_s)[1]
    assert t.best_s <= t.median_s and t.best_cpu_s <= t.median_cpu_s
    assert t.best_cpu_s < 0.01  # sleeping costs no CPU time: the CPU clock is not the wall clock


def test_best_and_median_of():
    durations = iter([0.05, 0.0, 0.2])
    best = best_of(lambda: time.sleep(next(durations)), 3)
    assert 0.0 <= best < 0.05
    durations = iter([0.05, 0.0, 0.2])
    median = median_of(lambda: time.sleep(next(durations)), 3)
    assert 0.05 <= median < 0.2


@pytest.mark.parametrize("repeats", [0, -1, 1.5, True, "3"])
def test_repeats_must_be_a_positive_integer(repeats):
    with pytest.raises(InvalidInputError, match="repeats"):
        time_calls(lambda: None, repeats)
