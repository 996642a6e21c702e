"""Real measurement data in EIDORS's layout.

Two steps turn a measurement file into the difference data the trackers expect:

1. :func:`from_eidors_layout` selects and reorders the ``L * L`` slots of an EIDORS
   adjacent-drive / adjacent-measurement file (``mk_stim_patterns(L, 1, '{ad}', '{ad}',
   {'meas_current'})``) into the order of ``Protocol.adjacent(L)`` (pyEIT's
   ``protocol.create(L, dist_exc=1, step_meas=1, parser_meas="std")``), dropping the slots
   whose measurement pair touches a driven electrode. It never changes a value or a sign.
2. :func:`eittrack_rs.io.calibration.calibrate` turns absolute frames and a reference
   (empty-tank) frame into difference data in the model's units and signs, channel by channel.

Pure numpy: nothing here needs the compiled core.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np

__all__ = ["eidors_adjacent_slots", "from_eidors_layout"]


def _check_n_electrodes(n_electrodes: Any) -> int:
    if isinstance(n_electrodes, bool) or not isinstance(n_electrodes, numbers.Integral):
        raise TypeError(f"n_electrodes: expected an integer, got {type(n_electrodes).__name__}")
    n = int(n_electrodes)
    if n < 4:
        raise ValueError(
            f"n_electrodes: expected at least 4 electrodes (adjacent drive and "
            f"measurement keep L - 3 pairs per pattern), got {n}"
        )
    return n


def eidors_adjacent_slots(n_electrodes: int = 16) -> np.ndarray:
    """Slot indices of the EIDORS adjacent layout, in ``Protocol.adjacent(L)`` order.

    EIDORS slot ``L * i + j`` holds stimulation ``i`` (electrodes ``i, i + 1 mod L``) and
    measurement ``j`` (electrodes ``j, j + 1 mod L``). ``Protocol.adjacent(L)`` runs over drive
    patterns ``i = 0 .. L-1`` (drive pair ``(i, i + 1)``) and, within a pattern, over the
    measurement pairs ``(n, m) = (j + 1, j)`` for ``j = 0 .. L-1``, dropping pairs that touch
    a driven electrode (``L - 3`` per pattern). Row ``r`` of that protocol is slot
    ``eidors_adjacent_slots(L)[r]``.

    Returns an ``(L * (L - 3),)`` int64 array (208 entries for ``L = 16``), increasing.
    """
    n_el = _check_n_electrodes(n_electrodes)
    slots = []
    for i in range(n_el):
        driven = {i, (i + 1) % n_el}
        for j in range(n_el):
            if j in driven or (j + 1) % n_el in driven:
                continue
            slots.append(n_el * i + j)
    return np.asarray(slots, dtype=np.int64)


def _as_numeric(name: str, a: Any) -> np.ndarray:
    arr = np.asarray(a)
    if arr.dtype.kind not in "iufc":
        raise TypeError(f"{name}: expected a real or complex numeric array, got dtype {arr.dtype}")
    if arr.dtype.kind in "iu":
        arr = arr.astype(np.float64)
    return arr


def _check_finite(name: str, arr: np.ndarray) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        first = np.unravel_index(int(np.argmax(bad)), arr.shape)
        raise ValueError(
            f"{name}: expected finite values, got {int(bad.sum())} non-finite "
            f"(first at index {tuple(int(k) for k in first)})"
        )


def from_eidors_layout(x: Any, n_electrodes: int = 16) -> np.ndarray:
    """Map EIDORS adjacent-drive/adjacent-measurement data to ``Protocol.adjacent(L)`` order.

    Parameters
    ----------
    x : array_like, shape ``(L*L,)``, ``(L*L, T)`` or ``(T, L*L)``
        Voltages in the EIDORS layout: slot ``L * i + j`` is stimulation ``i`` (drive
        electrodes ``i, i + 1 mod L``) and measurement ``j`` (electrodes ``j, j + 1 mod L``),
        as stored by ``mk_stim_patterns(L, 1, '{ad}', '{ad}', {'meas_current'})``.
        ``(L*L, T)`` is EIDORS's own storage (slots by frames); a ``(L*L, L*L)`` array is read
        that way too. Real or complex; integers are converted to float64.
    n_electrodes : int
        Number of electrodes ``L`` (default 16).

    Returns
    -------
    numpy.ndarray, shape ``(L*(L-3),)`` or ``(T, L*(L-3))``
        ``(208,)`` or ``(T, 208)`` for ``L = 16``, time-major, in ``Protocol.adjacent(L)``
        order: drive patterns ``i = 0 .. L-1`` (pair ``(i, i+1)``), and within each the
        measurement pairs ``(n, m) = (j + 1, j)``, ``j = 0 .. L-1``, without the pairs that
        touch a driven electrode. A 1-D input gives a 1-D result. Complex input stays
        complex; floating dtypes are kept.

    Notes
    -----
    The mapping only selects and reorders slots; it never flips a sign or rescales. The
    protocol's value for pair ``(j + 1, j)`` is ``U_{j+1} - U_j``; what a file stores in the
    slot for electrodes ``(j, j + 1)`` depends on the instrument and on EIDORS's drive and
    measurement sign conventions. In the IIRC 2006 sample (``iirc_data_2006.mat``) the stored
    values are, channel by channel, of the opposite sign to the model's
    ``U_{j+1} - U_j`` with +1 A into electrode ``i`` (they read ``U_j - U_{j+1}``, up to the
    channel's gain). :func:`calibrate` absorbs any per-channel sign and gain, so no global
    flip is applied or needed here.

    Raises
    ------
    ValueError
        If ``x`` has more than 2 dimensions, no axis of length ``L*L``, no frames, or
        non-finite values in the kept slots. The dropped slots (measurement pair touching a
        driven electrode) are not data and are not read, so a NaN there is allowed.
    TypeError
        If ``x`` is not numeric or ``n_electrodes`` is not an integer.
    """
    n_el = _check_n_electrodes(n_electrodes)
    arr = _as_numeric("x", x)
    n_slots = n_el * n_el
    if arr.ndim == 1:
        if arr.shape[0] != n_slots:
            raise ValueError(
                f"x: expected {n_slots} slots for {n_el} electrodes (EIDORS adjacent "
                f"layout), got shape {arr.shape}"
            )
        frames = arr[None, :]
    elif arr.ndim == 2:
        if arr.shape[0] == n_slots:
            frames = arr.T  # EIDORS storage: slots by frames (also for (L*L, L*L))
        elif arr.shape[1] == n_slots:
            frames = arr
        else:
            raise ValueError(
                f"x: expected shape ({n_slots}, T) (slots by frames, as EIDORS stores it) "
                f"or (T, {n_slots}) for {n_el} electrodes, got shape {arr.shape}"
            )
        if frames.shape[0] == 0:
            raise ValueError(f"x: expected at least one frame, got shape {arr.shape}")
    else:
        raise ValueError(
            f"x: expected a 1-D or 2-D array ({n_slots},), ({n_slots}, T) or "
            f"(T, {n_slots}), got {arr.ndim}-D shape {arr.shape}"
        )
    slots = eidors_adjacent_slots(n_el)
    out = np.ascontiguousarray(frames[:, slots])
    bad = ~np.isfinite(out)
    if bad.any():
        t, row = np.unravel_index(int(np.argmax(bad)), out.shape)
        slot = int(slots[row])
        raise ValueError(
            f"x: expected finite values in the kept slots, got {int(bad.sum())} non-finite "
            f"(first: frame {int(t)}, slot {slot} = stimulation {slot // n_el}, "
            f"measurement {slot % n_el})"
        )
    return out[0] if arr.ndim == 1 else out
