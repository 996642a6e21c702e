"""Measured frames to difference data in the model's units and signs.

Pure numpy: ``forward_model`` is duck-typed (anything with ``.solve(sigma)`` returning the
``(n_meas,)`` empty-surface voltages), so an ``eittrack_rs.ForwardModel`` or a small wrapper
around pyEIT's ``EITForward`` both work.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np

from .eidors import _as_numeric, _check_finite

__all__ = ["calibrate"]

_PARTS = ("real", "abs")


def _model_n_meas(forward_model: Any) -> int | None:
    """Total measurement count declared by ``forward_model.protocol``, if any.

    pyEIT protocols call the per-pattern count ``n_meas`` and the total ``n_meas_tot``;
    prefer the latter where it exists.
    """
    protocol = getattr(forward_model, "protocol", None)
    if protocol is None:
        return None
    for attr in ("n_meas_tot", "n_meas"):
        n = getattr(protocol, attr, None)
        if isinstance(n, numbers.Integral) and not isinstance(n, bool):
            return int(n)
    return None


def relative_change(fr: np.ndarray, rr: np.ndarray, v0: np.ndarray) -> np.ndarray:
    """The calibration itself, ``v0 * (f - r) / r``, on checked real arrays (see
    :func:`calibrate`, which checks them; a stream checks its first frame there once)."""
    return v0 * ((fr - rr) / rr)


def calibrate(
    frames: Any,
    reference: Any,
    forward_model: Any,
    part: str = "real",
    sigma0: Any = 1.0,
) -> np.ndarray:
    """Turn absolute measured frames into difference data in the model's units and signs.

    For each channel ``k``::

        y_k(t) = v0_k * (f_k(t) - r_k) / r_k,      v0 = forward_model.solve(sigma0)

    ``f`` are the measured frames, ``r`` the measured reference (empty tank) frame and ``v0``
    the model's noise-free empty-surface voltages. Dividing by the reference removes each
    channel's gain, including its sign; multiplying by ``v0`` puts the relative change back
    in the model's units and signs, so that ``y ~ J x`` with the model's Jacobian.

    Parameters
    ----------
    frames : array_like, shape ``(T, n_meas)`` (or ``(n_meas,)`` for one frame)
        Absolute measured voltages, in the model's protocol order (see
        :func:`from_eidors_layout`). Real or complex.
    reference : array_like, shape ``(n_meas,)`` (or ``(1, n_meas)``)
        Absolute voltages of the reference frame (homogeneous / empty tank), same channels.
    forward_model : object
        Anything with ``.solve(sigma)`` returning the ``(n_meas,)`` model voltages
        (e.g. ``eittrack_rs.ForwardModel``). If it has ``.protocol.n_meas`` (or a pyEIT-style
        ``.protocol.n_meas_tot``), that is checked against the data before solving.
    part : {"real", "abs"}
        How complex data become real, applied to ``frames`` and ``reference`` before
        anything else: ``"real"`` takes the real parts (default), ``"abs"`` the magnitudes.
        Real data are used as they are with ``"real"``; ``"abs"`` takes their absolute value.
    sigma0 : float or array_like
        Background conductivity passed to ``forward_model.solve`` (default 1.0).

    Returns
    -------
    numpy.ndarray, float64, shape ``(T, n_meas)`` (or ``(n_meas,)`` for a 1-D ``frames``)
        Difference data. A frame equal to the reference gives exact zeros.

    Notes
    -----
    Assumptions:

    - each channel's response is multiplicative: ``f_k = g_k * u_k`` with an unknown gain
      ``g_k`` (any sign, any scale) and no additive offset; an offset is not removed;
    - the reference is the empty surface, and the model's empty-surface voltages ``v0``
      match the true ones up to those gains (same geometry, electrode positions and
      protocol); model errors then enter as a per-channel relative error only;
    - the linear regime: ``(f - r) / r`` is a small relative change, so that
      ``y ~ v(sigma) - v(sigma0)`` of the model and ``y ~ J x``.

    Raises
    ------
    ValueError
        Wrong shapes, ``n_meas`` mismatch with ``forward_model``, ``part`` not in
        ``{"real", "abs"}``, non-finite ``frames`` or model voltages, or a reference channel
        that is zero, tiny (``|r_k| <= 1e-12 * median(|r|)``) or non-finite (the message
        names the channel index).
    TypeError
        Non-numeric input, or ``forward_model`` without a ``solve`` method.
    """
    if not isinstance(part, str) or part not in _PARTS:
        raise ValueError(f'part: expected "real" or "abs", got {part!r}')

    f = _as_numeric("frames", frames)
    if f.ndim not in (1, 2):
        raise ValueError(
            f"frames: expected a 2-D array (T, n_meas) or one frame (n_meas,), got "
            f"{f.ndim}-D shape {f.shape}"
        )
    single = f.ndim == 1
    f2 = f[None, :] if single else f
    n_meas = f2.shape[1]
    if f2.shape[0] == 0 or n_meas == 0:
        raise ValueError(f"frames: expected at least one frame and one channel, got {f.shape}")

    r = _as_numeric("reference", reference)
    if r.ndim == 2 and r.shape[0] == 1:
        r = r[0]
    if r.ndim != 1 or r.shape[0] != n_meas:
        raise ValueError(
            f"reference: expected shape ({n_meas},) to match frames {f.shape}, got shape "
            f"{np.shape(reference)}"
        )

    model_n = _model_n_meas(forward_model)
    if model_n is not None and model_n != n_meas:
        raise ValueError(
            f"frames: expected {model_n} channels (forward_model.protocol's measurement "
            f"count), got {n_meas}"
        )
    solve = getattr(forward_model, "solve", None)
    if not callable(solve):
        raise TypeError(
            "forward_model: expected an object with a .solve(sigma) method, got "
            f"{type(forward_model).__name__}"
        )
    if isinstance(sigma0, numbers.Number) and not isinstance(sigma0, bool):
        s = complex(sigma0)
        if s.imag != 0 or not np.isfinite(s.real) or s.real <= 0:
            raise ValueError(f"sigma0: expected a finite positive conductivity, got {sigma0!r}")

    v0 = np.asarray(solve(sigma0))
    if v0.dtype.kind == "c":
        if np.any(v0.imag != 0):
            raise ValueError("forward_model.solve: expected real voltages, got complex values")
        v0 = v0.real
    if v0.dtype.kind not in "iuf":
        raise TypeError(f"forward_model.solve: expected real voltages, got dtype {v0.dtype}")
    if v0.shape != (n_meas,):
        raise ValueError(
            f"forward_model.solve(sigma0): expected shape ({n_meas},) to match frames, got "
            f"shape {v0.shape}"
        )
    v0 = v0.astype(np.float64)
    _check_finite("forward_model.solve(sigma0)", v0)

    bad = np.flatnonzero(~np.isfinite(r))
    if bad.size:
        raise ValueError(
            f"reference: channel {int(bad[0])} is not finite ({r[bad[0]].item()!r}); "
            f"{bad.size} non-finite channel(s): {bad[:10].tolist()}"
        )
    _check_finite("frames", f2)

    take = np.real if part == "real" else np.abs
    fr = np.asarray(take(f2), dtype=np.float64)
    rr = np.asarray(take(r), dtype=np.float64)
    tol = 1e-12 * float(np.median(np.abs(rr)))
    bad = np.flatnonzero(np.abs(rr) <= tol)
    if bad.size:
        raise ValueError(
            f"reference: channel {int(bad[0])} is zero or too small to divide by "
            f"({float(rr[bad[0]])!r} with part={part!r}; need |r_k| > {tol:.3g}); "
            f"{bad.size} such channel(s): {bad[:10].tolist()}"
        )
    y = relative_change(fr, rr, v0)
    return y[0] if single else y
