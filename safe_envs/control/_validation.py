"""Checks at the API boundary: bad input raises a one-line error that names the parameter.

The one place where the package checks what a user passes in: every constructor of the
control objects, the wrappers and the envs checks its numeric and boolean parameters with
the functions below, where they enter. The rules:

* a number is a real number: ``bool`` (a subclass of ``int``), strings, complex numbers and
  None are refused with ``TypeError``; NaN and inf with ``ValueError``;
* a sign or range the parameter needs (``positive``, ``nonnegative``, ``negative``,
  ``probability`` in the open interval (0, 1), ``fraction`` in [0, 1]) is a ``ValueError``;
* a flag is ``True`` or ``False`` (``numpy.bool_`` too): ``"no"`` would be truthy, 1.5 is
  no flag, so anything else is a ``TypeError`` instead of being read with ``bool()``;
* an integer is an ``int`` (``numpy.integer``) or an integral float such as ``5.0``;
* an array (:func:`as_vector`, :func:`as_matrix`, :func:`per_row`) that is no array of real
  numbers, has the wrong shape or holds NaN / inf is a ``ValueError``.
"""

from __future__ import annotations

import math
import numbers
from typing import Literal, overload

import numpy as np
from numpy.typing import ArrayLike


def _number(value: object, name: str) -> float:
    """``value`` as a float: TypeError unless a real number, ValueError for NaN and inf."""
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return number


def finite(value: object, name: str) -> float:
    """A finite real number."""
    return _number(value, name)


def positive(value: object, name: str) -> float:
    """A finite real number > 0."""
    number = _number(value, name)
    if not number > 0:
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")
    return number


@overload
def sampling_time(value: object, required: Literal[True]) -> float: ...


@overload
def sampling_time(value: object, required: bool = False) -> float | None: ...


def sampling_time(value: object, required: bool = False) -> float | None:
    """T_A [s] of the sampled-time method (sec. 3.2.2): a finite number > 0; None
    (continuous time, sec. 3.1) unless ``required``."""
    if value is None and not required:
        return None
    return positive(value, "sampling_time")


def positive_bound(value: object, name: str) -> float:
    """A real number > 0, where inf means "no bound" (NaN is refused)."""
    if isinstance(value, (int, float, np.floating)) and value == math.inf:
        return math.inf
    return positive(value, name)


def nonnegative(value: object, name: str) -> float:
    """A finite real number >= 0."""
    number = _number(value, name)
    if not number >= 0:
        raise ValueError(f"{name} must be finite and non-negative, got {value!r}")
    return number


def negative(value: object, name: str) -> float:
    """A finite real number < 0 (e.g. gamma of the invariance functions)."""
    number = _number(value, name)
    if not number < 0:
        raise ValueError(f"{name} must be a finite negative number, got {value!r}")
    return number


def probability(value: object, name: str) -> float:
    """A probability strictly between 0 and 1 (p, beta of ch. 4: 0 and 1 make no bound)."""
    number = _number(value, name)
    if not 0.0 < number < 1.0:
        raise ValueError(f"{name} must be a probability in (0, 1), got {value!r}")
    return number


def fraction(value: object, name: str) -> float:
    """A share in [0, 1]."""
    number = _number(value, name)
    if not 0.0 <= number <= 1.0:
        raise ValueError(f"{name} must lie in [0, 1], got {value!r}")
    return number


def boolean(value: object, name: str) -> bool:
    """``True`` or ``False`` (TypeError for anything else: ``"no"`` is not False)."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise TypeError(f"{name} must be True or False, got {value!r} ({type(value).__name__})")


def integer(value: object, name: str, minimum: int | None = None) -> int:
    """An integer (an integral float such as 5.0 too), at least ``minimum`` when given."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
    if not isinstance(value, numbers.Integral):
        if not (math.isfinite(value) and float(value).is_integer()):
            raise ValueError(f"{name} must be an integer, got {value!r}")
    # typeshed's numbers.Real.__trunc__ returns an Integral-like, not int: int() takes it.
    number = int(value)  # type: ignore[call-overload]
    if minimum is not None and number < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return number


