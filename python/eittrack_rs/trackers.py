"""The paper's three trackers: JAC (one-step reconstruction), the Kalman filter over element
conductivities, and the HMM whose states are mesh elements."""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np

from . import _core
from ._forward import ForwardModel
from ._mesh import as_mesh
from ._protocol import as_protocol
from ._validate import choice, frames, positive_scalar, real_array

#: Default regularisation weight; the paper does not state its lambda. ``eittrack experiment
#: --tune`` picks one per SNR and method on a separate seed.
DEFAULT_LAM = 1e-2
#: Default floor of the normalised (H y)_+ (so that every state keeps a path).
DEFAULT_FLOOR = 1e-12

CONTRASTS = {"conductive": 1.0, "insulating": -1.0}


@dataclass
class TrackResult:
    """A tracked trajectory.

    path : (T,) int64, the state (element) index per frame.
    centers : (T, 2), the (x, y) estimate per frame.
    log_likelihood : the forward-algorithm log-likelihood of the whole sequence (HMM only,
        plus the GMM's log p_Z terms when ``gmm_used``), else None.
    path_log_prob : the Viterbi path's own log-probability (HMM), else None.
    gmm_used : whether the GMM evidence entered ``log_likelihood`` (None when not an HMM).
    posterior : (T, M) posterior marginals when asked for, else None.
    """

    path: np.ndarray
    centers: np.ndarray
    log_likelihood: float | None = None
    path_log_prob: float | None = None
    gmm_used: bool | None = None
    posterior: np.ndarray | None = None


def _model(mesh, protocol):
    m = as_mesh(mesh)
    return m, as_protocol(protocol, m.n_electrodes)


def _sign(contrast: str) -> float:
    return CONTRASTS[choice("contrast", contrast, CONTRASTS)]


def _matrix(name: str, a, shape: tuple[int, int]) -> np.ndarray:
    arr = real_array(name, a, ndim=2)
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    return arr


def jacobian_for(mesh, protocol) -> np.ndarray:
    """dv/dsigma at sigma0 = 1 on the (inverse) mesh."""
    return ForwardModel(mesh, protocol).jacobian(1.0)


def jac_matrix(J, lam: float = DEFAULT_LAM, p: float = 0.5) -> np.ndarray:
    """H = (J^T J + lam diag(J^T J)^p)^-1 J^T, (E, n_meas), by a Cholesky solve."""
    j = real_array("J", J, ndim=2)
    return _core.jac_matrix(j, positive_scalar("lam", lam), float(p))


def reconstruction_for(mesh, protocol, H, lam) -> np.ndarray:
    m, prot = _model(mesh, protocol)
    if H is None:
        return jac_matrix(jacobian_for(m, prot), lam)
    return _matrix("H", H, (m.n_elements, prot.n_meas))


def track_jac(
    y, mesh, *, H=None, lam: float = DEFAULT_LAM, protocol=None, contrast: str = "conductive"
) -> TrackResult:
    """Per frame, the element with the largest reconstructed value x = H y (the smallest for
    ``contrast="insulating"``)."""
    m, prot = _model(mesh, protocol)
    yv = frames("y", y, prot.n_meas)
    h = reconstruction_for(m, prot, H, lam)
    path = np.argmax(_sign(contrast) * (yv @ h.T), axis=1).astype(np.int64)
    return TrackResult(path, m.centroids[path])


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
        self.mesh, self.protocol = _model(mesh, protocol)
        self.q, self.r = positive_scalar("q", q), positive_scalar("r", r)
        n, k = self.mesh.n_elements, self.protocol.n_meas
        self.J = jacobian_for(self.mesh, self.protocol) if J is None else _matrix("J", J, (k, n))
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
        out = self._core.filter_argmax(arr, _sign(contrast))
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


def paper_log_emission(recon, log_pi, floor: float = DEFAULT_FLOOR, sign: float = 1.0):
    """log E_it = log(((H y_t)_+)_i / ||(H y_t)_+||_1) - log pi_i, floored; (T, M).

    ``recon`` holds H y_t per frame (T, M). The paper's p_Z(y_t) factor is left out: it is
    the same for every state at time t.
    """
    return _core.paper_log_emission(
        np.ascontiguousarray(recon, dtype=np.float64), log_pi, float(floor), float(sign)
    )


def first_state_prior(prior, n_states: int) -> np.ndarray | None:
    """A prior over the first state: None, a state index (e.g. the last state of the previous
    window, as the paper suggests for real-time use), or a probability vector."""
    if prior is None:
        return None
    if np.ndim(prior) == 0:
        bad = ValueError(f"prior: expected a state index in [0, {n_states}), got {prior!r}")
        if isinstance(prior, np.ndarray):
            prior = prior.item()
        if isinstance(prior, (bool, np.bool_)) or not isinstance(prior, numbers.Real):
            raise bad
        v = float(prior)
        if not (np.isfinite(v) and v == int(v) and 0 <= v < n_states):
            raise bad
        k = int(v)
        p = np.zeros(n_states)
        p[k] = 1.0
        return p
    p = real_array("prior", prior, ndim=1)
    if p.shape != (n_states,):
        raise ValueError(f"prior: expected shape ({n_states},), got {p.shape}")
    if (p < 0).any() or abs(p.sum() - 1.0) > 1e-9:
        raise ValueError("prior: expected non-negative probabilities summing to 1")
    return p
