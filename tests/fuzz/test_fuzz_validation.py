"""Fuzz: the scalar and array checks every public function shares (estim.validation):
booleans are not numbers, numpy scalars are, strings and complex values are not."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from estim.validation import as_bool, as_choice, as_float, as_int, as_positive, to_float
from tests.fuzz._common import fuzz_settings, nasty_scalars, outcome

numpy_numbers = st.one_of(st.integers(-(2**31), 2**31).map(np.int64), st.floats(width=32).map(np.float32),
                          st.floats().map(np.float64), st.integers(0, 255).map(np.uint8))
anything = st.one_of(nasty_scalars, numpy_numbers, st.text(max_size=3), st.lists(st.floats(), max_size=3))


def _is_bool(v) -> bool:
    return isinstance(v, (bool, np.bool_))


def _is_text(v) -> bool:
    return isinstance(v, (str, bytes))


@fuzz_settings(400)
@given(value=anything, lo=st.one_of(st.none(), st.floats(-10, 10)), positive=st.booleans(), finite=st.booleans())
def test_as_float(count_case, value, lo, positive, finite):
    count_case()
    ok, x = outcome(as_float, value, "x", min=lo, positive=positive, finite=finite)
    if ok:
        assert type(x) is float and not _is_bool(value) and not _is_text(value)
        assert not isinstance(value, (complex, np.complexfloating))
        if finite:
            assert math.isfinite(x)
        if positive and not math.isnan(x):
            assert x > 0
    elif isinstance(value, (int, float, np.integer, np.floating)) and not _is_bool(value):
        f = float(value)
        if math.isfinite(f) and (lo is None or f >= lo) and (not positive or f > 0):
            raise AssertionError(f"as_float refused the number {value!r}: {x}")


@fuzz_settings(300)
@given(value=anything, lo=st.one_of(st.none(), st.integers(-5, 5)))
def test_as_int(count_case, value, lo):
    count_case()
    ok, n = outcome(as_int, value, "n", min=lo)
    if ok:
        assert type(n) is int and not _is_bool(value) and n == value   # exact (a float cannot hold 2**53 + 1)
        assert lo is None or n >= lo
    elif isinstance(value, (int, np.integer)) and not _is_bool(value) and (lo is None or value >= lo):
        raise AssertionError(f"as_int refused the integer {value!r}: {n}")


@fuzz_settings(200)
@given(value=anything)
def test_as_bool_choice_positive(count_case, value):
    count_case()
    ok, b = outcome(as_bool, value, "flag")
    assert ok == _is_bool(value)
    ok, c = outcome(as_choice, value, "mode", ("raise", "nan"))
    assert ok == (isinstance(value, str) and value in ("raise", "nan"))
    ok, x = outcome(as_positive, value, "sigma_px")
    if ok:
        assert x > 0 and math.isfinite(x) and not _is_bool(value) and not _is_text(value)


@fuzz_settings(300)
@given(value=st.one_of(anything, st.lists(anything, max_size=3), st.lists(st.lists(st.floats(), max_size=2),
                                                                          max_size=3)))
def test_to_float(count_case, value):
    count_case()
    ok, arr = outcome(to_float, value, "a")
    if ok:
        assert isinstance(arr, np.ndarray) and arr.dtype == np.float64
        flat = np.asarray(value, dtype=object).ravel() if not isinstance(value, np.ndarray) else value.ravel()
        assert not any(_is_bool(v) or _is_text(v) or isinstance(v, (complex, np.complexfloating)) for v in flat)


def test_huge_integers_are_not_finite_floats(count_case):
    count_case()
    for f in (as_float, as_positive):
        ok, exc = outcome(f, 10**400, "x")
        assert not ok and "finite" in str(exc) and len(str(exc)) < 80
    assert as_int(10**400, "n") == 10**400


def test_a_boolean_mixed_into_numbers_is_refused(count_case):
    count_case()
    for value in ([True, 0.0, 1.0], (1, np.bool_(False)), [[1.0, 2.0], [False, 1.0]]):
        ok, exc = outcome(to_float, value, "spin_radps")
        assert not ok and "spin_radps must be numeric, holds a boolean" in str(exc)
    assert to_float([1, 2.5, np.float32(3)], "x").tolist() == [1.0, 2.5, 3.0]
