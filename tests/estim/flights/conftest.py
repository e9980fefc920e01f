"""A small, fast slice of the real table-tennis data: 8 shots of each fold, fitted once."""

from __future__ import annotations

import pytest

from estim.flights.benchmark import prepare
from estim.io.flights import load_table_tennis

PER_FOLD = 8


@pytest.fixture(scope="session")
def tt_data():
    return load_table_tennis()


def subset(data, per_fold: int = PER_FOLD):
    """The first `per_fold` evaluated shots of every fold that have a bounce."""
    out, seen = [], {f: 0 for f in range(5)}
    for s in data.evaluated:
        if seen[s.cv_fold] < per_fold and s.shot_id not in ("shot_0129", "shot_0143"):
            out.append(s)
            seen[s.cv_fold] += 1
    return out


@pytest.fixture(scope="session")
def tt_prep(tt_data):
    return prepare(tt_data, subset(tt_data))
