"""Fuzz: scenario files (sim.scenario). Any edit of any field, and any bytes as a file, end in a
valid `Scenario` or a `ScenarioError` naming the file."""

from __future__ import annotations

import copy
import math
import tomllib

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import estim
from sim.scenario import builtin_scenarios, load_scenario, parse_scenario
from tests.fuzz._common import fuzz_settings, outcome

toml_values = st.recursive(
    st.one_of(st.booleans(), st.integers(-(2**63), 2**63 - 1), st.floats(allow_nan=True), st.text(max_size=5),
              st.sampled_from([0, 1, -1, 10**7, 10**15, 320.5, 1e-300, 1e300])),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=4), inner, max_size=2)),
    max_leaves=6)


@pytest.fixture(scope="module")
def lund() -> dict:
    return tomllib.loads(builtin_scenarios()["lund2002"].read_text(encoding="utf-8"))


def _paths(d: dict, prefix: tuple = ()) -> list[tuple]:
    out = []
    for k, v in d.items():
        out.append((*prefix, k))
        if isinstance(v, dict):
            out += _paths(v, (*prefix, k))
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for i, item in enumerate(v):
                out += _paths(item, (*prefix, k, i))
    return out


@fuzz_settings(250)
@given(data=st.data(), value=toml_values, drop=st.booleans())
def test_edited_fields(count_case, lund, data, value, drop):
    count_case()
    doc = copy.deepcopy(lund)
    path = data.draw(st.sampled_from(_paths(doc)))
    node = doc
    for key in path[:-1]:
        node = node[key]
    if drop:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    ok, s = outcome(parse_scenario, doc, source="lund2002.toml")
    if ok:
        assert 1 <= s.n_frames <= 100_000 and math.isfinite(s.frame_period_s) and s.frame_period_s > 0
        assert all(isinstance(v, int) and not isinstance(v, bool) for cam in s.cameras for v in cam.size_px)
        assert np.isfinite(s.frame_times_s).all()
        s.rig.project(np.array([-1.5, 0.0, 1.2]))
    else:
        assert isinstance(s, estim.ScenarioError) and "lund2002.toml" in str(s)


@fuzz_settings(60)
@given(content=st.one_of(st.binary(max_size=200), st.text(max_size=200).map(lambda t: t.encode("utf-8")),
                         st.text(max_size=100).map(lambda t: t.encode("utf-16"))),
       suffix=st.sampled_from([".toml", ".npz", ".txt", ""]))
def test_any_bytes_as_a_scenario_file(count_case, tmp_path_factory, content, suffix):
    count_case()
    path = tmp_path_factory.mktemp("sc") / f"s{suffix}"
    path.write_bytes(content)
    ok, s = outcome(load_scenario, path)
    assert not ok and isinstance(s, estim.ScenarioError), s
