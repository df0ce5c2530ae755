"""The one place where input arrays and scalars are checked and shape messages are written."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .errors import ArgumentTypeError, DimensionError, NonFiniteError, ParameterError, UnknownNameError


def as_matrix(name: str, value, *, shape: tuple[int | None, int | None] | None = None,
              allow_vector: bool = False) -> np.ndarray:
    """Return ``value`` as a finite, read-only 2-D float64 array.

    Parameters
    ----------
    name : str
        Parameter name used in error messages.
    value : array_like
        The matrix.  A 1-D array is accepted only when ``allow_vector`` (taken as a column).
    shape : tuple of (int or None), optional
        Expected shape; ``None`` entries are free.
    """
    _refuse_non_numbers(name, value, "matrix")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(f"{name} must be a numeric matrix, got {type(value).__name__}: {exc}") from None
    if arr.ndim == 1 and allow_vector:
        arr = arr.reshape(-1, 1)
    if arr.ndim == 0 and allow_vector:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise DimensionError(f"{name} must be a 2-D matrix, got an array with shape {arr.shape}")
    if shape is not None:
        exp = tuple("*" if s is None else s for s in shape)
        for got, want in zip(arr.shape, shape):
            if want is not None and got != want:
                raise DimensionError(f"{name} has shape {arr.shape}, expected ({exp[0]}, {exp[1]})")
    check_finite(name, arr)
    arr.setflags(write=False)
    return arr


def as_vector(name: str, value, *, size: int | None = None) -> np.ndarray:
    """Return ``value`` as a finite, read-only 1-D float64 array (optionally of length ``size``)."""
    _refuse_non_numbers(name, value, "vector")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(f"{name} must be a numeric vector, got {type(value).__name__}: {exc}") from None
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.ravel()
    if arr.ndim != 1:
        raise DimensionError(f"{name} must be a vector, got an array with shape {arr.shape}")
    if size is not None and arr.size != size:
        raise DimensionError(f"{name} has length {arr.size}, expected {size}")
    check_finite(name, arr)
    arr.setflags(write=False)
    return arr


def _non_number_at(value, index=()):
    """``(index, what)`` of the first boolean or string in a (nested) sequence or array (``what``:
    "a boolean (true/false)" or "a string ('1')", for messages); None if it holds neither."""
    if isinstance(value, (bool, np.bool_)):
        return index, "a boolean (true/false)"
    if isinstance(value, (str, bytes)):
        return index, f"a string ({str(value) if isinstance(value, str) else value!r})"   # np.str_: its text
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "bUS":
            return _non_number_at(value.flat[0], (0,) * value.ndim) if value.size else None
        if value.dtype != object:
            return None
        if value.ndim == 0:
            return _non_number_at(value.item(), index)
    if isinstance(value, (list, tuple, np.ndarray)):
        for i, v in enumerate(value):
            at = _non_number_at(v, index + (i,))
            if at is not None:
                return at
    return None


def _refuse_non_numbers(name: str, value, what: str) -> None:
    """Raise :class:`ArgumentTypeError` if ``value`` holds a boolean or a string (true/false and
    "1" are no numbers here: numpy would read them as 1/0 and 1.0)."""
    found = _non_number_at(value)
    if found is not None:
        at, kind = found
        where = f" at index {at}" if at else ""
        raise ArgumentTypeError(f"{name} must be a numeric {what}, got {kind}{where}")


def as_poles(name: str, value) -> np.ndarray:
    """Return ``value``, a sequence of poles (real or complex numbers), as a 1-D complex array.

    Only the form is checked (a string, a boolean, a nested list or a non-number is refused with
    a message naming ``name``); the count and the sign are the designer's to check."""
    if isinstance(value, (str, bytes, dict)) or not isinstance(value, (Sequence, np.ndarray)):
        raise ArgumentTypeError(f"{name} must be a list of numbers (the poles, real or complex), got "
                                f"{type(value).__name__} ({value!r})")
    arr = np.asarray(value, dtype=object).ravel() if isinstance(value, np.ndarray) else list(value)
    for i, v in enumerate(arr):
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, complex, np.number)):
            raise ArgumentTypeError(f"{name} must be a list of numbers (the poles, real or complex), got "
                                    f"{type(v).__name__} ({v!r}) at index {i}")
    if isinstance(value, np.ndarray) and value.ndim != 1:
        raise DimensionError(f"{name} must be a flat list of poles, got an array with shape {value.shape}")
    return np.asarray(value, dtype=complex).reshape(-1)