def nearly_active_threshold(value: object, name: str = "threshold") -> float:
    """|Phi_th| of the nearly active constraints (Def. 5.7), a margin >= 0 below zero.

    Def. 5.7 calls Phi_th negative, Table 5.2 lists +0.05 m and Table 5.3 -0.025 m; the
    package takes the margin's size (Table 5.2's sign): a constraint is nearly active when
    Phi_i >= -threshold. A negative value would read as "already active by that much" under
    one reading and as the margin under the other, so it is refused rather than guessed.
    """
    number = _number(value, name)
    if number < 0:
        raise ValueError(
            f"{name} is the margin |Phi_th| >= 0 of Def. 5.7 (nearly active: Phi >= "
            f"-{name}; Table 5.3's Phi_th = -0.025 is {name}=0.025), got {value!r}"
        )
    return number


def as_array(value: ArrayLike, name: str) -> np.ndarray:
    """``np.asarray(value, float)`` whose error names the parameter; booleans and complex
    numbers are refused (a mask or a dropped imaginary part is no array of numbers)."""
    if type(value) is np.ndarray:
        if value.dtype.kind == "f":
            return value.astype(float, copy=False)
        raw = value
    else:
        if isinstance(value, (str, bytes)):
            raise ValueError(f"{name} must be a number or an array of numbers, got {value!r}")
        try:
            raw = np.asarray(value)
        except (TypeError, ValueError):
            raw = None
    if raw is not None and raw.dtype.kind in "bc":
        kind = "booleans" if raw.dtype.kind == "b" else "complex numbers"
        raise ValueError(f"{name} must be real numbers, got {kind}: {value!r}")
    try:
        return np.asarray(value if raw is None else raw, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number or an array of numbers, got {value!r}") from None


def as_vector(value: ArrayLike, name: str, size: int | None = None) -> np.ndarray:
    """Return ``value`` as a finite 1-D float array, optionally of length ``size``."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.ndim == 1:
        arr = value  # per-step fast path: no conversion
    else:
        arr = as_array(value, name)
        if arr.ndim == 0 and size in (None, 1):
            arr = arr.reshape(1)
        if arr.ndim != 1:
            raise ValueError(f"{name} must be a 1-D array, got shape {arr.shape}")
    if size is not None and arr.shape[0] != size:
        raise ValueError(f"{name} must have length {size}, got {arr.shape[0]}")
    # NaN and inf propagate through the dot product; only then is the element check needed
    # (a huge finite entry can overflow the dot product too).
    if not math.isfinite(arr @ arr) and not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf: {arr}")
    return arr


def bound_vector(value: ArrayLike, name: str, size: int) -> np.ndarray:
    """Input bounds: ``size`` numbers, +-inf for no bound, NaN refused."""
    arr = as_array(value, name).reshape(-1) if np.ndim(value) <= 1 else None
    if arr is None or arr.shape != (size,):
        raise ValueError(f"{name} must be {size} numbers (inf for no bound), got {value!r}")
    if np.isnan(arr).any():
        raise ValueError(f"{name} contains NaN: {arr}")
    return arr


def as_matrix(value: ArrayLike, name: str, shape: tuple[int | None, int | None]) -> np.ndarray:
    """Return ``value`` as a finite 2-D float array with the given (partly free) shape."""
    arr = as_array(value, name)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array, got shape {arr.shape}")
    for axis, expected in enumerate(shape):
        if expected is not None and arr.shape[axis] != expected:
            raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def per_row(
    value: ArrayLike, name: str, rows: int, *, negative: bool = False, positive: bool = False
) -> np.ndarray:
    """Broadcast a scalar or per-constraint parameter to ``rows`` entries and check its sign."""
    arr = value if type(value) is np.ndarray and value.dtype == np.float64 else None
    if arr is None:
        arr = as_array(value, name)
    if arr.ndim == 0:
        arr = np.full(rows, float(arr))
    elif arr.shape != (rows,):
        raise ValueError(f"{name} must be a scalar or have length {rows}, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")
    if negative and not (arr < 0).all():
        raise ValueError(f"{name} must be negative (thesis: gamma < 0), got {arr}")
    if positive and not (arr > 0).all():
        raise ValueError(f"{name} must be positive, got {arr}")
    return arr
