"""The paper's evidence term p_Z(y): a Gaussian mixture fitted on the frames themselves.

p_Z(y_t) multiplies the emission of *every* state at time t by the same number. It changes
the sequence likelihood, never the Viterbi path or the posterior marginals; it is kept only so
that ``TrackResult.log_likelihood`` is the paper's quantity.
"""

from __future__ import annotations

import numpy as np

from .._blas import single_threaded


def min_frames(n_components: int) -> int:
    """Fewer frames than this and the mixture is not fitted (each component needs a few)."""
    return 5 * n_components


def log_evidence(y: np.ndarray, n_components: int = 2, seed: int = 0) -> np.ndarray | None:
    """log p_Z(y_t) for each frame (T,), or None when there are too few frames to fit.

    The frames are standardised per channel before fitting a diagonal-covariance mixture
    (192 channels, a few hundred frames: full covariances would be singular); the log of the
    standardisation's Jacobian is subtracted so the result is a density of y itself.
    """
    from sklearn.mixture import GaussianMixture

    t = y.shape[0]
    if t < min_frames(n_components):
        return None
    mu = y.mean(axis=0)
    sd = y.std(axis=0)
    scale = np.where(sd > 0, sd, 1.0)
    z = (y - mu) / scale
    g = GaussianMixture(
        n_components=n_components, covariance_type="diag", random_state=seed, reg_covar=1e-6
    )
    with single_threaded():
        g.fit(z)
        return g.score_samples(z) - np.log(scale).sum()