#: the largest magnitude a plant entry, a step value or a logged input may have: the products of
#: two such numbers (1e150 squared is 1e300) still fit in double; beyond it a step, a rank test or
#: a zero-order hold overflows
MAGNITUDE_LIMIT = 1e150


def check_magnitude(name: str, arr, limit: float = MAGNITUDE_LIMIT) -> None:
    """Raise :class:`ParameterError` if a finite ``arr`` holds an entry of magnitude ``limit`` or
    more (names the first such entry)."""
    a = np.asarray(arr, dtype=float)
    bad = np.abs(a) >= limit
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        at = f"[{', '.join(map(str, idx))}]" if idx else ""
        raise ParameterError(f"{name}{at} = {float(a[idx]):.6g}: must be below {limit:g} in "
                             "magnitude (beyond it products of two such numbers overflow double)")


def check_finite(name: str, arr: np.ndarray) -> None:
    """Raise :class:`NonFiniteError` if ``arr`` holds NaN or Inf (names the first bad entry)."""
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise NonFiniteError(f"{name} contains a non-finite value ({arr[idx]}) at index {idx}")


def as_float(name: str, value, *, low: float | None = None, high: float | None = None,
             low_open: bool = False, high_open: bool = False, allow_inf: bool = False) -> float:
    """Return ``value`` as a float within [low, high] (open ends as requested)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ArgumentTypeError(f"{name} must be a number, got {type(value).__name__} ({value!r})")
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise NonFiniteError(f"{name} must be finite, got {v}")
    if low is not None and (v < low or (low_open and v == low)):
        rel = ">" if low_open else ">="
        raise ParameterError(f"{name} must be {rel} {low}, got {v}")
    if high is not None and (v > high or (high_open and v == high)):
        rel = "<" if high_open else "<="
        raise ParameterError(f"{name} must be {rel} {high}, got {v}")
    return v


def as_int(name: str, value, *, low: int | None = None) -> int:
    """Return ``value`` as an int (>= ``low``)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ArgumentTypeError(f"{name} must be an integer, got {type(value).__name__} ({value!r})")
    v = int(value)
    if low is not None and v < low:
        raise ParameterError(f"{name} must be >= {low}, got {v}")
    return v


def as_names(name: str, value, *, count: int, default_prefix: str) -> tuple[str, ...]:
    """Return a tuple of ``count`` unique signal names (defaults ``prefix1..prefixN``)."""
    if value is None:
        return tuple(f"{default_prefix}{i + 1}" for i in range(count))
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise ArgumentTypeError(f"{name} must be a sequence of strings, got {type(value).__name__}")
    names = tuple(value)
    if not all(isinstance(s, str) and s for s in names):
        raise ArgumentTypeError(f"{name} must hold non-empty strings, got {names!r}")
    if len(names) != count:
        raise DimensionError(f"{name} has {len(names)} entries, expected {count} (one per row/column)")
    if len(set(names)) != len(names):
        dup = sorted({s for s in names if names.count(s) > 1})
        raise ParameterError(f"{name} must be unique, duplicated: {dup}")
    return names


def index_of(kind: str, names: Sequence[str], item) -> int:
    """Index of signal ``item`` (a name or a 0-based int) in ``names``; clear error otherwise."""
    if isinstance(item, (int, np.integer)) and not isinstance(item, bool):
        if not 0 <= int(item) < len(names):
            raise UnknownNameError(f"{kind} index {item} is out of range 0..{len(names) - 1}")
        return int(item)
    if not isinstance(item, str):
        raise ArgumentTypeError(f"{kind} must be a name or an index, got {type(item).__name__}")
    try:
        return list(names).index(item)
    except ValueError:
        raise UnknownNameError(f"unknown {kind} {item!r}; known: {', '.join(names)}") from None
