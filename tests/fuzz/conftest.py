"""The fuzz suite: seeded, bounded hypothesis runs over the public entry points.

Every generated case must end in a valid result or in the library's own error
(`estim.EstimError`); any other exception is a defect and fails the test with the
inputs that caused it. Each test counts the cases it ran (`count_case`); the total
is printed at the end of the session and, with ``ESTIM_FUZZ_COUNTS=path``, written
there as JSON.
"""

from __future__ import annotations

import collections
import json
import os

import pytest

CASES: collections.Counter[str] = collections.Counter()


def pytest_terminal_summary(terminalreporter, exitstatus, config):  # noqa: ARG001
    if not CASES:
        return
    total = sum(CASES.values())
    terminalreporter.write_sep("-", f"fuzz: {total} generated cases in {len(CASES)} tests")
    for name, n in sorted(CASES.items()):
        terminalreporter.write_line(f"  {n:6d}  {name}")
    out = os.environ.get("ESTIM_FUZZ_COUNTS")
    if out:
        with open(out, "w", encoding="utf-8") as fh:
            json.dump({"total": total, "per_test": dict(sorted(CASES.items()))}, fh, indent=1)


@pytest.fixture
def count_case(request):
    """Call once per generated case: ``count_case()``."""
    name = request.node.nodeid.split("::", 1)[-1]

    def _count() -> None:
        CASES[name] += 1

    return _count
