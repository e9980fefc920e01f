"""Shared strategies and the one outcome rule of the fuzz suite."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from estim.errors import EstimError


def fuzz_settings(max_examples: int) -> settings:
    """Seeded and bounded: the same cases on every run, no deadline (CI machines are slow)."""
    return settings(max_examples=max_examples, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                           HealthCheck.data_too_large, HealthCheck.filter_too_much])


class Defect(AssertionError):
    """A generated case ended in an exception that is not the library's own."""


def outcome(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> tuple[bool, Any]:
    """(True, result) or (False, the EstimError); anything else raised is a `Defect` naming the call."""
    try:
        return True, fn(*args, **kwargs)
    except EstimError as exc:
        assert str(exc), "an EstimError must say what is wrong"
        return False, exc
    except Exception as exc:  # noqa: BLE001 - the point: no other exception may escape
        name = getattr(fn, "__qualname__", repr(fn))
        shown = ", ".join([_short(a) for a in args] + [f"{k}={_short(v)}" for k, v in kwargs.items()])
        raise Defect(f"{name}({shown}) raised {type(exc).__name__}: {exc}") from exc


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 200 else text[:197] + "..."


def all_finite(value: Any) -> bool:
    """Every entry a finite real number (complex, text or objects are not)."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "biuf":
        return False
    return bool(np.isfinite(arr.astype(float)).all())


# ---------------------------------------------------------------------- strategies
# Scalars a user (or a messy file) might pass where a number is expected.
nasty_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, 1e-200, -1.0, 1e300, math.nan, math.inf, -math.inf]),
)
nasty_scalars = st.one_of(
    nasty_floats,
    st.integers(min_value=-(2**70), max_value=2**70),
    st.booleans(),
    st.sampled_from([None, "1.5", "", "nan", b"1", 1 + 2j, [1.0], (), {}, np.float32(2.5), np.int64(3),
                     np.bool_(True), np.array(1.0), np.array([1.0, 2.0]), object()]),
)
moderate_floats = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


def arrays_like(shape: tuple[int, ...], elements: st.SearchStrategy | None = None) -> st.SearchStrategy:
    """Arrays of the right shape, with now and then a wrong shape, a NaN/inf, or another dtype."""
    from hypothesis.extra import numpy as hnp

    elements = elements if elements is not None else st.floats(-1e4, 1e4, allow_nan=False)
    right = hnp.arrays(np.float64, shape, elements=elements)
    poisoned = right.flatmap(lambda a: st.sampled_from([np.nan, np.inf, -np.inf]).map(
        lambda bad: _poison(a, bad)))
    wrong_shape = st.sampled_from([(), (0,), (1,), tuple(s + 1 for s in shape), shape[:-1] or (2,),
                                   (*shape, 1)]).flatmap(lambda s: hnp.arrays(np.float64, s, elements=elements))
    other_dtype = right.flatmap(lambda a: st.sampled_from([a.astype(bool), a.astype(complex), a.astype(object),
                                                           a.astype(np.float32), a.astype(int), a.tolist()]))
    return st.one_of(right, right, poisoned, wrong_shape, other_dtype, nasty_scalars)


def _poison(a: np.ndarray, bad: float) -> np.ndarray:
    a = a.copy()
    if a.size:
        a.flat[a.size // 2] = bad
    return a
