"""The capability table is the one list of backends: names, the API and the docs follow it."""

from __future__ import annotations

from pathlib import Path

import pytest

import estim
from estim.ballistic import capabilities as caps
from estim.ballistic import registry
from estim.errors import InvalidInputError

DOCS = Path(__file__).resolve().parents[3] / "docs" / "architecture.md"


def test_docs_show_the_table_as_it_is():
    assert caps.markdown_table() in DOCS.read_text()


def test_names_follow_the_table():
    assert registry.names() == caps.estimator_names(bounce=None)
    assert set(registry.names()) == set(caps.estimator_names()) | set(caps.estimator_names(bounce=True))
    for name in registry.names():
        backend, drag, spin = caps.split_name(name)
        bounce = caps.split_bounce(name)[1]
        assert caps.name_of(backend, drag, spin, bounce) == name
        assert registry.parse(name).name == name
        assert {p for p, on in (("drag", drag), ("spin", spin)) if on} <= caps.BACKENDS[backend].estimates
        assert not bounce or caps.BACKENDS[backend].nonlinear_motion
    assert estim.ballistic.BATCH_METHODS == tuple(b for b, c in caps.BACKENDS.items() if c.batch)
    assert estim.ballistic.ONLINE_METHODS == tuple(b for b, c in caps.BACKENDS.items() if c.online)


@pytest.mark.parametrize("backend", [b for b, c in caps.BACKENDS.items() if not c.robust])
def test_the_api_refuses_what_the_table_says_a_backend_cannot_do(rig, backend):
    online = caps.BACKENDS[backend].online
    make = (lambda **kw: estim.OnlineTracker(rig, backend, **kw)) if online else \
        (lambda **kw: estim.estimate_ballistic(rig, None, backend, **kw))
    with pytest.raises(InvalidInputError, match="robust"):
        make(robust="huber")
    with pytest.raises(InvalidInputError, match="robust must be None"):
        estim.OnlineTracker(rig, "isam2", robust="tukey")
