"""What every tracker returns, and the contrast convention they share."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validate import choice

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
    spread : (T,) the posterior standard deviation of the position per frame (the root of
        the trace of its posterior covariance: the user's error bar), from ``et.track``;
        else None.
    info : the choices ``et.track`` made (state-mesh size and levels, step, noise and
        mismatch variances, seconds per stage), else None.
    state_mesh : the mesh whose elements ``path`` and ``posterior`` index, from ``et.track``
        (its automatic state mesh depends on the frames); else None.
    """

    path: np.ndarray
    centers: np.ndarray
    log_likelihood: float | None = None
    path_log_prob: float | None = None
    gmm_used: bool | None = None
    posterior: np.ndarray | None = None
    spread: np.ndarray | None = None
    info: dict | None = None
    state_mesh: object = None


def contrast_sign(contrast: str) -> float:
    return CONTRASTS[choice("contrast", contrast, CONTRASTS)]
