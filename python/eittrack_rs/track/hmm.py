"""Hidden Markov model primitives: the neighbour transition, Viterbi and forward-backward.

Convention (the package's, see the README): ``P[i, j] = P(next = i | now = j)``, so columns
sum to 1. hmmlearn and most textbooks store the transpose (row-stochastic ``transmat_[j, i]``).
"""

from __future__ import annotations

import numbers

import numpy as np
import scipy.sparse as sp

from .. import _core
from .._validate import real_array
from ..model.mesh import as_mesh


def transition_matrix(mesh, step: float | None = None, *, cutoff: float = 3.0) -> sp.csc_matrix:
    """The state transition over the mesh's elements, sparse (E, E), columns summing to 1.

    ``step=None``: the paper's neighbour rule, ``P = (S + I)(D + I)^-1``: from element j to
    itself or any element sharing an edge or a node with it, each with probability
    ``1 / (d_j + 1)``. Its stationary distribution is ``pi_j = (d_j + 1) / sum_k (d_k + 1)``.

    ``step=s``: a motion model in physical units, independent of the element size: weights
    ``exp(-|c_i - c_j|^2 / (2 s^2))`` in centroid distance, truncated at ``cutoff * s`` (the
    element itself always included), each column normalised. ``s`` is the typical
    displacement per frame per axis, in the mesh's length unit.
    """
    m = as_mesh(mesh)
    if step is None:
        t = _core.Transition.neighbour(m)
    else:
        t = _core.Transition.gaussian(m, float(step), float(cutoff))
    return _to_scipy(t)


def _to_scipy(t) -> sp.csc_matrix:
    indptr, indices, data = t.csc()
    n = t.n_states
    return sp.csc_matrix((data, indices, indptr), shape=(n, n))


def core_transition(transition, n_states: int | None = None):
    """A validated Rust transition from a scipy sparse matrix or a dense array."""
    if isinstance(transition, _core.Transition):
        return transition
    if sp.issparse(transition):
        p = sp.csc_matrix(transition, dtype=np.float64)
    else:
        p = sp.csc_matrix(real_array("transition", transition, ndim=2, finite=False))
    if p.shape[0] != p.shape[1]:
        raise ValueError(f"transition: expected a square matrix, got shape {p.shape}")
    if n_states is not None and p.shape[0] != n_states:
        raise ValueError(
            f"transition: expected {n_states} x {n_states} (one row per state), got {p.shape}"
        )
    p.sum_duplicates()
    p.sort_indices()
    return _core.Transition(
        p.shape[0],
        p.indptr.astype(np.int64),
        p.indices.astype(np.int64),
        np.ascontiguousarray(p.data, dtype=np.float64),
    )


def _log_table(log_emission) -> np.ndarray:
    le = real_array("log_emission", log_emission, ndim=2, finite=False)
    if le.shape[0] == 0:
        raise ValueError("log_emission: expected at least one frame, got 0")
    if np.isnan(le).any() or np.isposinf(le).any():
        raise ValueError("log_emission: log-probabilities must not be NaN or +inf")
    return le


def checked_log_prior(log_prior, n_states: int) -> np.ndarray:
    """log_prior as given, checked: shape (n_states,), no NaN / +inf, exp sums to 1."""
    lp = real_array("log_prior", log_prior, ndim=1, finite=False)
    if lp.shape != (n_states,):
        raise ValueError(f"log_prior: expected shape ({n_states},), got {lp.shape}")
    if np.isnan(lp).any() or np.isposinf(lp).any():
        raise ValueError("log_prior: log-probabilities must not be NaN or +inf")
    p = np.exp(lp)
    if abs(p.sum() - 1.0) > 1e-9:
        raise ValueError(f"log_prior: exp(log_prior) must sum to 1, sums to {p.sum()}")
    return lp


def log_prior_vector(log_prior, transition, n_states: int) -> np.ndarray:
    """``log_prior`` checked and passed on as given (``exp`` would underflow values below
    about -745), or the log of the transition's stationary distribution."""
    if log_prior is None:
        with np.errstate(divide="ignore"):
            return np.log(transition.stationary())
    return checked_log_prior(log_prior, n_states)


def viterbi(log_emission, transition, log_prior=None) -> tuple[np.ndarray, float]:
    """The most likely state sequence, in O(T nnz(P)).

    Parameters
    ----------
    log_emission : (T, M) log p(y_t | state); ``-inf`` allowed.
    transition : (M, M) scipy sparse or dense, ``P[i, j] = P(next = i | now = j)``; columns
        must sum to 1 within 1e-9.
    log_prior : (M,) log-probabilities of the first state; None: the stationary distribution
        of ``transition``.

    Returns ``(path (T,) int64, log_prob)``, log_prob the path's joint log-probability with
    the observations. Ties go to the smaller state index. Raises ``ValueError`` when no
    state sequence has non-zero probability.
    """
    le = _log_table(log_emission)
    t = core_transition(transition, le.shape[1])
    return _core.viterbi(le, t, log_prior_vector(log_prior, t, le.shape[1]))


def forward_backward(log_emission, transition, log_prior=None) -> tuple[np.ndarray, float]:
    """Posterior marginals p(state_t | y_1..T) (T, M) and the sequence log-likelihood.

    Scaled linear-space recursions, a step redone in log space where it would underflow
    and the whole sequence where linear space cannot vouch for it, so that it stays exact
    and finite however peaked the emissions (e.g. at 100 dB SNR). Same conventions as
    :func:`viterbi`.
    """
    le = _log_table(log_emission)
    t = core_transition(transition, le.shape[1])
    return _core.forward_backward(le, t, log_prior_vector(log_prior, t, le.shape[1]), smooth=True)


def forward_filter(log_emission, transition, log_prior=None) -> tuple[np.ndarray, float]:
    """Filtered marginals p(state_t | y_1..t) (T, M) and the sequence log-likelihood."""
    le = _log_table(log_emission)
    t = core_transition(transition, le.shape[1])
    return _core.forward_backward(le, t, log_prior_vector(log_prior, t, le.shape[1]), smooth=False)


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
