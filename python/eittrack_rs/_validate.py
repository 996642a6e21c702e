"""Argument checks shared by the public functions: name the argument, say what was expected
and what arrived, and never reshape, truncate or cast with loss."""

from __future__ import annotations

import numbers

import numpy as np


def real_array(name: str, x, *, ndim: int | None = None, finite: bool = True) -> np.ndarray:
    """`x` as a C-contiguous float64 array (a view when it already is one)."""
    arr = np.asarray(x)
    if arr.dtype == object or not (
        np.issubdtype(arr.dtype, np.floating)
        or np.issubdtype(arr.dtype, np.integer)
        or arr.dtype == bool
    ):
        raise TypeError(f"{name}: expected a real numeric array, got dtype {arr.dtype}")
    if arr.dtype == bool:
        raise TypeError(f"{name}: expected a real numeric array, got dtype bool")
    if np.issubdtype(arr.dtype, np.floating) and arr.dtype.itemsize > 8:
        raise TypeError(f"{name}: {arr.dtype} would lose precision as float64")
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(f"{name}: expected a {ndim}-D array, got shape {arr.shape}")
    out = np.ascontiguousarray(arr, dtype=np.float64)
    if finite and out.size and not np.isfinite(out).all():
        bad = np.argwhere(~np.isfinite(out))[0]
        where = tuple(int(b) for b in bad)
        raise ValueError(f"{name}: expected finite values, got {out[tuple(bad)]} at index {where}")
    return out


def index_array(name: str, x, *, ndim: int | None = None) -> np.ndarray:
    """`x` as an int64 array of non-negative indices; floats must be whole numbers."""
    arr = np.asarray(x)
    if np.issubdtype(arr.dtype, np.floating):
        if arr.size and not (np.isfinite(arr).all() and (arr == np.round(arr)).all()):
            raise TypeError(f"{name}: expected integer indices, got non-integral floats")
    elif not np.issubdtype(arr.dtype, np.integer):
        raise TypeError(f"{name}: expected integer indices, got dtype {arr.dtype}")
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(f"{name}: expected a {ndim}-D array, got shape {arr.shape}")
    out = np.ascontiguousarray(arr, dtype=np.int64)
    if out.size and out.min() < 0:
        raise ValueError(f"{name}: expected non-negative indices, got {int(out.min())}")
    return out


def positive_scalar(name: str, x) -> float:
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        raise TypeError(f"{name}: expected a real number, got {type(x).__name__}")
    v = float(x)
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name}: expected a positive finite number, got {x}")
    return v


def frames(name: str, y, n_meas: int) -> np.ndarray:
    """Voltage frames (T, n_meas), time-major; T = 0 is refused."""
    arr = real_array(name, y, ndim=2)
    if arr.shape[1] != n_meas:
        raise ValueError(
            f"{name}: expected {n_meas} columns (one per measurement), got shape {arr.shape}"
        )
    if arr.shape[0] == 0:
        raise ValueError(f"{name}: expected at least one frame, got 0")
    return arr


def choice(name: str, value, options) -> str:
    if value not in options:
        raise ValueError(f"{name}: expected one of {sorted(options)}, got {value!r}")
    return value
