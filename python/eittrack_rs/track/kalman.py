"""The paper's Kalman filter over element conductivities, and its tracker."""

from __future__ import annotations

import numpy as np

from .. import _core
from .._validate import frames, positive_scalar, real_array
from ..model.reconstruction import jacobian_for, matrix_arg, model_and_protocol
from .result import TrackResult, contrast_sign


class KalmanFilter:
    """The paper's Kalman filter over element conductivities, for many sequences.

    x(t+1) = A x(t) + n_x, y(t) = J x(t) + n_y, A = (D + I)^-1 (S + I), Sigma_x = q I,
    Sigma_y = r I; prior x(0|-1) = 0, P(0|-1) = q I. The gain sequence does not depend on the
    data: it is computed once, until it converges (relative change <= 1e-13, or the change
    has reached the rounding floor; then the last gain is reused), and shared by every
    sequence filtered. At most as many gains as the longest sequence needs are kept: a
    slowly converging filter (small q / r) costs no more than the full recursion.

    Parameters are stored as given; ``gains_`` (number of distinct gains so far) and
    ``converged_`` are set at construction (for up to ``initial_gains`` frames) and updated
    when a longer sequence is filtered.
    """

    def __init__(
        self,
        mesh,
        *,
        J=None,
        q: float = 1.0,
        r: float = 1.0,
        protocol=None,
        initial_gains: int = 1000,
    ):
        self.mesh, self.protocol = model_and_protocol(mesh, protocol)
        self.q, self.r = positive_scalar("q", q), positive_scalar("r", r)
        n, k = self.mesh.n_elements, self.protocol.n_meas
        self.J = jacobian_for(self.mesh, self.protocol) if J is None else matrix_arg("J", J, (k, n))
        self._a = _core.neighbour_state_matrix(_core.Transition.neighbour(self.mesh))
        self._core = None
        self._ensure(int(initial_gains))

    def _ensure(self, frames: int) -> None:
        """Gains for sequences of ``frames`` frames (recomputed only when they are longer
        than those computed so far and the gain had not converged)."""
        if self._core is not None and (self._core.converged or self._core.n_gains >= frames):
            return
        self._core = _core.KalmanFilter(self._a, self.J, self.q, self.r, max_steps=max(frames, 1))
        self.gains_ = self._core.n_gains
        self.converged_ = self._core.converged

    def __getstate__(self) -> dict:
        # The core filter is rebuilt from A and J (its gains are recomputed to the bit, see
        # ``_core.KalmanFilter.__reduce__``): this keeps them out of the pickle a second time.
        state = self.__dict__.copy()
        state["_core"] = self._core.max_steps
        return state

    def __setstate__(self, state: dict) -> None:
        max_steps = state.pop("_core")
        self.__dict__.update(state)
        self._core = _core.KalmanFilter(self._a, self.J, self.q, self.r, max_steps=max_steps)

    def _batch(self, y) -> np.ndarray:
        arr = real_array("y", y)
        if arr.ndim == 2:
            arr = arr[None]
        if arr.ndim != 3 or arr.shape[2] != self.protocol.n_meas or arr.shape[1] == 0:
            raise ValueError(
                f"y: expected shape (T, {self.protocol.n_meas}) or (B, T, "
                f"{self.protocol.n_meas}) with T >= 1, got {np.shape(y)}"
            )
        return arr

    def filter(self, y) -> np.ndarray:
        """Filtered states x(t|t): (T, E) for y (T, n_meas), (B, T, E) for (B, T, n_meas)."""
        arr = self._batch(y)
        self._ensure(arr.shape[1])
        out = self._core.filter(arr)
        return out[0] if np.ndim(y) == 2 else out

    def locate(self, y, contrast: str = "conductive") -> np.ndarray:
        """Per frame, the element of the largest (conductive) or smallest filtered value:
        (T,) or (B, T) int64."""
        arr = self._batch(y)
        self._ensure(arr.shape[1])
        out = self._core.filter_argmax(arr, contrast_sign(contrast))
        return out[0] if np.ndim(y) == 2 else out


def track_kalman(
    y,
    mesh,
    *,
    J=None,
    q: float = 1.0,
    r: float = 1.0,
    protocol=None,
    contrast: str = "conductive",
) -> TrackResult:
    """The element with the largest filtered conductivity change per frame."""
    kf = KalmanFilter(mesh, J=J, q=q, r=r, protocol=protocol)
    path = kf.locate(frames("y", y, kf.protocol.n_meas), contrast)
    return TrackResult(path, kf.mesh.centroids[path])
