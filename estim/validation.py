"""Argument checks shared by the public functions: scalars, arrays, choices.

One rule for every public function: booleans are not numbers (``True`` is not a
gain of 1), numpy scalars are numbers like Python's, strings are not numbers (no
``"1.5"`` parsed behind the user's back), and complex values are refused. Each
helper returns the clean value and raises `InvalidInputError` naming the
argument (the name given, e.g. ``"sigma_px"`` or, from the CLI, ``"--sigma-px"``)
and what was wrong: ``--sigma-px must be > 0, got -1``.

The scalar checks (`as_int`, `as_float`, `as_bool`, `as_choice`) take a fast path
for plain Python ``int``/``float``/``bool`` values so that hot loops can call them.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Collection
from typing import Any

import numpy as np

from estim.errors import InvalidInputError
from estim.typing import ArrayLike, FloatArray


def readonly_copy(value: ArrayLike, dtype: type | None = np.float64) -> np.ndarray:
    """A copy of `value` (as `dtype`; None keeps its own) that cannot be written to:
    how immutable values (cameras, estimates, samples, networks) hold their arrays."""
    arr = np.array(value, dtype=dtype, copy=True)
    arr.setflags(write=False)
    return arr


_NUMERIC_KINDS = frozenset("iuf")


def _bad_element(arr: np.ndarray) -> Any:
    """The first element of an object array that is a bool, string, bytes or complex (or None if none is)."""
    for v in arr.flat:
        if isinstance(v, (bool, np.bool_, str, bytes, complex, np.complexfloating)):
            return v
    return None


def _holds_bool(value: list | tuple) -> bool:
    """Whether a (nested) list or tuple holds a Python or numpy boolean."""
    return any(isinstance(v, (bool, np.bool_)) or (isinstance(v, (list, tuple)) and _holds_bool(v)) for v in value)


def to_float(value: ArrayLike, name: str) -> FloatArray:
    """`value` as a float64 array, or `InvalidInputError` if it is not numeric.

    Integers and floats of any width are numbers; booleans, strings and complex
    values are not (they raise, rather than turn into 1.0, a parsed number, or
    a silently dropped imaginary part).
    """
    if type(value) is np.ndarray and value.dtype == np.float64:  # fast path
        return value
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged nested lists
        raise InvalidInputError(f"{name} must be numeric, got {type(value).__name__}: {exc}") from None
    kind = raw.dtype.kind
    if kind in _NUMERIC_KINDS:
        if isinstance(value, (list, tuple)) and _holds_bool(value):   # numpy takes [True, 0.5] as [1.0, 0.5]
            raise InvalidInputError(f"{name} must be numeric, holds a boolean ({_describe(value)})")
        return raw.astype(np.float64, copy=False)
    if kind == "b":
        raise InvalidInputError(f"{name} must be numeric, got booleans ({_describe(value)})")
    if kind == "c":
        raise InvalidInputError(f"{name} must be real, got complex values ({_describe(value)})")
    if kind in "USV":
        raise InvalidInputError(f"{name} must be numeric, got text ({_describe(value)})")
    if kind == "O":
        bad = _bad_element(raw)
        if bad is not None:
            raise InvalidInputError(f"{name} must be numeric, holds {type(bad).__name__} {bad!r}")
    try:
        return np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise InvalidInputError(f"{name} must be numeric, got {type(value).__name__}: {exc}") from None


def as_float_array(
    value: ArrayLike,
    name: str,
    shape: tuple[int | None, ...],
    *,
    allow_nan: bool = False,
) -> FloatArray:
    """Return `value` as float64 with the given shape (None = any length).

    Raises
    ------
    InvalidInputError
        If it cannot be converted, has the wrong shape, or holds inf (or NaN
        unless `allow_nan`).
    """
    arr = to_float(value, name)
    if arr.ndim != len(shape) or any(want is not None and got != want for got, want in zip(arr.shape, shape)):
        want_txt = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise InvalidInputError(f"{name} must have shape {want_txt}, got {arr.shape}")
    if np.isinf(arr).any():
        raise InvalidInputError(f"{name} holds inf values")
    if not allow_nan and np.isnan(arr).any():
        bad = np.argwhere(np.isnan(arr))[0]
        raise InvalidInputError(f"{name} holds NaN (first at index {tuple(int(i) for i in bad)})")
    return arr


def as_points(value: ArrayLike, name: str, dim: int, *, allow_nan: bool = False) -> tuple[FloatArray, bool]:
    """Accept one point (dim,) or a batch (N, dim); return the batch and whether input was single."""
    arr = to_float(value, name)
    single = np.ndim(arr) == 1
    arr = as_float_array(np.atleast_2d(arr) if single else arr, name, (None, dim), allow_nan=allow_nan)
    return arr, single


def as_positive(value: float, name: str) -> float:
    """A finite, strictly positive scalar (a bool or a string is not one; see `as_float`)."""
    if type(value) is float:  # fast path
        x = value
    else:
        try:
            x = as_float(value, name, finite=False)
        except InvalidInputError:
            raise InvalidInputError(f"{name} must be a number, got {_describe(value)}") from None
    if not (math.isfinite(x) and x > 0.0):
        shown = _describe(value) if isinstance(value, (int, np.integer)) else repr(value)
        raise InvalidInputError(f"{name} must be finite and > 0, got {shown}")
    return x


# ---------------------------------------------------------------------- scalars
def _describe(value: Any) -> str:
    """`value` as a message shows it: ``-1`` for -1.0, ``nan``, ``'abc'``, ``True``."""
    if isinstance(value, (bool, np.bool_)):
        return repr(bool(value))
    if isinstance(value, (float, np.floating)):
        x = float(value)
        if math.isfinite(x) and x.is_integer() and abs(x) < 1e15:
            return str(int(x))
        return repr(x)
    if isinstance(value, (int, np.integer)):
        text = str(int(value))
        return text if len(text) <= 20 else f"{text[:6]}... ({len(text.lstrip('-'))} digits)"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_bool(value: Any) -> bool:
    return isinstance(value, (bool, np.bool_))


def _check_range(x: float, value: Any, name: str, lo: float | None, hi: float | None, positive: bool) -> None:
    if positive and not x > 0:
        raise InvalidInputError(f"{name} must be > 0, got {_describe(value)}")
    if lo is not None and not x >= lo:
        raise InvalidInputError(f"{name} must be >= {_describe(lo)}, got {_describe(value)}")
    if hi is not None and not x <= hi:
        raise InvalidInputError(f"{name} must be <= {_describe(hi)}, got {_describe(value)}")


def as_float(value: Any, name: str, *, min: float | None = None, max: float | None = None,  # noqa: A002
             finite: bool = True, positive: bool = False) -> float:
    """`value` as a Python float, checked.

    Parameters
    ----------
    value : int, float or numpy real scalar (a 0-d or one-element array too)
        Not a bool, string or complex.
    name : str
        The argument's name, for the message.
    min, max : float, optional
        Inclusive bounds.
    finite : bool
        Refuse NaN and inf (default). With False, NaN passes the bounds unchecked.
    positive : bool
        Require > 0.

    Raises
    ------
    InvalidInputError
        Naming `name`: ``sigma_px must be > 0, got -1``.
    """
    if type(value) is float:  # fast path
        x = value
    elif _is_bool(value):
        raise InvalidInputError(f"{name} must be a number, got the boolean {bool(value)!r}")
    elif isinstance(value, (numbers.Real, np.floating, np.integer)):
        try:
            x = float(value)
        except OverflowError:  # a 400-digit int: beyond every float
            x = math.inf if value > 0 else -math.inf
    elif isinstance(value, np.ndarray) and value.size == 1 and value.dtype.kind in _NUMERIC_KINDS:
        x = float(value.reshape(()))
    else:
        raise InvalidInputError(f"{name} must be a number, got {type(value).__name__} {_describe(value)}")
    if math.isnan(x) or math.isinf(x):
        if finite:
            raise InvalidInputError(f"{name} must be finite, got {_describe(value)}")
        if math.isnan(x):
            return x
    _check_range(x, value, name, min, max, positive)
    return x


def as_int(value: Any, name: str, *, min: int | None = None, max: int | None = None) -> int:  # noqa: A002
    """`value` as a Python int, checked.

    Accepts Python and numpy integers, and floats with an integral value (``640.0``);
    refuses bools, strings, and floats with a fraction (``320.5`` is not rounded).

    Raises
    ------
    InvalidInputError
        Naming `name`: ``--throws must be >= 1, got -1``.
    """
    if type(value) is int:  # fast path
        n = value
    elif _is_bool(value):
        raise InvalidInputError(f"{name} must be an integer, got the boolean {bool(value)!r}")
    elif isinstance(value, (int, np.integer)):
        n = int(value)
    elif isinstance(value, (float, np.floating)):
        x = float(value)
        if not (math.isfinite(x) and x.is_integer()):
            raise InvalidInputError(f"{name} must be an integer, got {_describe(value)}")
        n = int(x)
    else:
        raise InvalidInputError(f"{name} must be an integer, got {type(value).__name__} {_describe(value)}")
    if min is not None and n < min:
        raise InvalidInputError(f"{name} must be >= {min}, got {n}")
    if max is not None and n > max:
        raise InvalidInputError(f"{name} must be <= {max}, got {n}")
    return n


def as_probability(value: Any, name: str) -> float:
    """A probability strictly between 0 and 1 (a level, a coverage): `as_float`'s rules, then the range."""
    p = as_float(value, name)
    if not 0.0 < p < 1.0:
        raise InvalidInputError(f"{name} must be in (0, 1), got {_describe(value)}")
    return p


def as_bool(value: Any, name: str) -> bool:
    """`value` as a bool: only ``True``/``False`` (or numpy's); ``1``, ``"yes"`` and ``None`` are refused."""
    if value is True or value is False:  # fast path
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    raise InvalidInputError(f"{name} must be True or False, got {type(value).__name__} {_describe(value)}")


def as_choice(value: Any, name: str, choices: Collection[str]) -> str:
    """`value` if it is one of the strings `choices`; otherwise `InvalidInputError` listing them."""
    if isinstance(value, str) and value in choices:
        return value
    listed = ", ".join(repr(c) for c in choices)
    raise InvalidInputError(f"{name} must be one of {listed}; got {_describe(value)}")
