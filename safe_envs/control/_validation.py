"""Checks at the API boundary: bad input raises a ValueError that names the problem."""

from __future__ import annotations

import math

import numpy as np


def as_vector(value, name: str, size: int | None = None) -> np.ndarray:
    """Return ``value`` as a finite 1-D float array, optionally of length ``size``."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.ndim == 1:
        arr = value  # per-step fast path: no conversion
    else:
        arr = np.asarray(value, dtype=float)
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


def as_matrix(value, name: str, shape: tuple[int | None, int | None]) -> np.ndarray:
    """Return ``value`` as a finite 2-D float array with the given (partly free) shape."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array, got shape {arr.shape}")
    for axis, expected in enumerate(shape):
        if expected is not None and arr.shape[axis] != expected:
            raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def per_row(value, name: str, rows: int, *, negative: bool = False, positive: bool = False):
    """Broadcast a scalar or per-constraint parameter to ``rows`` entries and check its sign."""
    arr = np.asarray(value, dtype=float)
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
