"""The paper's JAC tracker: per frame, the peak of the one-step reconstruction."""

from __future__ import annotations

import numpy as np

from .._validate import frames
from ..model.reconstruction import DEFAULT_LAM, model_and_protocol, reconstruction_for
from .result import TrackResult, contrast_sign


def track_jac(
    y, mesh, *, H=None, lam: float = DEFAULT_LAM, protocol=None, contrast: str = "conductive"
) -> TrackResult:
    """Per frame, the element with the largest reconstructed value x = H y (the smallest for
    ``contrast="insulating"``)."""
    m, prot = model_and_protocol(mesh, protocol)
    yv = frames("y", y, prot.n_meas)
    h = reconstruction_for(m, prot, H, lam)
    path = np.argmax(contrast_sign(contrast) * (yv @ h.T), axis=1).astype(np.int64)
    return TrackResult(path, m.centroids[path])
